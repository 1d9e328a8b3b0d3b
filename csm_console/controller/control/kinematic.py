"""The robot's original kinematic control (the paper's baseline): triangulate the target
with the globally fitted view parameters, servo the encoders onto its nominal IK.

It takes one :class:`csm_console.controller.control.rig.Observation` per cycle and returns a
:class:`csm_console.controller.control.cycle.CycleResult`, as
:class:`csm_console.controller.control.controllers.CSMController` does, with the same marker
tracking (:mod:`csm_console.controller.control.tracking`).
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.control.controllers import ControllerConfig
from csm_console.controller.control.cycle import CycleResult, LoopState
from csm_console.controller.control.preplan import PreplanSamples
from csm_console.controller.control.registry import CONTROLLERS, ControllerKind
from csm_console.controller.control.rig import Observation
from csm_console.controller.control.tracking import MarkerTracker
from csm_console.controller.math.camera_space import (
    ViewParameterEstimator,
    csm_jacobian,
    pinv_solve,
    triangulate,
)
from csm_console.controller.math.control_law import saturate
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    inverse_jacobian,
    inverse_kinematics,
)
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.math.target_filter import TargetFilterConfig
from csm_console.controller.vision.detector import DetectorConfig

__all__ = ["KinematicController"]


class KinematicController:
    """The robot's original control (the paper's baseline): triangulate the target with
    the globally fitted view parameters (docs/math.md §6), take the nominal IK and servo the
    encoders onto it — no visual feedback on the end-effector.

    Args:
        joint_gain: joint-space proportional gain, 1/s.
        max_joint_speed: the rig's drive speed limit (:class:`DriveLimits`), rad/s.
    """

    def __init__(
        self,
        geom: DeltaGeometry,
        preplan: PreplanSamples,
        *,
        max_joint_speed: float,
        joint_gain: float = 4.0,
        target_filter: TargetFilterConfig | None = None,
        detector: DetectorConfig | None = None,
    ) -> None:
        self.geom = geom
        self.n_cams = preplan.n_cameras
        self.estimators = [
            ViewParameterEstimator(preplan.X, preplan.uv[c]) for c in range(self.n_cams)
        ]
        # the baseline servos onto the filter's estimate of the target, with the same
        # coasting and motion rules as the CSM controllers
        rules = ControllerConfig()
        self.tracker = MarkerTracker(
            self.n_cams,
            detector or DetectorConfig(),
            target_filter or TargetFilterConfig(),
            coast_s=rules.target_coast_s,
            filtered_target=True,
        )
        self.moving_threshold_px_s = rules.moving_threshold_px_s
        self.joint_gain = joint_gain
        self.max_joint_speed = max_joint_speed
        self.state = LoopState.IDLE
        self._active = False

    def start(self) -> None:
        self._active = True

    def stop(self) -> None:
        self._active = False

    def track_marker(self) -> None:
        self.tracker.track_marker()

    def set_target_pixels(self, s_star: ArrayLike) -> None:
        """Move to the point triangulated from fixed image points s* (shape (2N,), px)."""
        self.tracker.set_target_pixels(s_star)

    def step(self, obs: Observation) -> CycleResult:
        t_start, cpu_start = time.perf_counter(), time.thread_time()
        theta = np.asarray(obs.encoders, dtype=np.float64)
        t_frame = float(np.mean(obs.frame_times))
        # the disc is only watched (for the vision measuring system), never servoed on
        detect_start = time.thread_time()
        dets = self.tracker.detect(obs.frames, t_frame)
        detect_cpu = time.thread_time() - detect_start
        tracked = self.tracker.target(dets, t_frame)
        target = None if tracked is None else (tracked.position, tracked.velocity)
        q_dot, state, message = np.zeros(3), LoopState.LOST, "target not visible"
        s_star = s_star_dot = None
        Ps = None
        if not self._active:
            state, message = LoopState.IDLE, "not started"
        elif target is not None:
            s_star, s_star_dot = target
            # one global calibration of the cameras (no local weighting): the kinematic
            # baseline trusts the nominal model, not the camera-space neighbourhood
            Ps = tuple(e.global_P for e in self.estimators)
            try:
                x_star = triangulate(Ps, s_star.reshape(self.n_cams, 2))
                x_star_dot = pinv_solve(csm_jacobian(Ps, x_star, "exact"), s_star_dot)
                theta_goal = inverse_kinematics(x_star, self.geom)
                ff = inverse_jacobian(theta_goal, x_star, self.geom) @ x_star_dot
                q_dot, _ = saturate(
                    self.joint_gain * (theta_goal - theta) + ff, self.max_joint_speed
                )
                moving = float(np.abs(s_star_dot).max()) > self.moving_threshold_px_s
                state = LoopState.TRACKING if moving else LoopState.APPROACHING
                message = "moving to the triangulated target"
            except ValueError as exc:
                q_dot, state, message = np.zeros(3), LoopState.FAULT, str(exc)
        self.state = state
        return CycleResult(
            t=obs.t,
            state=state,
            q_dot=q_dot,
            theta=theta,
            detections=dets,
            compute_s=time.perf_counter() - t_start,
            cpu_s=time.thread_time() - cpu_start,
            detect_cpu_s=detect_cpu,
            message=message,
            s_star=s_star,
            s_star_dot=s_star_dot,
            Ps=Ps,
        )


def _build_kinematic(
    geom: DeltaGeometry,
    preplan: PreplanSamples,
    period_s: float,
    drive: DriveLimits,
    config: ControllerConfig | None,
    detector: DetectorConfig | None,
) -> KinematicController:
    return KinematicController(
        geom, preplan, max_joint_speed=drive.max_joint_speed, detector=detector
    )


CONTROLLERS.register(
    ControllerKind(
        name="kinematic",
        summary="the robot's original control: triangulate the target, nominal IK, servo the "
        "encoders (no visual feedback on the end-effector)",
        build=_build_kinematic,
    )
)
