"""The paper's three experiments on the simulated rig (docs/math.md §8) and their metrics.

A trial runs the real control loop (rendered images, OpenCV detection, eq (17) weights,
eq (26)) under a virtual clock; ground truth is recorded beside every cycle only to
score it. The same trial seed gives the same target, image noise and belt ripple to every
controller.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.catalog import CONTROLLERS
from csm_console.controller.control.clocks import VirtualClock
from csm_console.controller.control.controller_config import PAPER_FILTER, ControllerConfig
from csm_console.controller.control.cycle import CycleResult, LoopState
from csm_console.controller.control.loop import run_loop
from csm_console.controller.control.preplan import (
    PreplanRunner,
    PreplanSamples,
    preplan_grid,
    serpentine,
)
from csm_console.controller.control.rig import Closeable, Observation
from csm_console.controller.math.kinematics import DeltaGeometry, as_point
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.sim.rig import RigConfig
from csm_console.controller.sim.robot import TrueRobot
from csm_console.controller.sim.scenes import FREEHAND_PATHS, Scene, StaticScene
from csm_console.controller.sim.world import make_world
from csm_console.controller.study.reach import best_open_loop_rms, scored_rms_bound
from csm_console.controller.study.trials import (
    OWN,
    TrialMonitor,
    TrialSpec,
    make_controller,
    scene_for,
    score_arrays,
    smoothness_arrays,
    vms_error,
)
from csm_console.controller.vision.markers import DetectorConfig

__all__ = [
    "ABLATIONS",
    "CONTROLLERS",
    "CONVEYOR_GAINS",
    "CONVEYOR_SPEEDS",
    "OWN",
    "PAPER_FILTER",
    "TrialResult",
    "TrialSpec",
    "ablation_trials",
    "open_loop_best_mm",
    "profile_config",
    "protocol_trials",
    "reach_bound_mm",
    "run_preplan",
    "run_trial",
    "score",
    "static_targets",
    "vms_error",
    "with_overrides",
]

CONVEYOR_SPEEDS = (70.0, 95.0, 120.0)
CONVEYOR_GAINS = (2.3, 2.7, 3.1)
STATIC_GAIN = 2.3
FREEHAND_GAIN = 2.7


def profile_config(name: str) -> RigConfig:
    """Realism profiles: "paper" (48 ms period, docs/math.md §7) and "fast" (75 fps cameras)."""
    if name == "paper":
        return RigConfig()
    if name == "fast":
        return RigConfig(period_s=1.0 / 75.0)
    raise ValueError(f"unknown profile {name!r}; choose 'paper' or 'fast'")


@dataclass
class TrialResult:
    """Per-cycle records of one trial and its score.

    Attributes:
        t: cycle times, s; true_err_mm: ground-truth 3D error; vms_err_mm: the vision
        measuring system's 3D error (NaN where a marker was not seen); e_px: max |e| over
        the camera coordinates (NaN where unknown); e_vec: e per coordinate, shape
        (n, 2N), px; compute_ms: cycle compute time (wall clock); cpu_ms: the cycle's
        CPU time (not inflated by preemption); detect_cpu_ms: the part of it spent
        finding the markers;
        states: loop state per cycle; metrics: the protocol's score.
        plan_meet_t: when the controller's intercept plan of that cycle meets the target,
            s (NaN when none); plan_meet_mm: where, shape (n, 3), mm (nominal frame);
            plan_landing: whether that plan was the landing's (shape (n,), bool).
    """

    spec: TrialSpec
    t: FloatArray
    true_err_mm: FloatArray
    vms_err_mm: FloatArray
    e_px: FloatArray
    e_vec: FloatArray
    compute_ms: FloatArray
    cpu_ms: FloatArray
    detect_cpu_ms: FloatArray
    states: list[str]
    ee_mm: FloatArray
    target_mm: FloatArray
    q_dot: FloatArray
    metrics: dict[str, float] = field(default_factory=dict)
    plan_meet_t: FloatArray | None = None
    plan_meet_mm: FloatArray | None = None
    plan_landing: NDArray[np.bool_] | None = None


def static_targets(geom: DeltaGeometry, n: int, seed: int, margin_mm: float = 15.0) -> FloatArray:
    """n static targets drawn uniformly inside the workspace box, shape (n, 3), mm."""
    lo, hi = geom.workspace_bounds()
    out: FloatArray = np.random.default_rng(seed).uniform(lo + margin_mm, hi - margin_mm, (n, 3))
    return out


def _trial_seed(base: int, *parts: object) -> int:
    """A stable seed per trial, identical across controllers."""
    text = "/".join(str(p) for p in (base, *parts))
    h = 1469598103934665603
    for ch in text.encode():
        h = ((h ^ ch) * 1099511628211) % 2**64
    return h % 2**31


def protocol_trials(
    controllers: Sequence[str], geom: DeltaGeometry, seed: int, *, quick: bool = False
) -> list[TrialSpec]:
    """The paper's trials (30 static, 180 conveyor, 6 freehand per controller); ``quick``
    keeps one of each kind. ``improved`` also runs its own configuration (gain_key
    "own"), beside the paper's gains."""
    n_targets, reps, conveyor_reps = (2, 1, 1) if quick else (10, 3, 10)
    speeds = (70.0, 120.0) if quick else CONVEYOR_SPEEDS
    gains = (3.1,) if quick else CONVEYOR_GAINS
    paths = ("circle", "square") if quick else FREEHAND_PATHS
    targets = static_targets(geom, n_targets, seed)
    specs: list[TrialSpec] = []
    for name in controllers:
        tuned = [(0.0, OWN)] if CONTROLLERS.get(name).own_config is not None else []
        for i, target in enumerate(targets):
            for rep in range(reps):
                s = _trial_seed(seed, "static", i, rep)
                for gain, key in [(STATIC_GAIN, str(STATIC_GAIN)), *tuned]:
                    specs.append(
                        TrialSpec(name, "static", s, gain, key, target=as_point(target), group=i)
                    )
        for speed in speeds:
            for gain, key in [*((g, str(g)) for g in gains), *tuned]:
                for rep in range(conveyor_reps):
                    s = _trial_seed(seed, "conveyor", speed, rep)
                    for kalman in (True, False):
                        specs.append(
                            TrialSpec(name, "conveyor", s, gain, key, kalman=kalman, speed=speed)
                        )
        for path in paths:
            s = _trial_seed(seed, "freehand", path)
            for gain, key in [(FREEHAND_GAIN, str(FREEHAND_GAIN)), *tuned]:
                specs.append(TrialSpec(name, "freehand", s, gain, key, path=path))
    return specs


# What each of improved's additions buys: each of its registered switches reverted in
# turn to the paper's choice (csm_console.controller.control.controller_config)
ALL_ON = "all switches on"
ABLATIONS: dict[str, Callable[[ControllerConfig], ControllerConfig]] = {
    s.label: s.off for s in CONTROLLERS.get("improved").switches
}


def ablation_trials(
    geom: DeltaGeometry, seed: int, controller: str = "improved"
) -> list[TrialSpec]:
    """A controller (improved by default) in its own configuration with each of its
    registered switches reverted in turn (and with none): 10 static targets, 3 speeds ×
    3 belt phases, the six freehand paths."""
    kind = CONTROLLERS.get(controller)
    specs = []
    for name in (ALL_ON, *(s.label for s in kind.switches)):
        for i, target in enumerate(static_targets(geom, 10, seed)):
            specs.append(
                TrialSpec(
                    controller,
                    "static",
                    _trial_seed(seed, "static", i, 0),
                    0.0,
                    OWN,
                    target=as_point(target),
                    group=i,
                    ablation=name,
                )
            )
        for speed in CONVEYOR_SPEEDS:
            for rep in range(3):
                specs.append(
                    TrialSpec(
                        controller,
                        "conveyor",
                        _trial_seed(seed, "conveyor", speed, rep),
                        0.0,
                        OWN,
                        speed=speed,
                        ablation=name,
                    )
                )
        for path in FREEHAND_PATHS:
            specs.append(
                TrialSpec(
                    controller,
                    "freehand",
                    _trial_seed(seed, "freehand", path),
                    0.0,
                    OWN,
                    path=path,
                    ablation=name,
                )
            )
    return specs


def run_preplan(
    rig_config: RigConfig,
    true_robot: TrueRobot,
    noise_seed: int,
    rig_id: str,
    *,
    grid: FloatArray | None = None,
) -> tuple[PreplanSamples, int]:
    """Execute the pre-plan grid (or ``grid``, shape (N, 3), mm, base frame) on the
    simulated robot. Returns (samples, cycles run)."""
    geom = rig_config.nominal
    # the target ring stands still in view, where a lab sets it down for the pre-plan:
    # its held frames identify its noise (csm_console.controller.math.noise)
    rig = make_world(rig_config, true_robot=true_robot, noise_seed=noise_seed, scene=StaticScene())
    runner = PreplanRunner(
        geom,
        serpentine(preplan_grid(geom) if grid is None else grid),
        n_cameras=len(rig.cameras),
        period_s=rig_config.period_s,
        max_joint_speed=rig.drive_limits.max_joint_speed,
    )
    cycles = run_loop(
        rig,
        runner,
        VirtualClock(),
        rig_config.period_s,
        rig_config.exposure_s,
        should_stop=lambda t, last: runner.done,
    )
    if isinstance(rig, Closeable):  # MuJoCo's renderers hold GL contexts
        rig.close()
    ids = [f"sim-cam{c}" for c in range(len(rig.cameras))]
    return runner.samples(rig_id, ids), cycles


def run_trial(
    spec: TrialSpec,
    rig_config: RigConfig,
    true_robot: TrueRobot,
    preplan: PreplanSamples,
    detector: DetectorConfig | None = None,
) -> TrialResult:
    """Run one trial under a virtual clock and score it (the trial model of
    csm_console.controller.study.trials: its scene, controller, stop and hold rules and score);
    ``detector``: the marker detector's settings (None: the defaults)."""
    geom = rig_config.nominal
    scene, max_s = scene_for(spec)
    rig = make_world(rig_config, true_robot=true_robot, noise_seed=spec.seed, scene=scene)
    controller = make_controller(
        spec, geom, preplan, rig_config.period_s, rig.drive_limits, detector=detector
    )
    controller.track_marker()
    controller.start()
    monitor = TrialMonitor(spec.protocol, max_s)
    rec: dict[str, list[object]] = {
        k: []
        for k in (
            "e_vec",
            "ms",
            "cpu_ms",
            "detect_cpu_ms",
            "state",
            "ee",
            "target",
            "q_dot",
            "plan_t",
            "plan_mm",
            "plan_landing",
        )
    }
    n_coords = 2 * len(rig.cameras)
    t_mid = 0.5 * rig_config.exposure_s

    def on_cycle(obs: Observation, result: CycleResult) -> None:
        truth = rig.truth_at(obs.t + t_mid)
        e_px = float(np.max(np.abs(result.e))) if result.e is not None else math.nan
        monitor.record(obs.t, truth.error_mm, vms_error(result), e_px)
        rec["e_vec"].append(result.e if result.e is not None else np.full(n_coords, math.nan))
        rec["ms"].append(1e3 * result.compute_s)
        rec["cpu_ms"].append(1e3 * result.cpu_s)
        rec["detect_cpu_ms"].append(1e3 * result.detect_cpu_s)
        rec["state"].append(str(result.state))
        rec["ee"].append(truth.end_effector)
        rec["target"].append(truth.target)
        rec["q_dot"].append(result.q_dot)
        plan = result.plan
        rec["plan_t"].append(plan.t_meet if plan is not None else math.nan)
        rec["plan_mm"].append(plan.meeting_mm if plan is not None else np.full(3, math.nan))
        rec["plan_landing"].append(plan is not None and plan.landing)

    def should_stop(t: float, last: CycleResult | None) -> bool:
        if last is not None and last.state is LoopState.FAULT:
            return True
        return monitor.done(t)

    run_loop(
        rig,
        controller,
        VirtualClock(),
        rig_config.period_s,
        rig_config.exposure_s,
        should_stop=should_stop,
        on_cycle=on_cycle,
    )
    if isinstance(rig, Closeable):
        rig.close()
    result = TrialResult(
        spec=spec,
        t=np.asarray(monitor.t, float),
        true_err_mm=np.asarray(monitor.true_err_mm, float),
        vms_err_mm=np.asarray(monitor.vms_err_mm, float),
        e_px=np.asarray(monitor.e_px, float),
        e_vec=np.asarray(rec["e_vec"], float),
        compute_ms=np.asarray(rec["ms"], float),
        cpu_ms=np.asarray(rec["cpu_ms"], float),
        detect_cpu_ms=np.asarray(rec["detect_cpu_ms"], float),
        states=[str(s) for s in rec["state"]],
        ee_mm=np.asarray(rec["ee"], float),
        target_mm=np.asarray(rec["target"], float),
        q_dot=np.asarray(rec["q_dot"], float),
        plan_meet_t=np.asarray(rec["plan_t"], float),
        plan_meet_mm=np.asarray(rec["plan_mm"], float),
        plan_landing=np.asarray(rec["plan_landing"], bool),
    )
    result.metrics = monitor.score(scene.moving_s) | smoothness_arrays(
        spec.protocol,
        result.t,
        result.q_dot,
        rig.drive_limits.max_joint_accel,
        scene.moving_s,
    )
    return result


def score(result: TrialResult, scene: Scene, reached: int) -> dict[str, float]:
    """The protocol's metrics (docs/math.md §8) of a recorded trial
    (``csm_console.controller.study.trials.score_arrays``)."""
    return score_arrays(
        result.spec.protocol,
        result.t,
        result.true_err_mm,
        result.vms_err_mm,
        reached,
        scene.moving_s,
    )


def _reach_rig(
    config: RigConfig, geometry: DeltaGeometry
) -> tuple[FloatArray, DriveLimits, DeltaGeometry, float, float]:
    """csm_console.controller.study.reach's description of a simulated rig: (start pose, mm; the
    drives' limits; the robot's geometry; dead time, s; servo lag τ, s)."""
    return config.home(), config.drive_limits, geometry, config.dead_time_s, config.dynamics.tau_s


def reach_bound_mm(
    config: RigConfig, geometry: DeltaGeometry, times_s: ArrayLike, targets_mm: ArrayLike
) -> float:
    """The lowest RMS error, mm, any controller can have against ``targets_mm`` (shape
    (m, 3), mm) at ``times_s`` (shape (m,), s from the first frame) on a simulated rig:
    a robot of ``geometry`` (the nominal one, or a drawn robot's true one) at rest at
    the rig's start pose, through its drives, servo lag and dead time
    (:func:`csm_console.controller.study.reach.scored_rms_bound`)."""
    return scored_rms_bound(times_s, targets_mm, *_reach_rig(config, geometry))


def open_loop_best_mm(
    config: RigConfig,
    geometry: DeltaGeometry,
    cycles_s: ArrayLike,
    targets_mm: ArrayLike,
    scored_from: int,
) -> float:
    """The best RMS error, mm, over the cycles from ``scored_from`` on, of per-cycle joint
    commands that know the whole target path ``targets_mm`` (shape (n, 3), mm, at the
    cycles ``cycles_s``, shape (n,), s) in advance, on the rig and robot of
    :func:`reach_bound_mm` (:func:`csm_console.controller.study.reach.best_open_loop_rms`): an
    achievable score, above that bound."""
    return best_open_loop_rms(
        cycles_s, targets_mm, *_reach_rig(config, geometry), scored_from=scored_from
    )


def with_overrides(config: RigConfig, overrides: dict[str, object]) -> RigConfig:
    """Apply ``--rig`` overrides: top-level keys of RigConfig, and nested tables for its
    dataclass fields (``[errors]``, ``[dynamics]``, ``[render]``, ``[nominal]``)."""
    changes: dict[str, object] = {}
    for key, value in overrides.items():
        if not hasattr(config, key):
            raise ValueError(f"unknown rig parameter {key!r}")
        current = getattr(config, key)
        if isinstance(value, dict):
            if not hasattr(current, "__dataclass_fields__"):
                raise ValueError(f"rig parameter {key!r} is not a table")
            for sub in value:
                if sub not in current.__dataclass_fields__ or sub.startswith("_"):
                    raise ValueError(f"unknown rig parameter {key}.{sub}")
            changes[key] = replace(
                current, **{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
            )
        else:
            changes[key] = (
                tuple(tuple(v) if isinstance(v, list) else v for v in value)
                if isinstance(value, list)
                else value
            )
    return replace(config, **changes)  # type: ignore[arg-type]
