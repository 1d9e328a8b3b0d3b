"""The last filter before a joint-velocity command leaves the console.

Pure functions on the command the controller wants (MoveIt Servo's pattern): slow down
towards a joint limit and stop at a hard margin, slow down near a singularity and stop at
a hard condition number — in both cases motion *away* stays allowed — then saturate the
speed and limit the acceleration, so that no command asks the drives for a jump they
cannot make (a marker lost, found again, a stop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    condition_number,
    forward_kinematics,
)
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.math.validation import require_numbers

__all__ = ["SafetyLimits", "limit_command"]


@dataclass(frozen=True)
class SafetyLimits:
    """Where the command is slowed and stopped.

    Attributes:
        drive: the rig's speed, acceleration and joint range (whole-vector scaling to
            its speed; its acceleration bounds the change of the command per second).
        limit_slow_margin: joints closer than this to a limit move towards it slower,
            rad (linearly down to zero at ``limit_stop_margin``).
        limit_stop_margin: … and not at all this close, rad.
        cond_slow: above this condition number of J_q⁻¹J_x, motion that makes it worse
            is slowed (linearly to zero at ``cond_stop``; MoveIt Servo uses 17 / 30 for
            arms — a Delta's workspace box stays below 2.5).
        cond_stop: … and stopped from this one on.
    """

    drive: DriveLimits = field(default_factory=DriveLimits)
    limit_slow_margin: float = 0.25
    limit_stop_margin: float = 0.12
    cond_slow: float = 4.0
    cond_stop: float = 8.0

    def __post_init__(self) -> None:
        require_numbers(
            self,
            positive=("limit_slow_margin", "cond_slow", "cond_stop"),
            non_negative=("limit_stop_margin",),
        )
        if not isinstance(self.drive, DriveLimits):
            raise ValueError(f"SafetyLimits.drive must be DriveLimits; got {self.drive!r}")
        if not self.limit_stop_margin < self.limit_slow_margin:
            raise ValueError("SafetyLimits: limit_stop_margin must be below limit_slow_margin")
        if not 1.0 <= self.cond_slow < self.cond_stop:
            raise ValueError("SafetyLimits: need 1 ≤ cond_slow < cond_stop")

    @property
    def max_joint_speed(self) -> float:
        """The drive's speed limit, rad/s."""
        return self.drive.max_joint_speed

    @property
    def max_joint_accel(self) -> float:
        """The drive's acceleration limit, rad/s²."""
        return self.drive.max_joint_accel

    @property
    def joint_limits(self) -> tuple[float, float]:
        """The drive's (min, max) encoder angle, rad."""
        return self.drive.joint_limits


def _ramp(value: float, slow: float, stop: float) -> float:
    """1 at ``slow`` or better, 0 at ``stop`` or worse, linear between."""
    return float(np.clip((stop - value) / (stop - slow), 0.0, 1.0))


def limit_command(
    q_dot: ArrayLike,
    last_q_dot: ArrayLike,
    theta: ArrayLike,
    geom: DeltaGeometry,
    limits: SafetyLimits,
    dt: float,
    *,
    p_base: ArrayLike | None = None,
) -> tuple[FloatArray, list[str]]:
    """The command that may be sent, and why it differs from ``q_dot`` (for the operator).

    Args:
        q_dot: the controller's command, shape (3,), rad/s.
        last_q_dot: the command sent last cycle, shape (3,), rad/s.
        theta: encoder reading, shape (3,), rad.
        geom: the nominal model (for the condition number).
        limits: thresholds.
        dt: control period, s.
        p_base: the nominal forward kinematics of ``theta``, shape (3,), mm, base frame,
            if the caller has it (else it is computed).
    Returns:
        (command, reasons): shape (3,), rad/s; an empty list when nothing was limited.
    """
    q = np.array(q_dot, dtype=np.float64)
    last = np.asarray(last_q_dot, dtype=np.float64)
    th = np.asarray(theta, dtype=np.float64)
    reasons: list[str] = []

    # joint limits: only the component that moves a joint towards its near limit
    lo, hi = limits.joint_limits
    for i in range(3):
        towards_hi, towards_lo = q[i] > 0, q[i] < 0
        gap = hi - th[i] if towards_hi else th[i] - lo if towards_lo else math.inf
        scale = _ramp(-gap, -limits.limit_slow_margin, -limits.limit_stop_margin)
        if scale < 1.0:
            q[i] *= scale
            reasons.append(f"joint {i} is {gap:.2f} rad from its limit")

    # singularity: slow down only if the motion makes the conditioning worse
    p = forward_kinematics(th, geom) if p_base is None else np.asarray(p_base, np.float64)
    cond = condition_number(th, p, geom)
    if cond > limits.cond_slow and np.any(q):
        th_next = th + q * 2 * dt
        try:
            cond_next = condition_number(th_next, forward_kinematics(th_next, geom), geom)
        except ValueError:  # the step leaves the reachable set
            cond_next = math.inf
        if cond_next >= cond:
            scale = _ramp(cond, limits.cond_slow, limits.cond_stop)
            q *= scale
            reasons.append(f"near a singularity (condition number {cond:.1f})")

    speed = float(np.max(np.abs(q)))
    if speed > limits.max_joint_speed:
        q *= limits.max_joint_speed / speed
        reasons.append("speed limit")

    # acceleration: whole-vector scaling of the change keeps its direction
    step = q - last
    ratio = float(np.max(np.abs(step))) / (limits.max_joint_accel * dt)
    if ratio > 1.0:
        q = last + step / ratio
        reasons.append("acceleration limit")
    return q, reasons
