"""Console trials on the trial model of controller.trials (the bench's): the console's
controller choice as a trial spec, a trial's life cycle and its score."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from app.schemas import ControlConfig, TrialRequest
from app.snapshot import TrialProgress
from controller.controllers import ControllerConfig, improved_config, paper_config
from controller.experiments import ABLATIONS, PAPER_FILTER
from controller.joint_move import JointMove
from controller.sim.scenes import Scene
from controller.trials import OWN, TrialMonitor, TrialSpec

__all__ = [
    "TrialEnd",
    "TrialLife",
    "TrialRun",
    "console_config",
    "control_spec",
    "trial_metrics",
]


@dataclass
class TrialRun:
    """A console trial: first the planned move to the start pose (``mover``, phase
    "homing"), then the trial of controller.trials (phase "running"), recorded and ended
    by its ``monitor``."""

    id: int
    params: TrialRequest
    spec: TrialSpec
    scene: Scene | None
    duration_s: float
    monitor: TrialMonitor
    mover: JointMove | None = None
    t0: float = 0.0  # rig time of the trial's first cycle, s (set when it starts)
    begins_next_cycle: bool = False  # the move ended this cycle: record from the next
    k: int = 0

    @property
    def phase(self) -> str:
        return "homing" if self.mover is not None else "running"

    def progress(self) -> TrialProgress:
        t = self.monitor.t
        elapsed = t[-1] if t else 0.0
        return TrialProgress(
            self.id, self.params.protocol, elapsed, self.duration_s, phase=self.phase
        )


@dataclass(frozen=True)
class TrialEnd:
    id: int
    status: str  # complete | cancelled | failed | incomplete


@dataclass(frozen=True)
class TrialLife:
    """The one source of truth of the trial life cycle: the running trial, if any, and
    how the last one ended. Only the loop thread replaces it, whole; the refusals
    (``_require_idle``), the snapshots and ``status()`` all read it. ``status()`` reads
    it live rather than from the last snapshot, so a client that saw ``"trial": null``
    can start the next trial, and one whose POST returned sees its trial at once."""

    running: TrialRun | None = None
    last: TrialEnd | None = None


def console_config(c: ControlConfig) -> ControllerConfig | None:
    """The CSM configuration of the console's switches (None: "kinematic")."""
    if c.controller == "kinematic":
        return None
    if c.controller == "paper":
        return paper_config(c.gain, kalman=c.kalman)
    config = improved_config(
        c.gain,
        kalman=c.kalman,
        feedforward_lead_s=c.feedforward_lead_s,
        auto_gain=c.auto_gain,
        identify=c.identify,
        predict=c.predict,
        integral=c.integral,
        planner=c.planner,
    )
    config = replace(
        config,
        law=replace(
            config.law,
            jacobian_mode="exact" if c.exact_jacobian else "paper",
            stop_at_convergence=c.stop_rule,
        ),
    )
    if not c.ca_filter:  # the bench's ablation of the same switch
        config = ABLATIONS[PAPER_FILTER](config)
    return config


def control_spec(
    c: ControlConfig, protocol: str = "static", seed: int = 0, **scene: Any
) -> TrialSpec:
    """The console's controller choice ``c`` as a trial spec of controller.trials
    (``scene``: its target, speed or path)."""
    own = c.controller == "improved" and c.auto_gain
    return TrialSpec(
        controller=c.controller,
        protocol=protocol,  # type: ignore[arg-type]
        seed=seed,
        gain=c.gain,
        gain_key=OWN if own else f"{c.gain:g}",
        kalman=c.kalman,
        **scene,
    )


def trial_metrics(run: TrialRun) -> dict[str, float]:
    """The trial model's score (a "current" trial: final and RMS error, duration)."""
    m = run.monitor
    if run.scene is None:
        true = np.asarray(m.true_err_mm)
        tail = slice(max(0, len(true) - 5), len(true))
        ok = np.isfinite(true)
        return {
            "final_mm": float(np.nanmean(true[tail])) if ok.any() else math.nan,
            "rms_mm": float(np.sqrt(np.nanmean(true[len(true) // 2 :] ** 2)))
            if ok.any()
            else math.nan,
            "duration_s": float(m.t[-1]),
        }
    metrics = m.score(run.scene.moving_s)
    if run.params.protocol == "static":
        metrics["final_mm"] = metrics.pop("error_mm")
    return metrics
