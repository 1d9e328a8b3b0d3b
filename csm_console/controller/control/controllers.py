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
from collections import deque
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.control.controller_config import (
    IMPROVED_OPTIONS,
    IMPROVED_SWITCHES,
    ControllerConfig,
    improved_config,
    paper_config,
)
from csm_console.controller.control.cycle import CyclePlan, CycleResult, LoopState
from csm_console.controller.control.intercept import InterceptPlanner, JointLimits, Landing
from csm_console.controller.control.preplan import PreplanSamples
from csm_console.controller.control.registry import CONTROLLERS, ControllerKind
from csm_console.controller.control.rig import Observation
from csm_console.controller.control.tracking import MarkerTracker, TrackedTarget
from csm_console.controller.math.camera_space import (
    ViewParameterEstimator,
    project_views,
)
from csm_console.controller.math.control_law import compute_joint_velocity, saturate
from csm_console.controller.math.gains import (
    LoopGains,
    derive_gains,
    integral_gain,
)
from csm_console.controller.math.identification import LoopModel, assumed_loop
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    forward_kinematics,
    inverse_jacobian,
)
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.math.prediction import advance_joints, command_at
from csm_console.controller.vision.detector import DetectorConfig, FrameDetections

__all__ = [
    "CSMController",
    "ControllerConfig",
    "improved_config",
    "paper_config",
]

FloatArray = NDArray[np.float64]

# frames in a row the motion test must say "moving" before a target the planner treats
# as still counts as moving again (4 frames, 0.19 s at 20.8 Hz: the consistency test's
# fast window)
STILL_RELEASE_FRAMES = 4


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
        self._disc_offset: FloatArray | None = None  # s_measured − s_model, px
        self._disc_seen: tuple[float, FloatArray] | None = None  # (t, p_nom) last seen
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
        self._limits = JointLimits(self.gains.max_speed, self.gains.max_accel, self.gains.max_jerk)
        # a still target's: the same jerk's share of the acceleration (ramps as long)
        still_accel = min(self.gains.max_accel, config.still_step_rad_s / period_s)
        self._still_limits = JointLimits(
            self.gains.max_speed,
            still_accel,
            self.gains.max_jerk * still_accel / self.gains.max_accel,
        )
        # the servo model's acceleration limit (the predictor's; the planner's is a margin below)
        self._servo_accel = self.loop.accel_limit(law.max_joint_accel)
        landing = (
            Landing(self.loop.tau_s, period_s, config.landing_holds)
            if config.landing_holds
            else None
        )
        self._planner = InterceptPlanner(landing) if config.planner else None
        self._engaged = False  # the planner had a share of the last command
        self._target_still = False  # the planner treats the target as still
        self._moving_frames = 0  # … and the frames in a row its motion test said moving
        self._last_gap: FloatArray | None = None  # last cycle's v − x_servo, mm/s
        self._encoders: deque[tuple[float, FloatArray]] = deque(maxlen=8)
        self._schedule: deque[tuple[float, FloatArray]] = deque(maxlen=8)
        self._omega = np.zeros(3)  # the servo model's joint speeds at _t_model
        self._t_model: float | None = None
        self._z = np.zeros(3)  # integral of J_csm⁺ e, mm·s

    def sent(self, q_dot: ArrayLike) -> None:
        """The command the drives were actually sent for the last :meth:`step`, shape
        (3,), rad/s, where a safety filter after this controller changed it (the
        console's supervisor: its speed and acceleration limits, a stop's ramp). The
        servo model predicts the joints from what was sent."""
        if self._schedule:
            t_act, _ = self._schedule[-1]
            self._schedule[-1] = (t_act, np.array(q_dot, dtype=np.float64))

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
        self._engaged, self._last_gap = False, None
        self._target_still, self._moving_frames = False, 0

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
        self._disc_offset = None
        self._disc_seen = None

    # --- the cycle ------------------------------------------------------------------------
    def _end_effector(
        self,
        dets: tuple[FrameDetections, ...],
        p_nom: FloatArray,
        s_model: FloatArray,
        t: float,
    ) -> FloatArray | None:
        """s from the images; while the disc is hidden, dead-reckon it from the encoders
        through the view parameters (``s_model``, the projection of the nominal FK),
        keeping the last measured offset."""
        s = self.tracker.disc(dets)
        if s is not None:
            self._disc_offset = s - s_model
            self._disc_seen = (t, p_nom)
            return s
        if self._disc_offset is None or self._disc_seen is None:
            return None
        t_seen, p_seen = self._disc_seen
        if (
            t - t_seen > self.config.dead_reckoning_s
            or float(np.linalg.norm(p_nom - p_seen)) > self.config.dead_reckoning_mm
        ):
            return None
        out: FloatArray = s_model + self._disc_offset
        return out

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
            self._encoders.append((obs.t, theta))
            self._advance_model(obs.t)
            p_nom = forward_kinematics(theta, self.geom)
            # where the view parameters put the end-effector (hints and dead reckoning)
            s_model = project_views(self._Ps, p_nom)
            # the instant the frames show: their stamp less the identified latency
            t_frame = float(np.mean(obs.frame_times)) - self.loop.camera_latency_s
            prediction = None if self._disc_offset is None else s_model + self._disc_offset
            detect_start = time.thread_time()
            dets = self.tracker.detect(obs.frames, t_frame, prediction)
            detect_cpu = time.thread_time() - detect_start
            s = self._end_effector(dets, p_nom, s_model, obs.t)
            target = self.tracker.target(dets, t_frame, self._Ps)
            s_star = velocity = accel = None
            self._follow_stillness(target)
            if target is not None:
                # fed forward in proportion to the filter's evidence that the target
                # moves at all (1 without its motion test)
                s_star, velocity, accel = (
                    target.position,
                    target.moving * target.velocity,
                    target.moving * self._trusted(target.acceleration, target.acceleration_std),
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
        self._schedule.append((obs.t + self.loop.delay_s, q_dot))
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

    def _follow_stillness(self, target: TrackedTarget | None) -> None:
        """Whether the planner treats the target as still (its gentler limits): once
        the filter's motion test says still (weight below ½), until it says moving for
        STILL_RELEASE_FRAMES frames in a row. Not yet known: moving. A moment's motion
        (the disc crossing the ring's edge close in) would otherwise swap the plan's
        limits for a cycle or two, and every swap is a step of the command."""
        if target is None:
            return
        if target.moving < 0.5:
            self._target_still, self._moving_frames = True, 0
        elif self._target_still:
            self._moving_frames += 1
            if self._moving_frames >= STILL_RELEASE_FRAMES:
                self._target_still = False

    def _trusted(self, accel: FloatArray, accel_std: FloatArray | None) -> FloatArray:
        """The target's acceleration as fed forward: with ``shrink_acceleration``, each
        coordinate shrunk by its signal-to-noise ratio, a²/(a² + σ_a²) (eq. F1; the
        minimum-MSE gain of an estimate whose own spread is σ_a): a hand's turn is fed
        forward, a belt's acceleration noise, which the feed-forward would extrapolate
        over the whole lead, is not."""
        if not self.config.shrink_acceleration or accel_std is None:
            return accel
        a2 = accel * accel
        out: FloatArray = accel * a2 / np.maximum(a2 + accel_std * accel_std, 1e-12)  # (F1)
        return out

    # --- the servo model (latency compensation) ---------------------------------------------
    def _advance_model(self, t: float) -> None:
        """Bring the servo model's joint speeds to time t (s) through the commands sent."""
        if self._t_model is not None and t > self._t_model:
            _, self._omega = advance_joints(
                np.zeros(3),
                self._omega,
                self._t_model,
                t,
                self._schedule,
                self.loop.tau_s,
                self.loop.max_speed,
                self._servo_accel,
            )
        self._t_model = t

    def _theta_at(self, t: float, theta: FloatArray, t_now: float) -> FloatArray:
        """Joint angles at time t (s): encoders interpolated in the past, the servo model
        ahead of the newest reading ``theta`` (at ``t_now``)."""
        if t >= t_now:
            th, _ = advance_joints(
                theta,
                self._omega,
                t_now,
                t,
                self._schedule,
                self.loop.tau_s,
                self.loop.max_speed,
                self._servo_accel,
            )
            return th
        times = [tt for tt, _ in self._encoders]
        values = np.stack([v for _, v in self._encoders])
        return np.array([np.interp(t, times, values[:, i]) for i in range(3)])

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
        omega_c = self._omega
        if cfg.predict:
            # Smith predictor: everything as it will be when this command acts
            t_act = t_now + self.loop.delay_s
            theta_c, omega_c = advance_joints(
                theta,
                self._omega,
                t_now,
                t_act,
                self._schedule,
                self.loop.tau_s,
                self.loop.max_speed,
                self._servo_accel,
            )
            p_c = forward_kinematics(theta_c, self.geom)
            p_frame = forward_kinematics(self._theta_at(t_frame, theta, t_now), self.geom)
            s_c = s + project_views(self._Ps, p_c) - project_views(self._Ps, p_frame)
            s_star_c = s_star + velocity * (t_act - t_frame)
        extra = self.k_i * self._z if cfg.integral else None
        out = compute_joint_velocity(
            theta_c, self._Ps, s_c, s_star_c, s_star_dot, self.geom, self._law, p_c, extra
        )
        q_dot = out.q_dot
        plan = None
        moving = float(np.abs(s_star_dot).max()) > cfg.moving_threshold_px_s
        if self._planner is not None and out.x_err is not None and out.x_ff is not None:
            q_dot, plan = self._blend_plan(
                q_dot, theta_c, omega_c, p_c, out.x_err, out.x_ff, out.x_dot, moving
            )
        if cfg.integral and plan is None and not out.saturated and out.x_err is not None:
            # anti-windup: held while the planner has any share of the command (the
            # approach: integrating its tail wound up an overshoot, 0.70 → 0.80 mm at
            # 120 mm/s when weighted by the servo's share) or the command saturates;
            # the integral is for the steady offset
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

    def _blend_plan(
        self,
        q_servo: FloatArray,
        theta_c: FloatArray,
        omega_c: FloatArray,
        p_c: FloatArray,
        x_err: FloatArray,
        x_ff: FloatArray,
        x_servo: FloatArray,
        moving: bool,
    ) -> tuple[FloatArray, CyclePlan | None]:
        """Blend the intercept plan's speeds into the servo's by how far the state is
        from what the servo alone would command: returns (q̇, the plan with its weight
        in (0, 1], or None where the servo alone commands). The landing commands the
        last holds only to a ``moving`` target: it is there to meet a target's speed,
        and a still one is better approached by ruckig's jerk-limited end (the step
        test's overshoot: 1.5 mm, against 1.9 mm with the landing, which commits to the
        identified delay).

        The servo commands the Cartesian velocity ``x_servo`` (k·x_err, the target's
        feed-forward ``x_ff`` and the integral); a platform moving at v (its predicted
        velocity J·ω, when the command acts) differs from it by v − x_servo, which the
        servo alone would have to take out at once, through the drives' lag and
        acceleration limit — an overshoot. The mismatch goes on for about the servo lag
        τ before the joints answer, then decays with the servo's own time constant 1/k:
        an overshoot of |v − x_servo|·(τ + 1/k). While a plan has a share of the
        command, the blend's distance is the larger of that and |x_err|, so the planner
        keeps the deceleration of a fast approach even once the predicted error has
        closed; from pure servoing only an error beyond the blend's lower bound starts a
        plan (a noisy feed-forward's mismatch started them on its own). Only the part of
        the mismatch that persists from the last cycle counts: a plan's own chatter
        reverses it every cycle (ruckig and the landing traded 1.3 rad/s steps on
        oblique-cameras, and the mismatch they made kept them engaged)."""
        lo, hi = self.config.blend_mm
        v_ee = np.linalg.solve(inverse_jacobian(theta_c, p_c, self.geom), omega_c)
        gap = v_ee - x_servo
        # the mismatch that persists from the last cycle (its component along the last
        # one): an approach's deceleration keeps its direction, a plan's own chatter
        # reverses it every cycle and keeps no plan engaged
        last_gap, self._last_gap = self._last_gap, gap
        persistent = (
            gap
            if last_gap is None
            else last_gap * max(0.0, float(gap @ last_gap) / max(float(last_gap @ last_gap), 1e-12))
        )
        mismatch = float(np.linalg.norm(persistent)) * (self.loop.tau_s + 1.0 / self.k)
        distance = float(np.linalg.norm(x_err))
        if self._engaged or distance > lo:
            distance = max(distance, mismatch)
        self._engaged = distance > lo
        if distance <= lo or self._planner is None:
            return q_servo, None
        u = min(1.0, (distance - lo) / (hi - lo))
        weight = u * u * (3.0 - 2.0 * u)  # smoothstep: no jump at either end
        # the joints' acceleration when this command acts, under the previous command
        t_act = (self._t_model or 0.0) + self.loop.delay_s
        last_command = command_at(self._schedule, t_act)
        accel = (last_command - omega_c) / self.loop.tau_s
        # the plan's speed read a servo lag and a period ahead: the command holds for a
        # period and the joints reach it a lag later (half a period overshot a step)
        lead = self.loop.tau_s + self.period_s
        try:
            plan = self._planner.plan(
                theta_c,
                omega_c,
                accel,
                p_c + x_err,
                x_ff,
                self.geom,
                self._still_limits if self._target_still else self._limits,
                lead,
                land=moving,
                last_command=last_command,
            )
        except ValueError:  # the meeting point is out of reach: servo only
            return q_servo, None
        q_dot, _ = saturate(
            weight * plan.q_dot + (1.0 - weight) * q_servo, self._law.max_joint_speed
        )
        return q_dot, CyclePlan(
            t_act=t_act,
            t_meet=t_act + plan.duration_s,
            meeting_mm=plan.meeting_mm,
            landing=plan.landing,
            weight=weight,
        )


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
