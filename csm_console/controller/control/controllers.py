"""The velocity CSM controller the loop runs (paper §4), in the paper's and our
configurations; the robot's original kinematic control, the baseline, is
:mod:`csm_console.controller.control.kinematic`.

Both take one :class:`csm_console.controller.control.rig.Observation` per cycle and return a
:class:`csm_console.controller.control.cycle.CycleResult`; the marker tracking they share lives in
:mod:`csm_console.controller.control.tracking`, the law in
:mod:`csm_console.controller.math.control_law`, the loop model and gains in
:mod:`csm_console.controller.math.identification` and :mod:`csm_console.controller.math.gains`.

Its configuration, every switch documented, is
:mod:`csm_console.controller.control.controller_config` (re-exported here); what it shares with the
baseline already lives in the modules above.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.controller_config import (
    IMPROVED_OPTIONS,
    IMPROVED_SWITCHES,
    ControllerConfig,
    improved_config,
    paper_config,
)
from csm_console.controller.control.cycle import CyclePlan, CycleResult, LoopState
from csm_console.controller.control.intercept import InterceptPlanner, JointLimits, Landing
from csm_console.controller.control.plan_blend import PlanBlend
from csm_console.controller.control.preplan import PreplanSamples
from csm_console.controller.control.registry import CONTROLLERS, ControllerKind
from csm_console.controller.control.rig import Observation
from csm_console.controller.control.servo_model import ServoModel
from csm_console.controller.control.tracking import DeadReckoning, MarkerTracker
from csm_console.controller.math.camera_space import (
    ViewParameterEstimator,
    csm_jacobian,
    project_views,
)
from csm_console.controller.math.control_law import compute_joint_velocity
from csm_console.controller.math.gains import (
    LoopGains,
    derive_gains,
    integral_gain,
)
from csm_console.controller.math.identification import LoopModel, assumed_loop
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    forward_kinematics,
)
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.vision.detector import DetectorConfig, FrameDetections

__all__ = [
    "CSMController",
    "ControllerConfig",
    "improved_config",
    "paper_config",
]


def trusted_acceleration(
    accel: FloatArray, accel_std: FloatArray | None, J_csm: FloatArray, shrink: bool
) -> FloatArray:
    """The target's acceleration (shape (2N,), px/s²) as fed forward: with ``shrink``
    (``ControllerConfig.shrink_acceleration``), shrunk by its signal-to-noise ratio in
    the Cartesian space where the command is formed — a hand's turn is fed forward, a
    belt's acceleration noise, which the feed-forward would extrapolate over the whole
    lead, is not.

    The image accelerations map to a Cartesian one a_x = J⁺a (mm/s²), whose spread is
    Σ = J⁺ diag(σ_a²) J⁺ᵀ (eq. F1); J⁺ amplifies the cameras' noise most along the
    axis they see worst (their depth), so the shrinkage goes along Σ's principal axes
    u_i (variance λ_i): c_i = u_iᵀ a_x becomes c_i · (1 − λ_i/c_i²)₊ (eq. F2: c_i² − λ_i
    is the unbiased estimate of the component's own power, and the gain its share; a
    component within its noise is not fed forward at all), and the result goes back to
    the image as J a_x. Per image coordinate, the same gain would pass a noise that J⁺
    then multiplies into the depth axis.

    Args:
        accel: s̈*, shape (2N,), px/s².
        accel_std: its 1σ per coordinate, shape (2N,), px/s² (None: not estimated; fed
            forward as it is).
        J_csm: the velocity CSM matrix at the platform, shape (2N, 3), px/mm.
        shrink: shrink at all.
    """
    if not shrink or accel_std is None:
        return accel
    J_pinv = np.linalg.pinv(J_csm)  # (3, 2N)
    a_x = J_pinv @ accel
    sigma = (J_pinv * (accel_std * accel_std)) @ J_pinv.T  # (F1)
    lam, U = np.linalg.eigh(sigma)
    c = U.T @ a_x
    c2 = c * c
    gain = np.maximum(0.0, 1.0 - lam / np.maximum(c2, 1e-12))  # (F2)
    out: FloatArray = J_csm @ (U @ (gain * c))
    return out


class CSMController:
    """The velocity CSM controller (paper §4) for N ≥ 2 cameras.

    Args:
        geom: the nominal kinematic model.
        preplan: pre-plan samples (nominal FK of encoders ↔ detected disc per camera).
        config: the variant and its switches.
        period_s: the control period, s (the command acts one period after exposure).
    """

    def __init__(
        self,
        geom: DeltaGeometry,
        preplan: PreplanSamples,
        config: ControllerConfig,
        period_s: float,
    ) -> None:
        self.geom = geom
        self.config = config
        self.period_s = period_s
        self.n_cams = preplan.n_cameras
        self.estimators = [
            ViewParameterEstimator(
                preplan.X,
                preplan.uv[c],
                l_min=config.l_min_px,
                weighted=config.weighted,
                refit_px=config.refit_px,
            )
            for c in range(self.n_cams)
        ]
        self.tracker = MarkerTracker(
            self.n_cams,
            config.detector,
            config.target_filter,
            coast_s=config.target_coast_s,
            filtered_target=config.filtered_target,
        )
        ring_noise = preplan.noise.ring_sigma_px() if preplan.noise is not None else None
        # where the filter's measurement noise comes from (the console shows it)
        self.noise_source = "configured"
        if (
            config.identified_noise
            and ring_noise is not None
            and len(ring_noise) == 2 * self.n_cams
        ):
            self.tracker.filter.set_measurement_noise(ring_noise)
            self.noise_source = "identified"
        self.state = LoopState.IDLE
        self.fault_message = ""
        self._active = False
        self.reckoning = DeadReckoning(config.dead_reckoning_s, config.dead_reckoning_mm)
        self._Ps = tuple(est.global_P for est in self.estimators)
        law = config.law
        self.loop: LoopModel = (
            preplan.loop
            if config.identify and preplan.loop is not None
            else assumed_loop(period_s, law.max_joint_speed, law.max_joint_accel)
        )
        self.gains: LoopGains = derive_gains(
            self.loop,
            period_s,
            phase_margin_deg=config.phase_margin_deg,
            integral=config.integral,
            predicted=config.predict,
            accel_margin=config.planner_accel_margin,
            jerk_factor=config.planner_jerk_factor,
            rated_speed=law.max_joint_speed,
            rated_accel=law.max_joint_accel,
        )
        self.k = self.gains.k if config.auto_gain else law.k
        self.k_i = integral_gain(self.k) if config.integral else 0.0
        self._law = replace(law, k=self.k)
        # a still target's: the same jerk's share of the acceleration (ramps as long)
        still_accel = min(self.gains.max_accel, config.still_step_rad_s / period_s)
        still_limits = JointLimits(
            self.gains.max_speed,
            still_accel,
            self.gains.max_jerk * still_accel / self.gains.max_accel,
        )
        # the servo model's acceleration limit (the predictor's; the planner's is a margin below)
        self.servo = ServoModel(self.loop, self.loop.accel_limit(law.max_joint_accel))
        landing = (
            Landing(self.loop.tau_s, period_s, config.landing_holds)
            if config.landing_holds
            else None
        )
        self.blend = PlanBlend(
            InterceptPlanner(landing) if config.planner else None,
            JointLimits(self.gains.max_speed, self.gains.max_accel, self.gains.max_jerk),
            still_limits,
            config.blend_mm,
            self.servo,
            period_s,
        )
        self._z = np.zeros(3)  # integral of J_csm⁺ e, mm·s

    def sent(self, q_dot: ArrayLike) -> None:
        """The command the drives were actually sent for the last :meth:`step`, shape
        (3,), rad/s, where a safety filter after this controller changed it (the
        console's supervisor: its speed and acceleration limits, a stop's ramp). The
        servo model predicts the joints from what was sent."""
        self.servo.sent(q_dot)

    # --- operator actions ---------------------------------------------------------------
    def track_marker(self) -> None:
        """Servo onto the detected target ring (s* from the images)."""
        self.tracker.track_marker()
        self._z = np.zeros(3)

    def set_target_pixels(self, s_star: ArrayLike) -> None:
        """Servo onto fixed image points s* (shape (2N,), px), e.g. from clicks."""
        self.tracker.set_target_pixels(s_star)  # bad input raises before anything changes
        self._z = np.zeros(3)

    def start(self) -> None:
        if self.state is LoopState.FAULT:
            raise RuntimeError(f"reset the fault first: {self.fault_message}")
        self._active = True
        self.state = LoopState.APPROACHING
        self._z = np.zeros(3)
        self.blend.reset()

    def stop(self) -> None:
        self._active = False
        if self.state is not LoopState.FAULT:
            self.state = LoopState.IDLE

    def reset(self) -> None:
        """Clear a fault; does not move and does not start."""
        self._active = False
        self.fault_message = ""
        self.state = LoopState.IDLE
        self.tracker.reset()
        self.reckoning.reset()

    # --- the cycle ------------------------------------------------------------------------
    def step(self, obs: Observation) -> CycleResult:
        """Run one cycle on ``obs``; never raises — a fault zeroes the command."""
        t_start, cpu_start = time.perf_counter(), time.thread_time()
        theta = np.asarray(obs.encoders, dtype=np.float64)
        zero = np.zeros(3)
        dets: tuple[FrameDetections, ...] = ()
        s = s_star = s_star_dot = e = None
        detect_cpu = 0.0
        plan = None
        try:
            if theta.shape != (3,) or not np.isfinite(theta).all():
                raise ValueError(f"encoder reading is not 3 finite angles: {theta!r}")
            self.servo.read(obs.t, theta)
            p_nom = forward_kinematics(theta, self.geom)
            # where the view parameters put the end-effector (hints and dead reckoning)
            s_model = project_views(self._Ps, p_nom)
            # the instant the frames show: their stamp less the identified latency
            t_frame = float(np.mean(obs.frame_times)) - self.loop.camera_latency_s
            prediction = self.reckoning.prediction(s_model)
            detect_start = time.thread_time()
            dets = self.tracker.detect(obs.frames, t_frame, prediction)
            detect_cpu = time.thread_time() - detect_start
            s = self.reckoning.disc(self.tracker.disc(dets), p_nom, s_model, obs.t)
            target = self.tracker.target(dets, t_frame, self._Ps)
            s_star = velocity = accel = None
            self.blend.follow_stillness(target)
            if target is not None:
                # fed forward in proportion to the filter's evidence that the target
                # moves at all (1 without its motion test)
                s_star, velocity, accel = (
                    target.position,
                    target.moving * target.velocity,
                    target.moving
                    * trusted_acceleration(
                        target.acceleration,
                        target.acceleration_std,
                        csm_jacobian(self._Ps, p_nom, self._law.jacobian_mode),
                        self.config.shrink_acceleration,
                    ),
                )
            if s_star is not None:
                self._Ps = tuple(
                    est.fit(s_star[2 * c : 2 * c + 2]) for c, est in enumerate(self.estimators)
                )
            if s is not None and s_star is not None:
                e = s_star - s
            q_dot, state, message, s_star_dot, plan = self._command(
                obs.t, t_frame, theta, p_nom, s, s_star, velocity, accel
            )
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            self.fault_message = f"{type(exc).__name__}: {exc}"
            self._active = False
            q_dot, state, message, plan = zero, LoopState.FAULT, self.fault_message, None
        self.servo.command(obs.t + self.loop.delay_s, q_dot)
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
            s=s,
            s_star=s_star,
            s_star_dot=s_star_dot,
            e=e,
            Ps=self._Ps,
            plan=plan,
        )

    def _command(
        self,
        t_now: float,
        t_frame: float,
        theta: FloatArray,
        p_nom: FloatArray,
        s: FloatArray | None,
        s_star: FloatArray | None,
        velocity: FloatArray | None,
        accel: FloatArray | None,
    ) -> tuple[FloatArray, LoopState, str, FloatArray | None, CyclePlan | None]:
        """The command, the state, its message, the feed-forward ṡ* used and the intercept
        plan that shaped the command (None: none did)."""
        zero = np.zeros(3)
        cfg = self.config
        if velocity is None or accel is None:
            s_star_dot = None
        else:
            # fed forward as it will be a servo lag after the command acts
            lead = (
                t_now + self.loop.delay_s - t_frame + self.loop.tau_s
                if cfg.auto_gain
                else cfg.feedforward_lead_s
            )
            s_star_dot = velocity + accel * lead
        if self.state is LoopState.FAULT:
            return zero, LoopState.FAULT, self.fault_message, s_star_dot, None
        if not self._active:
            return zero, LoopState.IDLE, "not started", s_star_dot, None
        if s is None or s_star is None or s_star_dot is None or velocity is None:
            what = "end-effector marker" if s is None else "target"
            return zero, LoopState.LOST, f"{what} not visible in every camera", s_star_dot, None
        theta_c, p_c, s_c, s_star_c = theta, p_nom, s, s_star
        omega_c = self.servo.omega
        if cfg.predict:
            # Smith predictor: everything as it will be when this command acts
            t_act = t_now + self.loop.delay_s
            theta_c, omega_c = self.servo.ahead(theta, t_now, t_act)
            p_c = forward_kinematics(theta_c, self.geom)
            p_frame = forward_kinematics(self.servo.theta_at(t_frame, theta, t_now), self.geom)
            s_c = s + project_views(self._Ps, p_c) - project_views(self._Ps, p_frame)
            s_star_c = s_star + velocity * (t_act - t_frame)
        extra = self.k_i * self._z if cfg.integral else None
        out = compute_joint_velocity(
            theta_c, self._Ps, s_c, s_star_c, s_star_dot, self.geom, self._law, p_c, extra
        )
        q_dot = out.q_dot
        plan = None
        moving = float(np.abs(s_star_dot).max()) > cfg.moving_threshold_px_s
        if self.blend.planner is not None and out.x_err is not None and out.x_ff is not None:
            q_dot, plan = self.blend.blend(
                q_dot,
                theta_c,
                omega_c,
                p_c,
                out.x_err,
                out.x_ff,
                out.x_dot,
                moving,
                self.k,
                self._law.max_joint_speed,
                self.geom,
            )
        if cfg.integral and plan is None and not out.saturated and out.x_err is not None:
            # anti-windup: held while the planner has any share of the command (the
            # approach: integrating its tail winds up an overshoot,
            # docs/loop-identification.md §4) or the command saturates; the integral is
            # for the steady offset
            bound = cfg.integral_limit_mm_s / max(self.k_i, 1e-9)
            self._z = np.clip(self._z + out.x_err * self.period_s, -bound, bound)
        if (
            cfg.stiction_compensation > 0
            and not out.converged
            and np.max(np.abs(out.e)) > cfg.stiction_min_error_px
        ):
            small = (np.abs(q_dot) > 0) & (np.abs(q_dot) < cfg.stiction_compensation)
            q_dot = np.where(small, np.sign(q_dot) * cfg.stiction_compensation, q_dot)
        if moving:
            return q_dot, LoopState.TRACKING, "following the moving target", s_star_dot, plan
        if out.converged:
            return q_dot, LoopState.HOLDING, "within the convergence threshold", s_star_dot, plan
        return q_dot, LoopState.APPROACHING, "approaching the target", s_star_dot, plan


def _build_csm(
    geom: DeltaGeometry,
    preplan: PreplanSamples,
    period_s: float,
    drive: DriveLimits,
    config: ControllerConfig | None,
    detector: DetectorConfig | None,
) -> CSMController:
    """The registry's factory of a CSM controller (``config`` carries the drive limits
    and the detector already: ``csm_console.controller.study.trials.make_controller``)."""
    assert config is not None
    return CSMController(geom, preplan, config, period_s)


CONTROLLERS.register(
    ControllerKind(
        name="paper",
        summary="the method as published (Loredo et al. 2022): eq (21), Kalman feed-forward, "
        "the 1 px stop rule",
        build=_build_csm,
        config=lambda k, kalman: paper_config(k, kalman=kalman),
    )
)
CONTROLLERS.register(
    ControllerKind(
        name="improved",
        summary="exact J_csm, the loop identified and its gains derived, latency predicted, "
        "a tremor-aware target filter and a minimum-time intercept",
        build=_build_csm,
        # at a given gain, the gain rule stands aside
        config=lambda k, kalman: improved_config(k, kalman=kalman, auto_gain=False),
        own_config=lambda kalman: improved_config(kalman=kalman),
        options=IMPROVED_OPTIONS,
        switches=IMPROVED_SWITCHES,
    )
)
