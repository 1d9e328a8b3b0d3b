"""The simulated rig: true robot + cameras rendering images + a scene (docs/math.md §7).

The controller's only inputs from here are :class:`csm_console.controller.hardware.Observation`
objects: rendered frames with timestamps and encoder readings. Ground truth is exposed
separately (``truth_at``) for metrics and must never be fed to a controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.rig import Observation
from csm_console.controller.math.kinematics import DeltaGeometry, as_point
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.sim.camera_model import PinholeCamera
from csm_console.controller.sim.corruptions import SEVERITIES, FrameCorruptor, corruption_names
from csm_console.controller.sim.mujoco_params import MujocoParams
from csm_console.controller.sim.render import (
    CameraRenderer,
    MarkerPose,
    MarkerShape,
    RenderConfig,
    marker_normal_towards,
)
from csm_console.controller.sim.robot import JointDynamics, RobotErrors, SimRobot, TrueRobot
from csm_console.controller.sim.scenes import Scene, StaticScene

__all__ = ["ENGINES", "RigConfig", "SimRig", "Truth"]

ENGINES = ("own", "mujoco")
"""The worlds a simulated rig runs on (``RigConfig.engine``)."""


@dataclass(frozen=True)
class RigConfig:
    """Every parameter of the simulated rig (the "paper" realism profile by default).

    Attributes:
        nominal: the nominal kinematic model (what the controller knows).
        errors: how far the true robot deviates from it.
        dynamics: joint servo model.
        focal_px, k1, width, height: the two cameras' intrinsics.
        camera_offsets: camera positions relative to the workspace centre, mm.
        exposure_s: exposure time (motion blur), s.
        camera_latency_s: age of the newest frame at the start of a cycle, s: the
            camera runs free at its own rate and its frame still has to cross the USB
            link, so the frame a cycle gets was exposed this long before the encoders
            were latched (0 = exposed exactly at the cycle's start).
        exposure_samples: sub-positions averaged over the exposure.
        render: image formation (levels, read noise).
        disc: end-effector marker; ring: target marker.
        period_s: control period, s (48 ms; 13.3 ms in the "fast" profile).
        home_mm: where the robot waits at the start of every trial, mm, base frame;
            None = on the workspace box's top face, 5 mm inside its +x edge: above the
            downstream end of the belt, where a conveyor run leaves the robot (arms
            raised, out of the way of the belt and the operator's hand). The paper is
            silent on it; why this one: docs/math.md §7, measured in docs/honest-rig.md.
        engine: the world that integrates the robot and renders the frames: "own" (this
            module's :class:`SimRig`) or "mujoco" (MuJoCo's physics and cameras,
            :class:`csm_console.controller.sim.mujoco_world.rig.MujocoRig`, docs/mujoco.md; the
            optional ``mujoco`` extra). Build either with
            :func:`csm_console.controller.sim.world.make_world`.
        mujoco: the MuJoCo world's masses, drives and solver (used by engine "mujoco").
        corruption: (name, severity) of a real camera's corruption applied to every
            rendered frame (:mod:`csm_console.controller.sim.corruptions`: the vision
            benchmark's, docs/vision.md; ``bench --corrupt NAME:SEVERITY``), or None.
            The own engine only; not ``second_ring`` (a scene element the vision
            benchmark renders itself). Needs albumentations for its transforms.
    """

    nominal: DeltaGeometry = field(default_factory=DeltaGeometry)
    errors: RobotErrors = field(default_factory=RobotErrors)
    dynamics: JointDynamics = field(default_factory=JointDynamics)
    focal_px: float = 1600.0
    k1: float = -0.1
    width: int = 640
    height: int = 480
    camera_offsets: tuple[tuple[float, float, float], ...] = (
        (-450.0, -1430.0, 300.0),
        (450.0, -1430.0, 300.0),
    )
    exposure_s: float = 0.010
    camera_latency_s: float = 0.0
    exposure_samples: int = 5
    render: RenderConfig = field(default_factory=RenderConfig)
    disc: MarkerShape = field(default_factory=lambda: MarkerShape("disc", 8.0))
    ring: MarkerShape = field(default_factory=lambda: MarkerShape("ring", 24.0, 14.0))
    period_s: float = 0.048
    home_mm: tuple[float, float, float] | None = None
    engine: str = "own"
    mujoco: MujocoParams = field(default_factory=MujocoParams)
    corruption: tuple[str, int] | None = None

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise ValueError(f"RigConfig.engine must be one of {ENGINES}; got {self.engine!r}")
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"RigConfig.period_s must be positive; got {self.period_s}")
        if not (0 <= self.exposure_s < self.period_s):
            raise ValueError("RigConfig.exposure_s must be in [0, period_s)")
        if not (0 <= self.camera_latency_s < 0.5):
            raise ValueError("RigConfig.camera_latency_s must be in [0, 0.5)")
        if self.exposure_samples < 1:
            raise ValueError("RigConfig.exposure_samples must be ≥ 1")
        if len(self.camera_offsets) < 2:
            raise ValueError("the rig needs at least 2 cameras")
        if self.corruption is not None:
            try:
                name, severity = self.corruption
            except (TypeError, ValueError):
                raise ValueError(
                    f"RigConfig.corruption must be (name, severity); got {self.corruption!r}"
                ) from None
            known = [n for n in corruption_names() if n != "second_ring"]
            if name not in known or severity not in SEVERITIES:
                raise ValueError(
                    f"RigConfig.corruption: a name of {', '.join(known)} and a severity of "
                    f"{SEVERITIES}; got {self.corruption!r}"
                )
            if self.engine != "own":
                raise ValueError("RigConfig.corruption: the own engine's frames only")

    @property
    def drive_limits(self) -> DriveLimits:
        """The simulated drives' speed, acceleration and joint range (its dynamics)."""
        d = self.dynamics
        return DriveLimits(d.max_speed, d.max_accel, d.joint_limits)

    @property
    def dead_time_s(self) -> float:
        """From the first frame to the first command acting on the drives, s: a command
        computed in a cycle takes effect at the next period, and the drives add their own
        delay (``dynamics.command_delay_s``)."""
        return self.period_s + self.dynamics.command_delay_s

    def home(self) -> FloatArray:
        """The robot's start position, shape (3,), mm, base frame."""
        if self.home_mm is not None:
            return np.asarray(self.home_mm, dtype=np.float64)
        lo, hi = self.nominal.workspace_bounds()
        return np.array([hi[0] - 5.0, 0.5 * (lo[1] + hi[1]), hi[2]])

    def cameras(self) -> tuple[PinholeCamera, ...]:
        """The true cameras, each looking at the workspace centre from its offset."""
        c = np.asarray(self.nominal.workspace_center)
        return tuple(
            PinholeCamera(
                position=as_point(c + np.asarray(off)),
                look_at=as_point(c),
                focal_px=self.focal_px,
                width=self.width,
                height=self.height,
                k1=self.k1,
            )
            for off in self.camera_offsets
        )


@dataclass(frozen=True)
class Truth:
    """Ground truth at one instant: platform (disc) and target centres, mm, base frame."""

    t: float
    end_effector: FloatArray
    target: FloatArray

    @property
    def error_mm(self) -> float:
        return float(np.linalg.norm(self.end_effector - self.target))


class SimRig:
    """A drawn robot in front of two rendering cameras, with a scene for the target.

    Args:
        config: rig parameters.
        seed: draws the true robot (``robot_seed``) — keep it fixed to keep the same
            robot across trials — and seeds image noise (``noise_seed``).
    """

    def __init__(
        self,
        config: RigConfig,
        *,
        true_robot: TrueRobot,
        noise_seed: int,
        scene: Scene | None = None,
        start_p: ArrayLike | None = None,
        t0: float = 0.0,
    ) -> None:
        self.config = config
        self.true_robot = true_robot
        self.cameras = config.cameras()
        rng = np.random.default_rng(noise_seed)
        self.renderers = [
            CameraRenderer(cam, config.render, rng=np.random.default_rng(rng.integers(2**63)))
            for cam in self.cameras
        ]
        # drawn after the renderers' seeds: without a corruption nothing changes
        self._corruptors = (
            None
            if config.corruption is None
            else [
                FrameCorruptor(*config.corruption, seed=int(rng.integers(2**31)))
                for _ in self.cameras
            ]
        )
        cam_positions = np.array([cam.position for cam in self.cameras])
        centre = np.asarray(config.nominal.workspace_center)
        # Both markers are mounted facing the cameras; a Delta platform only translates.
        self.marker_normal = marker_normal_towards(centre, cam_positions)
        self.scene: Scene = scene or StaticScene()
        self.target_visible = True
        self.t0 = t0
        start = np.asarray(start_p if start_p is not None else config.home(), dtype=np.float64)
        self.robot = SimRobot(true_robot, config.dynamics, start, t0=t0)

    @staticmethod
    def draw_robot(config: RigConfig, seed: int) -> TrueRobot:
        return TrueRobot.draw(config.nominal, config.errors, np.random.default_rng(seed))

    @property
    def t(self) -> float:
        return self.robot.t

    @property
    def drive_limits(self) -> DriveLimits:
        """The drives' limits (:class:`csm_console.controller.control.rig.HasDriveLimits`)."""
        return self.config.drive_limits

    def set_scene(self, scene: Scene, t0: float) -> None:
        """Start ``scene`` at rig time ``t0`` (s)."""
        self.scene = scene
        self.t0 = t0

    def target_at(self, t: ArrayLike) -> FloatArray:
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        return self.scene.target_at(np.maximum(tt - self.t0, 0.0))

    def command(self, q_dot: ArrayLike, t_effective: float) -> None:
        """Queue a command; the drives apply it ``command_delay_s`` after ``t_effective``."""
        self.robot.command(q_dot, t_effective + self.config.dynamics.command_delay_s)

    def advance_to(self, t: float) -> None:
        self.robot.advance_to(t)

    def capture(self, t: float) -> Observation:
        """Frames exposed over [t − latency, t − latency + exposure] and the encoders
        latched at t; the frames are stamped t + exposure / 2 whatever the latency.

        The robot must have been advanced to at least t + exposure.
        """
        times = self.exposure_times(t)
        frames, _ = self.render(times, self.robot.positions_at(times))
        # Stamped as a camera driver stamps them, not with the truth: mid-exposure as if
        # the frame had no latency (the controller identifies the latency itself).
        stamp = t + 0.5 * self.config.exposure_s
        return Observation(
            t=t,
            frames=frames,
            frame_times=tuple(stamp for _ in frames),
            encoders=self.robot.encoders_at(t),
        )

    def exposure_times(self, t: float) -> FloatArray:
        """The sub-exposure instants of the frames a capture at ``t`` returns, shape
        (exposure_samples,), s."""
        cfg = self.config
        start = max(t - cfg.camera_latency_s, self.robot.t_start)
        out: FloatArray = start + np.linspace(0.0, cfg.exposure_s, cfg.exposure_samples)
        return out

    def render(
        self, times: FloatArray, ee: FloatArray
    ) -> tuple[tuple[NDArray[np.uint8], ...], float]:
        """Frames of the end-effector at ``ee`` (shape (len(times), 3), mm: its true
        positions at ``times``, s) and of the target. Returns (frames, mid-exposure time)."""
        cfg = self.config
        markers = [MarkerPose(cfg.disc, ee, self.marker_normal)]
        if self.target_visible:
            markers.append(MarkerPose(cfg.ring, self.target_at(times), self.marker_normal))
        frames = tuple(r.render(markers) for r in self.renderers)
        if self._corruptors is not None:
            frames = self._corrupted(frames, markers)
        return frames, float(times[0]) + 0.5 * cfg.exposure_s

    def _corrupted(
        self, frames: tuple[NDArray[np.uint8], ...], markers: list[MarkerPose]
    ) -> tuple[NDArray[np.uint8], ...]:
        """``frames`` through the configured corruption, each given the markers' true
        image points and outer radii (px) at their mean positions over the exposure."""
        assert self._corruptors is not None
        out = []
        for cam, frame, corrupt in zip(self.cameras, frames, self._corruptors, strict=True):
            points = []
            for m in markers:
                at = np.atleast_2d(m.centers_mm).mean(axis=0)
                depth = float((at - np.asarray(cam.position)) @ cam.rotation[2])
                radius = cam.focal_px * 0.5 * m.shape.outer_diameter_mm / max(depth, 1.0)
                points.append((cam.project(at), radius))
            out.append(corrupt(frame, points))
        return tuple(out)

    def truth_at(self, t: float) -> Truth:
        return Truth(t=t, end_effector=self.robot.positions_at(t)[0], target=self.target_at(t)[0])

    def true_image_points(self, X: ArrayLike) -> FloatArray:
        """True (distorted) projections of base-frame points in every camera,
        shape (n_cams, ..., 2), px — for tests and metrics only."""
        return np.stack([cam.project(X) for cam in self.cameras])
