"""The sweep's plan and its trial grid.

A :class:`SweepPlan` crosses rig variants × robot seeds × controller variants × protocol
cells × trial seeds; :func:`expand` turns it into one :class:`Trial` per point, each with
the content key (a hash of the trial, its rig and the code version) that a resumed sweep
skips by, and :func:`estimate_seconds` guesses its wall time before it starts.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from csm_console.controller.control.preplan import preplan_grid
from csm_console.controller.math.kinematics import as_point
from csm_console.controller.sim.rig import RigConfig
from csm_console.controller.sim.scenes import ConveyorScene, FreehandScene
from csm_console.controller.study.experiments import (
    CONTROLLERS,
    CONVEYOR_GAINS,
    FREEHAND_GAIN,
    OWN,
    STATIC_GAIN,
    TrialSpec,
    static_targets,
)
from csm_console.tools.sweep.version import code_version

__all__ = [
    "DEFAULT_GAINS",
    "CellSpec",
    "ControllerVariant",
    "RigVariant",
    "SweepPlan",
    "Trial",
    "estimate_seconds",
    "expand",
    "preplan_key",
    "rig_digest",
]


ProtocolName = Literal["static", "conveyor", "freehand"]

# The paper's gains where a controller variant names none: 2.3 static, 3.1 (its largest)
# on the conveyor, 2.7 freehand.
DEFAULT_GAINS: dict[str, float] = {
    "static": STATIC_GAIN,
    "conveyor": max(CONVEYOR_GAINS),
    "freehand": FREEHAND_GAIN,
}
# Time estimate before a sweep starts: CPU seconds on one core per simulated control
# cycle of a trial (render + detect + fit + law) and per pre-plan pose (a pre-plan visits
# each pose for about 12.5 cycles); where they were measured: docs/sweeps.md.
_TRIAL_CYCLE_S = 0.003
_PREPLAN_POSE_S = 0.019
_STATIC_CYCLES = 100  # typically reached at ~2 s, then held for 50 cycles


@dataclass(frozen=True)
class RigVariant:
    """One rig of the sweep.

    Attributes:
        label: name in reports (a rig file's stem and/or ``key=value`` pairs).
        config: the resolved rig.
        params: the rig-axis values that made it, (dotted key, value) pairs.
    """

    label: str
    config: RigConfig
    params: tuple[tuple[str, object], ...] = ()


@dataclass(frozen=True)
class ControllerVariant:
    """One controller of the sweep.

    Attributes:
        label: name in reports.
        base: a registered controller's name ("paper", "improved", "kinematic", …).
        gain: k of eq (26); None = the controller's default: its own configuration
            where it has one (improved's gains derived from the identified loop), else
            the paper's gain for the protocol (DEFAULT_GAINS).
        kalman: Kalman feedforward on (``law.feedforward``).
        overrides: further ControllerConfig fields, (dotted path, value) pairs.
        params: the controller-axis values that made it (for the dataset's columns).
    """

    label: str
    base: str
    gain: float | None = None
    kalman: bool = True
    overrides: tuple[tuple[str, object], ...] = ()
    params: tuple[tuple[str, object], ...] = ()

    def __post_init__(self) -> None:
        if self.base not in CONTROLLERS:
            raise ValueError(f"unknown controller {self.base!r}; choose from {CONTROLLERS.names()}")
        if self.gain is not None and not (math.isfinite(self.gain) and self.gain > 0):
            raise ValueError(f"controller {self.label!r}: gain must be finite and > 0")


@dataclass(frozen=True)
class CellSpec:
    """One protocol cell.

    Attributes:
        protocol: "static", "conveyor" or "freehand".
        label: name in reports ("target 3", "120 mm/s", "circle").
        index: static: which of the drawn targets (see ``target``); else 0.
        target: static: a fixed target, shape (3,), mm, base frame; None = the
            ``index``-th of ``static_targets(rig.nominal, n_targets, targets_seed)``.
        n_targets, targets_seed: how static targets are drawn.
        speed: conveyor speed, mm/s. path: freehand path.
    """

    protocol: ProtocolName
    label: str
    index: int = 0
    target: tuple[float, float, float] | None = None
    n_targets: int = 0
    targets_seed: int = 0
    speed: float | None = None
    path: str | None = None


@dataclass(frozen=True)
class SweepPlan:
    """The crossed axes of a sweep (every combination is one trial).

    Attributes:
        name: sweep name (a column of every row).
        rigs, robot_seeds, controllers, cells, trial_seeds: the axes.
        preplan_spacing_mm: (xy, z) spacing of the pre-plan grid, mm (the full grid: 50, 25).
        batch_size: trials per task (they share a pre-plan).
    """

    name: str
    rigs: tuple[RigVariant, ...]
    robot_seeds: tuple[int, ...]
    controllers: tuple[ControllerVariant, ...]
    cells: tuple[CellSpec, ...]
    trial_seeds: tuple[int, ...]
    preplan_spacing_mm: tuple[float, float] = (50.0, 25.0)
    batch_size: int = 4

    def __post_init__(self) -> None:
        for axis in ("rigs", "robot_seeds", "controllers", "cells", "trial_seeds"):
            if not getattr(self, axis):
                raise ValueError(f"sweep axis {axis!r} is empty")
        if self.batch_size < 1:
            raise ValueError("batch_size must be ≥ 1")
        if len(set(self.controllers)) != len(self.controllers):
            raise ValueError("two controller variants are identical")

    @property
    def n_trials(self) -> int:
        return (
            len(self.rigs)
            * len(self.robot_seeds)
            * len(self.controllers)
            * len(self.cells)
            * len(self.trial_seeds)
        )

    @property
    def n_cells(self) -> int:
        """Trials that differ only by their seeds form one cell."""
        return len(self.rigs) * len(self.controllers) * len(self.cells)


@dataclass(frozen=True)
class Trial:
    """One point of the sweep: the TrialSpec to run and the row's parameter columns.

    Attributes:
        key: hash of the trial, its rig (with robot seed and pre-plan grid) and the code
            version; the dataset's primary key.
        spec: what run_trial runs.
        rig: index into SweepPlan.rigs. robot_seed: draws the robot and pre-plan noise.
        preplan: the pre-plan's content key (see preplan_key).
        params: the row's parameter columns.
        code: the code version the key was made with (a worker running other code
            refuses the trial).
    """

    key: str
    spec: TrialSpec
    rig: int
    robot_seed: int
    preplan: str
    params: tuple[tuple[str, object], ...]
    code: str


def _digest(obj: object, n: int = 20) -> str:
    text = json.dumps(obj, sort_keys=True, default=repr, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:n]


def _stable_seed(*parts: object) -> int:
    """A seed from its parts, identical on every host and Python (not ``hash()``)."""
    return int(_digest([str(p) for p in parts], 12), 16) % 2**31


def rig_digest(config: RigConfig) -> str:
    """Content hash of a rig's every parameter."""
    return _digest(dataclasses.asdict(config))


def preplan_key(config: RigConfig, robot_seed: int, spacing_mm: tuple[float, float]) -> str:
    """Content key of a pre-plan: the rig, the robot drawn from ``robot_seed`` (also its
    image-noise seed), the grid spacing and the code that runs it."""
    return _digest([rig_digest(config), robot_seed, list(spacing_mm), code_version()])


def _cell_target(cell: CellSpec, rig: RigConfig) -> tuple[float, float, float] | None:
    if cell.protocol != "static":
        return None
    if cell.target is not None:
        return cell.target
    targets = static_targets(rig.nominal, cell.n_targets, cell.targets_seed)
    return as_point(targets[cell.index])


def expand(plan: SweepPlan) -> list[Trial]:
    """Every trial of the plan, in a stable order (rig, robot seed, controller, cell,
    trial seed). The trial's noise seed depends on its seed and cell only, so every
    controller and rig variant meets the same target motion and image noise."""
    version = code_version()
    trials: list[Trial] = []
    for r, rig in enumerate(plan.rigs):
        rig_hash = rig_digest(rig.config)
        for robot_seed in plan.robot_seeds:
            pkey = preplan_key(rig.config, robot_seed, plan.preplan_spacing_mm)
            for ctrl in plan.controllers:
                for cell in plan.cells:
                    target = _cell_target(cell, rig.config)
                    own = ctrl.gain is None and CONTROLLERS.get(ctrl.base).own_config is not None
                    gain = 0.0 if own else ctrl.gain or DEFAULT_GAINS[cell.protocol]
                    for seed in plan.trial_seeds:
                        noise_seed = _stable_seed(seed, cell.protocol, cell.label)
                        spec = TrialSpec(
                            controller=ctrl.base,
                            protocol=cell.protocol,
                            seed=noise_seed,
                            gain=gain,
                            gain_key=OWN if own else f"{gain:g}",
                            kalman=ctrl.kalman,
                            target=target,
                            speed=cell.speed,
                            path=cell.path,
                            group=cell.index,
                            overrides=ctrl.overrides,
                        )
                        params: dict[str, object] = {
                            "sweep": plan.name,
                            "controller": ctrl.label,
                            "controller_base": ctrl.base,
                            "gain": None
                            if CONTROLLERS.get(ctrl.base).config is None or own
                            else gain,
                            "gain_default": ctrl.gain is None,
                            "kalman": ctrl.kalman,
                            "overrides": json.dumps(dict(ctrl.overrides), sort_keys=True),
                            "protocol": cell.protocol,
                            "cell": cell.label,
                            "target_index": cell.index if cell.protocol == "static" else None,
                            "target_x_mm": target[0] if target else None,
                            "target_y_mm": target[1] if target else None,
                            "target_z_mm": target[2] if target else None,
                            "speed_mm_s": cell.speed,
                            "path": cell.path,
                            "rig": rig.label,
                            "rig_params": json.dumps(dict(rig.params), sort_keys=True),
                            "rig_hash": rig_hash,
                            "robot_seed": robot_seed,
                            "trial_seed": seed,
                            "noise_seed": noise_seed,
                            "preplan_key": pkey,
                            "preplan_spacing_mm": f"{plan.preplan_spacing_mm[0]:g}/"
                            f"{plan.preplan_spacing_mm[1]:g}",
                        }
                        for k, v in ctrl.params:
                            params[f"ctrl.{k}"] = v
                        for k, v in rig.params:
                            params[f"rig.{k}"] = v
                        identity = {
                            "spec": dataclasses.asdict(spec),
                            "label": ctrl.label,
                            "rig": rig_hash,
                            "robot_seed": robot_seed,
                            "preplan": list(plan.preplan_spacing_mm),
                            "code": version,
                        }
                        trials.append(
                            Trial(
                                key=_digest(identity, 24),
                                spec=spec,
                                rig=r,
                                robot_seed=robot_seed,
                                preplan=pkey,
                                params=tuple(params.items()),
                                code=version,
                            )
                        )
    return trials


def _trial_cycles(spec: TrialSpec, period_s: float) -> float:
    if spec.protocol == "static":
        return _STATIC_CYCLES
    if spec.protocol == "conveyor":
        assert spec.speed is not None
        return ConveyorScene(speed=spec.speed).duration_s / period_s
    assert spec.path is not None
    return FreehandScene(path=spec.path, seed=0).duration_s / period_s


def estimate_seconds(
    plan: SweepPlan, trials: Sequence[Trial], n_preplans: int, workers: int
) -> float:
    """Wall-time estimate, s: CPU time of the trials and uncached pre-plans spread over
    ``workers`` (the per-cycle costs were measured on one core of a 2-core VM)."""
    cpu = sum(
        _trial_cycles(t.spec, plan.rigs[t.rig].config.period_s) * _TRIAL_CYCLE_S for t in trials
    )
    poses = len(preplan_grid(plan.rigs[0].config.nominal, *plan.preplan_spacing_mm))
    cpu += n_preplans * poses * _PREPLAN_POSE_S
    return cpu / max(1, workers)
