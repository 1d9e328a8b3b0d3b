"""The loop's state machine and the per-cycle result every controller returns."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from csm_console.controller.arrays import FloatArray
from csm_console.controller.vision.detector import FrameDetections

__all__ = ["CyclePlan", "CycleResult", "LoopState"]


class LoopState(enum.StrEnum):
    """What the loop is doing; shown by the console."""

    IDLE = "idle"
    PREPLAN = "preplan"
    APPROACHING = "approaching"
    HOLDING = "holding"
    TRACKING = "tracking"
    LOST = "lost"
    FAULT = "fault"


@dataclass(frozen=True)
class CyclePlan:
    """The intercept plan that shaped a cycle's command (docs/loop-identification.md §4).

    Attributes:
        t_act: when the command acts, s (the cycle's time plus the identified delay).
        t_meet: when the plan meets the target, s; for the landing, when its planned
            angle gaps have closed.
        meeting_mm: where it meets the target, shape (3,), mm, base frame (the nominal
            model's, as the controller sees it).
        landing: the command is the landing's (the last holds), not ruckig's.
        weight: the plan's share of the command, in (0, 1] (the rest is the servo's).
    """

    t_act: float
    t_meet: float
    meeting_mm: FloatArray
    landing: bool
    weight: float


@dataclass(frozen=True)
class CycleResult:
    """One cycle's outcome: the command and everything the console shows.

    Attributes:
        t: the observation's time, s.
        state: loop state after this cycle.
        q_dot: joint-velocity command, shape (3,), rad/s (zero unless servoing).
        theta: encoder reading, shape (3,), rad.
        s: end-effector image points [u¹ v¹ u² v²], px, or None when unknown.
        s_star: target image points, px, or None.
        s_star_dot: target image velocity, px/s, or None.
        e: s* − s, px, or None.
        detections: per camera.
        compute_s: wall time spent in the cycle's computation, s.
        cpu_s: CPU time the cycle's thread spent on it, s (unlike ``compute_s``, not
            inflated when the machine preempts the thread).
        detect_cpu_s: the part of ``cpu_s`` spent finding the markers in the frames, s
            (0 for a cycle that looks for none).
        message: why the state is what it is (for the operator).
        Ps: view parameters used, one (3, 4) per camera, or None.
        plan: the intercept plan that shaped this cycle's command, or None (no planner,
            the error closed, or no command).
    """

    t: float
    state: LoopState
    q_dot: FloatArray
    theta: FloatArray
    detections: tuple[FrameDetections, ...]
    compute_s: float
    cpu_s: float = 0.0
    detect_cpu_s: float = 0.0
    message: str = ""
    s: FloatArray | None = None
    s_star: FloatArray | None = None
    s_star_dot: FloatArray | None = None
    e: FloatArray | None = None
    Ps: tuple[FloatArray, ...] | None = None
    plan: CyclePlan | None = None
