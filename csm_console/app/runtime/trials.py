"""Console trials on the trial model of csm_console.controller.study.trials (the bench's): the
console's controller choice as a trial spec, a trial's life cycle and its score."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from csm_console.app.control_schemas import ControlConfig
from csm_console.app.schemas import TrialRequest
from csm_console.app.snapshot import TrialProgress
from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.catalog import CONTROLLERS
from csm_console.controller.control.controller_config import ControllerConfig
from csm_console.controller.control.joint_move import JointMove
from csm_console.controller.sim.scenes import Scene
from csm_console.controller.study.trials import (
    OWN,
    TrialMonitor,
    TrialSpec,
    smoothness_arrays,
    smoothness_window,
)

__all__ = [
    "TrialEnd",
    "TrialLife",
    "TrialRun",
    "console_config",
    "control_spec",
    "derives_gains",
    "smoothness_metrics",
    "trial_metrics",
]

# smoothness_arrays' keys of the console's trials, renamed where the meaning differs
# from the bench's: the console scores the commands the drives were *sent* (after its
# safety filter), so a step over the limit there is one the filter let through (the
# immediate zero that replaces a non-finite command), not one it would have clipped;
# the bench's count's counterpart is the filter's own, filter_clipped_cycles
SENT_RENAMES = {
    "clipped_cycles": "sent_over_limit_cycles",
    "clipped_share": "sent_over_limit_share",
}


@dataclass
class TrialRun:
    """A console trial: first the planned move to the start pose (``mover``, phase
    "homing"), then the trial of csm_console.controller.study.trials (phase "running"), recorded and
    ended by its ``monitor``."""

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
    # per recorded cycle: the command the drives were sent, shape (3,), rad/s, and
    # whether the safety filter's acceleration limit cut the controller's command
    sent_q_dot: list[FloatArray] = field(default_factory=list)
    accel_limited: list[bool] = field(default_factory=list)

    def record_command(self, q_dot: FloatArray, accel_limited: bool) -> None:
        """One recorded cycle's sent command and the safety filter's verdict on it."""
        self.sent_q_dot.append(np.array(q_dot, dtype=np.float64))
        self.accel_limited.append(accel_limited)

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
    message: str = ""  # why it ended so (a failed trial: the fault, the storage error)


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
    """The configuration of the console's choice: the registered controller's at the
    console's gain, with its options and switches as set (None: a controller without
    one, as the kinematic)."""
    values = c.model_dump()
    return CONTROLLERS.get(c.controller).console_config(c.gain, values)


def derives_gains(c: ControlConfig) -> bool:
    """The console's choice runs on gains the controller derives from its loop model
    (improved with ``auto_gain`` on), not on the console's ``gain``."""
    return CONTROLLERS.get(c.controller).derives_gains(c.model_dump())


def control_spec(
    c: ControlConfig, protocol: str = "static", seed: int = 0, **scene: Any
) -> TrialSpec:
    """The console's controller choice ``c`` as a trial spec of
    csm_console.controller.study.trials (``scene``: its target, speed or path)."""
    return TrialSpec(
        controller=c.controller,
        protocol=protocol,  # type: ignore[arg-type]
        seed=seed,
        gain=c.gain,
        gain_key=OWN if derives_gains(c) else f"{c.gain:g}",
        kalman=c.kalman,
        **scene,
    )


def smoothness_metrics(run: TrialRun, max_joint_accel: float) -> dict[str, float]:
    """How smooth the command the drives were sent was, over the trial's scored window
    (``csm_console.controller.study.trials.smoothness_arrays``, the bench's figures, with its two
    "clipped" keys renamed ``sent_over_limit_*``: see :data:`SENT_RENAMES`), and how
    often the console's safety filter actually cut the controller's command at the
    acceleration limit in that window (``filter_clipped_cycles``, ``filter_clipped_share``:
    the console's counterpart of the bench's ``clipped_cycles``).

    Args:
        run: the trial, its cycles recorded.
        max_joint_accel: the rig's acceleration limit (the safety filter's), rad/s².
    """
    m = run.monitor
    t = np.asarray(m.t, dtype=np.float64)
    moving_s = run.scene.moving_s if run.scene is not None else math.inf
    protocol = run.params.protocol
    q_dot = np.asarray(run.sent_q_dot, dtype=np.float64).reshape(len(run.sent_q_dot), 3)
    if len(q_dot) != len(t):  # one command per recorded cycle, always
        raise ValueError(f"{len(q_dot)} commands recorded for {len(t)} cycles")
    sent = smoothness_arrays(protocol, t, q_dot, max_joint_accel, moving_s)
    out = {SENT_RENAMES.get(k, k): v for k, v in sent.items()}
    window = smoothness_window(protocol, t, moving_s)
    # the cycles whose step the smoothness figures count: the window's second on
    limited = np.asarray(run.accel_limited, dtype=bool)[window][1:]
    out["filter_clipped_cycles"] = float(np.count_nonzero(limited))
    out["filter_clipped_share"] = (
        float(np.count_nonzero(limited)) / len(limited) if len(limited) else math.nan
    )
    return out


def trial_metrics(run: TrialRun, max_joint_accel: float) -> dict[str, float]:
    """The trial model's score (a "current" trial: final and RMS error, duration), and
    the sent command's smoothness (:func:`smoothness_metrics`)."""
    return _score(run) | smoothness_metrics(run, max_joint_accel)


def _score(run: TrialRun) -> dict[str, float]:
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
