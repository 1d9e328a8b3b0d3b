"""The drives' limits: the one place the joint speed, acceleration and range live.

A rig states its :class:`DriveLimits` (the simulated robot's dynamics, or the rig file's
``[robot]`` table on hardware); the control law saturates its command at them
(:class:`csm_console.controller.math.control_law.ControlLawConfig`), the safety filter enforces them
(:class:`csm_console.controller.control.safety.SafetyLimits`) and the pre-plan moves within them
(:class:`csm_console.controller.control.preplan.PreplanRunner`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from csm_console.controller.math.validation import require_numbers

__all__ = ["DriveLimits"]


@dataclass(frozen=True)
class DriveLimits:
    """How fast, how hard and how far the drives may move the joints.

    Attributes:
        max_joint_speed: largest joint speed, rad/s; a command is scaled as a whole
            vector (keeping its direction) to respect it.
        max_joint_accel: largest change of the command per second, rad/s² (the
            planner's cap, and its model's limit where the identification did not see
            the drives reach one and they demanded less: ``LoopModel.accel_limit``).
        joint_limits: (min, max) encoder angle θ_i1, rad.
    """

    max_joint_speed: float = 3.0
    max_joint_accel: float = 30.0
    joint_limits: tuple[float, float] = (-1.4, 1.75)

    def __post_init__(self) -> None:
        require_numbers(self, positive=("max_joint_speed", "max_joint_accel"))
        lo, hi = self.joint_limits
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"DriveLimits.joint_limits must be (min, max); got {lo, hi}")
