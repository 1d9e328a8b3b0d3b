"""What the control loop publishes once per cycle: immutable, read by every sink.

The loop thread builds one :class:`Snapshot` per cycle and swaps it in; the web layer,
the frame publisher and the viser view read the newest one and never write to it
("latest value, never a queue": a slow reader skips cycles, it never delays
the loop or falls behind on a backlog).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.cycle import CyclePlan
from csm_console.controller.vision.detector import FrameDetections, MarkerDetection, MarkerStatus

__all__ = [
    "CameraView",
    "PreplanProgress",
    "Snapshot",
    "StopReason",
    "TrialProgress",
    "marker_json",
    "plan_json",
    "telemetry_json",
]


@dataclass(frozen=True)
class StopReason:
    """Why the stop latch is set, for people and for pages (which render it, never
    parse the message).

    Attributes:
        kind: ``operator`` (STOP was pressed), ``lease_expired`` (the operator's page
            stopped sending heartbeats, so the console halted the robot) or
            ``lease_released`` (the operator gave the lease up, its page closing, while
            the robot moved: the console halted it).
        at: when, UTC, ISO 8601.
        holder: the control lease's holder: whose lease expired or was given up, or who
            pressed STOP (None: an operator without the lease).
        timeout_s: for ``lease_expired``, the lease timeout that ran out, s.
    """

    kind: Literal["operator", "lease_expired", "lease_released"]
    at: str
    holder: str | None = None
    timeout_s: float | None = None

    def describe(self) -> str:
        """One sentence, e.g. "the control lease of 'lab pc' expired at 12:03:04 UTC
        (no heartbeat for 3 s), so the robot was halted"."""
        try:
            when = datetime.fromisoformat(self.at).strftime("%H:%M:%S UTC")
        except ValueError:
            when = self.at
        if self.kind == "lease_released":
            return (
                f"the control lease of {self.holder!r} was given up at {when} while the robot "
                "moved (its page closed), so the robot was halted"
            )
        if self.kind == "lease_expired":
            return (
                f"the control lease of {self.holder!r} expired at {when} (no heartbeat for "
                f"{self.timeout_s:g} s), so the robot was halted"
            )
        by = f" ({self.holder!r})" if self.holder else ""
        return f"stopped by the operator{by} at {when}"

    def to_json(self) -> dict[str, object]:
        return {
            "kind": self.kind,
            "at": self.at,
            "holder": self.holder,
            "timeout_s": self.timeout_s,
        }


@dataclass(frozen=True)
class CameraView:
    """One camera in one cycle.

    Attributes:
        frame: the image the cycle used, shape (height, width), uint8.
        frame_t: its mid-exposure time, s (runtime clock).
        detections: the disc and the ring as detected, or None before any detection.
        s: end-effector image point the controller used, shape (2,), px, or None.
        s_star: target image point, shape (2,), px, or None.
        e: s* − s, shape (2,), px, or None.
        fresh: the frame was new and at most two periods old (else the controller got a
            blank image for this camera this cycle).
        plan_uv: where the intercept plan meets the target, in this camera (its
            meeting point through the view parameters), shape (2,), px, or None.
    """

    frame: NDArray[np.uint8]
    frame_t: float
    detections: FrameDetections | None
    s: FloatArray | None = None
    s_star: FloatArray | None = None
    e: FloatArray | None = None
    fresh: bool = True
    plan_uv: FloatArray | None = None


@dataclass(frozen=True)
class PreplanProgress:
    running: bool = False
    index: int = 0
    total: int = 0
    skipped: int = 0
    fitting: bool = False  # the moves are done; the samples are being fitted

    @property
    def progress(self) -> float:
        return min(1.0, self.index / self.total) if self.total else 0.0


@dataclass(frozen=True)
class TrialProgress:
    id: int
    protocol: str
    elapsed_s: float
    duration_s: float
    phase: str = "running"  # "homing": moving to the start pose first

    def to_json(self) -> dict[str, object]:
        return {
            "id": self.id,
            "protocol": self.protocol,
            "elapsed_s": round(self.elapsed_s, 2),
            "duration_s": self.duration_s,
            "phase": self.phase,
        }


@dataclass(frozen=True)
class Snapshot:
    """The loop's state after one cycle.

    Attributes:
        seq: cycle counter (strictly increasing).
        t: the cycle's time, s (runtime clock, monotonic from start).
        captured_at: ``time.time()`` when the cycle's frames were captured (for the
            capture-to-send latency).
        state: idle, preplan, approaching, holding, tracking, lost, fault, stopping,
            stopped.
        message: why the state is what it is, for the operator.
        theta: encoder reading, shape (3,), rad.
        q_dot: the joint-velocity command sent this cycle, shape (3,), rad/s.
        p_mm: nominal forward kinematics of the encoders, shape (3,), mm, base frame.
        cameras: one view per camera.
        target_mm: the target triangulated through the view parameters, shape (3,), mm,
            base frame, or None.
        err_true_mm: ground-truth 3D error (simulator only), mm, or None.
        err_vms_mm: the vision measuring system's 3D error (docs/math.md §6), mm, or None.
        cycle_ms: wall time of the cycle's computation, ms.
        preplan: pre-plan progress.
        trial: the running trial, or None.
        stopped: the stop latch is set (reset clears it).
        fault: the fault message, or None.
        stop_reason: why the stop latch is set, or None.
        plan: the intercept plan that shaped this cycle's command, or None.
        dq_rad_s: the change of the sent command since the previous cycle, max over the
            joints of |Δq̇|, rad/s (None: unknown, e.g. a replayed cycle).
        dq_clip_rad_s: the step the safety filter's acceleration limit lets through,
            max_joint_accel · period, rad/s.
        accel_limited: the safety filter's acceleration limit cut this cycle's command.
    """

    seq: int
    t: float
    captured_at: float
    state: str
    message: str
    theta: FloatArray
    q_dot: FloatArray
    p_mm: FloatArray
    cameras: tuple[CameraView, ...]
    target_mm: FloatArray | None
    err_true_mm: float | None
    err_vms_mm: float | None
    cycle_ms: float
    preplan: PreplanProgress
    trial: TrialProgress | None
    stopped: bool
    fault: str | None
    stop_reason: StopReason | None = None
    plan: CyclePlan | None = None
    dq_rad_s: float | None = None
    dq_clip_rad_s: float | None = None
    accel_limited: bool = False


def _point(x: FloatArray | None) -> list[float] | None:
    """A vector for JSON; None when unknown or not finite (JSON has no NaN)."""
    if x is None or not np.all(np.isfinite(x)):
        return None
    return [round(float(v), 3) for v in x]


def _round(x: float) -> float | None:
    """A small positive figure to 4 significant digits (a step of the command spans
    decades); None when not finite."""
    if not math.isfinite(x):
        return None
    return float(f"{x:.4g}")


def _number(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else x


def marker_json(det: MarkerDetection | None) -> dict[str, object]:
    """``{"uv": [u, v] | None, "status": "found" | "lost" | "occluded"}``."""
    if det is None or det.status is MarkerStatus.LOST:
        return {"uv": None, "status": "lost"}
    return {"uv": _point(det.uv), "status": "occluded" if det.occluded else "found"}


def telemetry_json(snap: Snapshot) -> dict[str, object]:
    """The ``/ws/telemetry`` message for one snapshot (docs/api.md)."""
    cameras = []
    for view in snap.cameras:
        dets = view.detections
        cameras.append(
            {
                "s": _point(view.s),
                "s_star": _point(view.s_star),
                "e": _point(view.e),
                "e_norm": None if view.e is None else round(float(np.linalg.norm(view.e)), 4),
                "disc": marker_json(dets.disc if dets else None),
                "ring": marker_json(dets.ring if dets else None),
                "fresh": view.fresh,
                "plan_uv": _point(view.plan_uv),
            }
        )
    pre = snap.preplan
    trial = snap.trial
    return {
        "type": "telemetry",
        "seq": snap.seq,
        "t": round(snap.t, 4),
        "state": snap.state,
        "message": snap.message,
        "theta": _point(snap.theta),
        "q_dot": _point(snap.q_dot),
        "p_mm": _point(snap.p_mm),
        "cameras": cameras,
        "target_mm": _point(snap.target_mm),
        "err_3d_mm": {"true": _number(snap.err_true_mm), "vms": _number(snap.err_vms_mm)},
        "cycle_ms": round(snap.cycle_ms, 3),
        "dq_rad_s": None if snap.dq_rad_s is None else _round(snap.dq_rad_s),
        "dq_clip_rad_s": None if snap.dq_clip_rad_s is None else _round(snap.dq_clip_rad_s),
        "accel_limited": snap.accel_limited,
        "preplan": {
            "running": pre.running,
            "progress": round(pre.progress, 4),
            "index": pre.index,
            "total": pre.total,
            "fitting": pre.fitting,
        },
        "trial": None if trial is None else trial.to_json(),
        "stopped": snap.stopped,
        "stop_reason": None if snap.stop_reason is None else snap.stop_reason.to_json(),
        "fault": snap.fault,
        "plan": None if snap.plan is None else plan_json(snap.plan, snap.t),
    }


def plan_json(plan: CyclePlan, t: float) -> dict[str, object]:
    """A cycle's intercept plan for JSON: when its command acts and when it meets the
    target (loop time, s), the time to the meeting from the cycle's time ``t`` (s), the
    meeting point (mm, base frame), whether the landing made it and its share of the
    command."""
    return {
        "t_act": round(plan.t_act, 4),
        "t_meet": round(plan.t_meet, 4),
        "eta_s": round(max(plan.t_meet - t, 0.0), 3),
        "meeting_mm": _point(plan.meeting_mm),
        "landing": plan.landing,
        "weight": round(plan.weight, 3),
    }
