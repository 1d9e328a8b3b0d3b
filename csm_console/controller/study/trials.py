"""One trial model, shared by the bench (virtual clock) and the console (real clock).

A trial of a protocol (docs/math.md §8) is: the scene the protocol puts in front of the
cameras (:func:`scene_for`), the controller it runs (:func:`make_controller`), the rules
that end it (:class:`TrialMonitor`: the static hold, the protocol's duration) and its
score on plain arrays (:func:`score_arrays`). Both drivers start it from the rig's home
pose (``RigConfig.home()``): the bench's simulated robot is built there, the console
moves there first with a planned joint move (``csm_console.controller.control.joint_move``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.catalog import CONTROLLERS
from csm_console.controller.control.controllers import ControllerConfig
from csm_console.controller.control.cycle import CycleResult
from csm_console.controller.control.overrides import apply_overrides
from csm_console.controller.control.preplan import PreplanSamples
from csm_console.controller.control.registry import Controller
from csm_console.controller.math.camera_space import triangulate
from csm_console.controller.math.kinematics import DeltaGeometry
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.sim.scenes import ConveyorScene, FreehandScene, Scene, StaticScene
from csm_console.controller.vision.detector import DetectorConfig

__all__ = [
    "CONTROLLERS",
    "OWN",
    "SMOOTHNESS_TARGET",
    "STATIC_DURATION_S",
    "STATIC_HOLD_CYCLES",
    "STATIC_REACHED_MM",
    "STATIC_REACHED_PX",
    "Protocol",
    "TrialMonitor",
    "TrialSpec",
    "make_controller",
    "scene_for",
    "score_arrays",
    "smoothness_arrays",
    "vms_error",
]

Protocol = Literal["static", "conveyor", "freehand"]
# gain_key of improved's own configuration: gains derived from the identified loop
OWN = "own"

STATIC_DURATION_S = 12.0  # a static trial's longest run, s
STATIC_HOLD_CYCLES = 50  # a static trial ends this many cycles after reaching the target
STATIC_REACHED_MM = 2.0  # reached: ground-truth error below this, mm
STATIC_REACHED_PX = 1.0  # reached, where no ground truth exists: max |e| below this, px
APPROACH_S = 0.5  # a static trial's smoothness is scored from this time on, s
# the command's smoothness targets: mean |Δq̇| per 48 ms cycle, rad/s (docs/bench.md)
SMOOTHNESS_TARGET = {"static": 0.05, "conveyor": 0.03, "freehand": 0.05}


@dataclass(frozen=True)
class TrialSpec:
    """One trial of a protocol.

    Attributes:
        controller: a registered controller's name ("paper", "improved", "kinematic", …).
        protocol: "static", "conveyor" or "freehand".
        seed: trial seed (target, image noise, ripple phase, hand wander).
        gain: k of eq (26); gain_key labels it in reports ("2.3", …, or "own": the
            controller derives its gains from the loop, and ``gain`` is unused, 0).
        kalman: Kalman feedforward on.
        target: static target, mm; speed: conveyor speed, mm/s; path: freehand path.
        group: index of the static target (repetitions share it).
        ablation: for the ablation study: the label of the controller's switch reverted
            to the paper's choice (``Switch.label``), or ALL_ON; "" outside it.
        overrides: ControllerConfig fields set last, as (dotted field path, value)
            pairs (``("law.rcond", 1e-5)``; see csm_console.controller.control.overrides).
    """

    controller: str
    protocol: Protocol
    seed: int
    gain: float
    gain_key: str
    kalman: bool = True
    target: tuple[float, float, float] | None = None
    speed: float | None = None
    path: str | None = None
    group: int = 0
    ablation: str = ""
    overrides: tuple[tuple[str, object], ...] = ()


def scene_for(spec: TrialSpec, duration_s: float | None = None) -> tuple[Scene, float]:
    """The protocol's scene and the trial's maximum duration, s.

    Args:
        spec: the trial (a static one needs ``target``, mm; a conveyor one ``speed``,
            mm/s; a freehand one ``path``).
        duration_s: a shorter run than the protocol's, s (None: the protocol's own).
    Raises:
        ValueError: the spec lacks its protocol's parameter.
    """
    if spec.protocol == "static":
        if spec.target is None:
            raise ValueError("a static trial needs a target")
        longest = duration_s or STATIC_DURATION_S
        return StaticScene(position=spec.target, duration_s=longest), longest
    rng = np.random.default_rng(spec.seed)
    scene: Scene
    if spec.protocol == "conveyor":
        if spec.speed is None:
            raise ValueError("a conveyor trial needs a speed")
        scene = ConveyorScene(speed=spec.speed, phase=float(rng.uniform(0, 2 * math.pi)))
    else:
        if spec.path is None:
            raise ValueError("a freehand trial needs a path")
        scene = FreehandScene(path=spec.path, seed=spec.seed)
    longest = scene.duration_s
    return scene, min(duration_s, longest) if duration_s else longest


def controller_config(spec: TrialSpec) -> ControllerConfig:
    """The configuration of ``spec``'s controller (one with a :class:`ControllerConfig`),
    before the drives' limits and the overrides: its own (gain key "own") or at the
    spec's gain, with the ablation study's switch reverted when ``spec.ablation`` names
    one of its switches.

    Raises:
        ValueError: an unknown controller, or one without a configuration.
    """
    kind = CONTROLLERS.get(spec.controller)
    if kind.config is None:
        raise ValueError(f"the {spec.controller} controller has no CSM configuration")
    if spec.gain_key == OWN and kind.own_config is not None:
        config = kind.own_config(spec.kalman)
    else:
        config = kind.config(spec.gain, spec.kalman)
    switch = kind.switch(spec.ablation) if spec.ablation else None
    return config if switch is None else switch.off(config)


def make_controller(
    spec: TrialSpec,
    geom: DeltaGeometry,
    preplan: PreplanSamples,
    period_s: float,
    drive: DriveLimits,
    *,
    config: ControllerConfig | None = None,
    detector: DetectorConfig | None = None,
) -> Controller:
    """The trial's controller, built by its registered factory.

    Args:
        spec: the trial (its controller, gain, Kalman switch, ablation and overrides).
        geom: the nominal model (``DeltaGeometry``).
        preplan: the pre-plan's samples.
        period_s: the control period, s.
        drive: the rig's drive limits (:class:`DriveLimits`): a controller saturates its
            commands at ``max_joint_speed``, rad/s (whole vector, keeping the direction),
            and a planner never plans beyond ``max_joint_accel``, rad/s², which is also
            its model's limit where the identification did not see the drives reach
            one and they demanded less (``LoopModel.accel_limit``).
        config: the configuration to use instead of ``controller_config(spec)`` (the
            console's switches); the limits, the detector and ``spec.overrides`` still
            apply.
        detector: the marker detector's settings (None: the defaults).
    """
    kind = CONTROLLERS.get(spec.controller)
    if kind.config is None:
        return kind.build(geom, preplan, period_s, drive, None, detector)
    config = config or controller_config(spec)
    config = replace(config, law=replace(config.law, drive=drive))
    if detector is not None:
        config = replace(config, detector=detector)
    if spec.overrides:
        config = apply_overrides(config, dict(spec.overrides), what="ControllerConfig")
    return kind.build(geom, preplan, period_s, drive, config, detector)


@dataclass
class TrialMonitor:
    """The stop and hold rules of one trial, fed one cycle at a time.

    A static trial ends :data:`STATIC_HOLD_CYCLES` cycles after the target is first
    reached (ground-truth error below :data:`STATIC_REACHED_MM`, or, without ground
    truth, max |e| below :data:`STATIC_REACHED_PX`); every trial ends before a cycle that
    would start at or after ``duration_s``.

    Attributes:
        protocol: "static", "conveyor", "freehand" (or the console's "current": no hold).
        duration_s: the longest run, s (trial time).
        reached: index of the first cycle at the target (static), or -1.
        t, true_err_mm, vms_err_mm, e_px: the per-cycle records: trial time, s; the
            ground-truth and vision measuring system's 3D errors, mm (NaN: unknown);
            max |e|, px (NaN: unknown).
    """

    protocol: str
    duration_s: float
    reached: int = -1
    t: list[float] = field(default_factory=list)
    true_err_mm: list[float] = field(default_factory=list)
    vms_err_mm: list[float] = field(default_factory=list)
    e_px: list[float] = field(default_factory=list)

    def record(self, t: float, true_err_mm: float, vms_err_mm: float, e_px: float) -> None:
        """One cycle: its trial time, s, and its errors (NaN where unknown)."""
        self.t.append(t)
        self.true_err_mm.append(true_err_mm)
        self.vms_err_mm.append(vms_err_mm)
        self.e_px.append(e_px)
        if self.protocol == "static" and self.reached < 0:
            close = (
                true_err_mm < STATIC_REACHED_MM
                if math.isfinite(true_err_mm)
                else e_px < STATIC_REACHED_PX
            )
            if close:
                self.reached = len(self.t) - 1

    @property
    def held(self) -> bool:
        """A static trial has held the target for its hold cycles."""
        return self.reached >= 0 and len(self.t) - 1 >= self.reached + STATIC_HOLD_CYCLES

    def done(self, t_next: float) -> bool:
        """The trial ends before the cycle that would start at ``t_next`` (trial time, s)."""
        if self.protocol == "static" and self.reached >= 0:
            return self.held
        return t_next >= self.duration_s

    def score(self, moving_s: float = math.inf) -> dict[str, float]:
        """The protocol's metrics of the cycles recorded so far (see :func:`score_arrays`)."""
        return score_arrays(
            self.protocol,
            np.asarray(self.t, float),
            np.asarray(self.true_err_mm, float),
            np.asarray(self.vms_err_mm, float),
            self.reached,
            moving_s,
        )


def _rms(x: FloatArray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def score_arrays(
    protocol: str,
    t: FloatArray,
    true_err_mm: FloatArray,
    vms_err_mm: FloatArray,
    reached: int = -1,
    moving_s: float = math.inf,
) -> dict[str, float]:
    """The protocol's metrics (docs/math.md §8).

    Args:
        protocol: "static", "conveyor" or "freehand".
        t: cycle times, shape (n,), s (trial time), n ≥ 1.
        true_err_mm: ground-truth 3D error per cycle, shape (n,), mm (NaN: unknown).
        vms_err_mm: the vision measuring system's 3D error, shape (n,), mm (NaN: unknown).
        reached: static: index of the first cycle at the target, or -1.
        moving_s: freehand: how long the hand moves, s (the scene's ``moving_s``).
    Returns:
        static: error_mm, vms_error_mm (last cycle), duration_s (to reach), completed
        (1.0 when held for the hold cycles); conveyor: rms_mm, vms_rms_mm over the second
        half; freehand: rms_mm, vms_rms_mm over the second half of the motion, final_mm,
        vms_final_mm over the last 5 cycles.
    """
    err, vms = true_err_mm, vms_err_mm
    if len(t) == 0:
        raise ValueError("a trial with no cycle has no score")
    if protocol == "static":
        ok = reached >= 0 and len(err) > reached + STATIC_HOLD_CYCLES
        return {
            "error_mm": float(err[-1]),
            "vms_error_mm": float(vms[-1]),
            "duration_s": float(t[reached]) if reached >= 0 else float(t[-1]),
            "completed": float(ok),
        }
    if protocol == "conveyor":
        half = len(err) // 2
        return {"rms_mm": _rms(err[half:]), "vms_rms_mm": _rms(vms[half:])}
    if protocol != "freehand":
        raise ValueError(f"unknown protocol {protocol!r}")
    idx = np.flatnonzero(t < moving_s)
    second = idx[len(idx) // 2 :]
    tail = slice(max(0, len(err) - 5), len(err))
    return {
        "rms_mm": _rms(err[second]),
        "vms_rms_mm": _rms(vms[second]),
        "final_mm": float(np.mean(err[tail])),
        "vms_final_mm": float(np.nanmean(vms[tail]))
        if np.any(np.isfinite(vms[tail]))
        else math.nan,
    }


def vms_error(result: CycleResult) -> float:
    """The vision measuring system's 3D error (docs/math.md §6): triangulate both markers."""
    dets = result.detections
    if (
        result.Ps is None
        or not dets
        or not all(d.disc.uv is not None and d.ring.uv is not None for d in dets)
    ):
        return math.nan
    disc = np.stack([d.disc.uv for d in dets if d.disc.uv is not None])
    ring = np.stack([d.ring.uv for d in dets if d.ring.uv is not None])
    pts = triangulate(result.Ps, np.stack([disc, ring], axis=1))
    return float(np.linalg.norm(pts[0] - pts[1]))


def smoothness_window(protocol: str, t: FloatArray, moving_s: float = math.inf) -> slice:
    """The cycles a trial's smoothness is scored over: the conveyor's scored second
    half; the freehand's second half of the motion *and* the hand's dead stop after it
    (the step that stop may need is counted, not hidden); a static trial from
    :data:`APPROACH_S` on (the first step from rest is the approach's start).

    Args:
        protocol: "static", "conveyor", "freehand" (anything else: the whole trial).
        t: cycle times, shape (n,), s (trial time).
        moving_s: freehand: how long the hand moves, s.
    """
    n = len(t)
    if protocol == "conveyor":
        return slice(n // 2, n)
    if protocol == "freehand":
        moving = int(np.count_nonzero(t < moving_s))
        return slice(moving // 2, n)
    if protocol == "static":
        return slice(int(np.searchsorted(t, APPROACH_S)), n)
    return slice(0, n)


def smoothness_arrays(
    protocol: str,
    t: FloatArray,
    q_dot: FloatArray,
    max_joint_accel: float,
    moving_s: float = math.inf,
) -> dict[str, float]:
    """How smooth a trial's joint-velocity command was over its scored window
    (:func:`smoothness_window`; docs/bench.md).

    The change of the command from one cycle to the next, Δq̇_k = q̇_k − q̇_{k−1} (eq. S1),
    is what a drive sees as a current step; the acceleration the command implies is
    Δq̇_k / Δt_k (eq. S2). A cycle is *clipped* where max_i |Δq̇_k,i| exceeds
    ``max_joint_accel``·Δt_k: there the console's safety filter cuts the command
    (``csm_console.controller.control.safety.limit_command``), so the controller asked for more than
    the drives can give (eq. S3).

    Args:
        protocol: "static", "conveyor" or "freehand".
        t: cycle times, shape (n,), s.
        q_dot: the commands, shape (n, 3), rad/s.
        max_joint_accel: the drives' acceleration limit, rad/s².
        moving_s: freehand: how long the hand moves, s.
    Returns:
        dq_mean_rad_s: mean |Δq̇| over joints and cycles, rad/s per cycle;
        dq_p99_rad_s: its 99th percentile; dq_max_rad_s: its largest;
        qddot_rms_rad_s2: RMS of eq. S2 over joints and cycles, rad/s²;
        clipped_cycles: how many cycles eq. S3 counts, and clipped_share their share;
        stop_step_rad_s: freehand: the largest |Δq̇| once the hand has stopped (NaN for
        the other protocols); dq_p99_start_rad_s: the p99 of |Δq̇| over the whole
        trial from :data:`APPROACH_S` on, whatever the protocol's window (a conveyor's
        intercept and a hand's first seconds, which the scored window leaves out).
        NaN throughout when the window has under two cycles.
    """
    window = smoothness_window(protocol, t, moving_s)
    tt = np.asarray(t, float)[window]
    q = np.asarray(q_dot, float).reshape(len(t), 3)[window]
    nan = math.nan
    if len(tt) < 2:
        keys = (
            "dq_mean_rad_s",
            "dq_p99_rad_s",
            "dq_max_rad_s",
            "qddot_rms_rad_s2",
            "dq_p99_start_rad_s",
        )
        return {
            **dict.fromkeys(keys, nan),
            "clipped_cycles": 0.0,
            "clipped_share": nan,
            "stop_step_rad_s": nan,
        }
    dq = np.abs(np.diff(q, axis=0))  # (S1)
    dt = np.diff(tt)
    qddot = dq / dt[:, None]  # (S2)
    clipped = int(np.count_nonzero(dq.max(axis=1) > max_joint_accel * dt * (1 + 1e-9)))  # (S3)
    stopped = tt[1:] >= moving_s
    start = smoothness_window("static", t)  # from APPROACH_S on
    dq_start = np.abs(np.diff(np.asarray(q_dot, float).reshape(len(t), 3)[start], axis=0))
    return {
        "dq_mean_rad_s": float(dq.mean()),
        "dq_p99_rad_s": float(np.percentile(dq, 99)),
        "dq_max_rad_s": float(dq.max()),
        "qddot_rms_rad_s2": float(np.sqrt(np.mean(qddot * qddot))),
        "clipped_cycles": float(clipped),
        "clipped_share": clipped / len(dt),
        "stop_step_rad_s": float(dq[stopped].max())
        if protocol == "freehand" and stopped.any()
        else nan,
        "dq_p99_start_rad_s": float(np.percentile(dq_start, 99)) if dq_start.size else nan,
    }
