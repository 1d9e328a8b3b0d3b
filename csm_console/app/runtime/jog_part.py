"""The runtime's jog part: the pendant's hold-to-move, the drives' switch and homing.

A jog moves one joint, or the nominal end-effector along x, y or z of the nominal model's
base frame, at a speed bounded by the rig's limits, for as long as the page keeps
refreshing it: a jog that is not refreshed within :data:`JOG_LEASE_S` ends (a page that
dies, a lost network, a stuck button stop the robot). Its command goes through the
supervisor like any other (:meth:`MotionPart.command`: the joint-limit margins, the
speed and acceleration limits, the stop latch and faults), and the jog itself ends at a
soft limit — the drives' joint range less the supervisor's stop margin — saying which.

Ending a jog (release, expiry, a limit, a STOP, a fault, the lease) ramps the robot to
rest at the stop deceleration, as the end of tracking does.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from csm_console.app.runtime.actions import HOMING_UNSUPPORTED, idle_refusal, jog_refusal
from csm_console.app.runtime.host import ConflictError
from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.rig import Homing
from csm_console.controller.math.kinematics import inverse_jacobian

if TYPE_CHECKING:  # the part is composed by the runtime, which it does not import
    from csm_console.app.runtime.core import Runtime

__all__ = [
    "JOG_AXES",
    "JOG_LEASE_S",
    "JogAxis",
    "JogHold",
    "JogPart",
]

log = logging.getLogger(__name__)

JogAxis = Literal["joint0", "joint1", "joint2", "x", "y", "z"]
JOG_AXES: tuple[JogAxis, ...] = ("joint0", "joint1", "joint2", "x", "y", "z")
# a jog lives this long after its last refresh (the page refreshes every 100 ms), s
JOG_LEASE_S = 0.25
# the jog's speed: its default and its ceiling, as fractions of the drives' speed limit
# (joints, rad/s), and in mm/s along x / y / z (the joints' speed stays within the limit:
# the supervisor scales the whole vector)
JOG_DEFAULT_FRACTION = 0.1
JOG_MAX_FRACTION = 0.5
JOG_DEFAULT_MM_S = 20.0
JOG_MAX_MM_S = 100.0
# a joint this close to its soft limit has reached it, rad (the supervisor's slow-down
# only approaches the stop margin)
LIMIT_REACHED_RAD = 0.01


@dataclass(frozen=True)
class JogHold:
    """The jog that is held: which axis, which way, how fast and until when.

    Attributes:
        axis: a joint ("joint0".."joint2") or a Cartesian axis ("x", "y", "z").
        direction: +1 or -1.
        speed: rad/s (a joint) or mm/s (x, y, z).
        expires_at: rig time after which it ends unless refreshed, s.
    """

    axis: JogAxis
    direction: int
    speed: float
    expires_at: float

    @property
    def joint(self) -> int | None:
        return int(self.axis[-1]) if self.axis.startswith("joint") else None

    @property
    def unit(self) -> str:
        return "rad/s" if self.joint is not None else "mm/s"


class JogPart:
    """Jogging, the drives' switch and homing of one runtime.

    Attributes:
        held: the jog being held, or None.
        note: why the last jog ended, or why it is limited now ('' if nothing to say).
        drives_enabled: what the console last did to the drives (True: enabled by the
            operator or a start; False: disabled, or not enabled yet by this console).
    """

    def __init__(self, rt: Runtime) -> None:
        self._rt = rt
        self.held: JogHold | None = None
        self.note = ""
        self.drives_enabled = False
        self._homing_started = False

    # --- limits -----------------------------------------------------------------------------
    @property
    def max_joint_speed(self) -> float:
        """The fastest a joint jogs, rad/s (a fraction of the drives' speed limit)."""
        return JOG_MAX_FRACTION * self._rt.setup.safety.max_joint_speed

    @property
    def default_joint_speed(self) -> float:
        return JOG_DEFAULT_FRACTION * self._rt.setup.safety.max_joint_speed

    def soft_limits(self) -> tuple[float, float]:
        """The range a jog moves a joint in: the drives' joint range less the
        supervisor's stop margin, (min, max), rad."""
        safety = self._rt.setup.safety
        lo, hi = safety.joint_limits
        return lo + safety.limit_stop_margin, hi - safety.limit_stop_margin

    @property
    def active(self) -> bool:
        return self.held is not None

    def status(self) -> dict[str, object]:
        """The jog's part of ``GET /api/status`` (``schemas.JogStatus``)."""
        held, safety = self.held, self._rt.setup.safety
        return {
            "active": held is not None,
            "axis": None if held is None else held.axis,
            "direction": None if held is None else held.direction,
            "speed": None if held is None else held.speed,
            "unit": None if held is None else held.unit,
            "note": self.note,
            "drives_enabled": self.drives_enabled,
            "can_home": isinstance(self._rt.rig, Homing),
            "homing": self.homing(),
            "soft_limits_rad": self.soft_limits(),
            "joint_limits_rad": safety.joint_limits,
            "slow_margin_rad": safety.limit_slow_margin,
            "default_joint_speed_rad_s": self.default_joint_speed,
            "max_joint_speed_rad_s": self.max_joint_speed,
            "default_speed_mm_s": JOG_DEFAULT_MM_S,
            "max_speed_mm_s": JOG_MAX_MM_S,
            "refresh_s": JOG_LEASE_S,
        }

    def describe(self) -> str | None:
        """The held jog for the operator ("jogging joint 0 + at 0.20 rad/s"), or None."""
        held = self.held
        if held is None:
            return None
        return f"jogging {_name(held.axis, held.direction)} at {held.speed:.2f} {held.unit}"

    # --- the operator's actions (on the loop thread) ----------------------------------------------
    def jog(self, axis: JogAxis, direction: int, speed: float | None = None) -> JogHold:
        """Start or refresh a jog (a new axis or direction replaces the held one).

        Args:
            axis: one of :data:`JOG_AXES`.
            direction: +1 or -1.
            speed: rad/s for a joint, mm/s along x / y / z (None: the default); capped at
                the jog's ceiling.
        Raises:
            ConflictError: refused now (the stop latch, a fault, tracking, a trial, a
                pre-plan, homing, the drives off, or at the soft limit that way).
        """
        rt = self._rt
        if axis not in JOG_AXES or direction not in (-1, 1):
            raise ValueError(f"bad jog: axis {axis!r}, direction {direction!r}")
        why = jog_refusal(rt.action_state())
        if why is not None:
            self._end_held(why)
            raise ConflictError(why)
        joint = JogHold(axis, direction, 0.0, 0.0).joint
        if joint is not None:
            ceiling, default = self.max_joint_speed, self.default_joint_speed
        else:
            ceiling, default = JOG_MAX_MM_S, JOG_DEFAULT_MM_S
        v = default if speed is None else min(float(speed), ceiling)
        if self.held is None or (self.held.axis, self.held.direction) != (axis, direction):
            blocked = self._blocked(axis, direction, self._direction(axis, direction))
            if blocked:
                self.note = blocked
                raise ConflictError(f"cannot jog {_name(axis, direction)}: {blocked}")
            self.note = ""
        self.held = JogHold(axis, direction, v, rt.rig.t + JOG_LEASE_S)
        rt.motion.ramping = False
        return self.held

    def release(self, why: str = "released") -> bool:
        """End the held jog (the robot ramps to rest); True if one was held."""
        return self._end_held(why)

    def set_drives(self, enabled: bool) -> str:
        """Enable or disable the drives; what happened, for the operator.

        Disabling while the robot is commanded to move (a jog, tracking, a trial, a
        pre-plan) or still decelerating is a STOP (latched): the robot ramps to rest and
        only then are the drives disabled.

        Raises:
            ConflictError: enabling is refused (the stop latch, a fault) or failed.
        """
        rt = self._rt
        motion = rt.motion
        if not enabled:
            if motion.moving or motion.ramping:
                motion.stop()
                return "stopping: decelerating, then the drives are disabled (Reset to go on)"
            motion.disable()
            return "drives disabled"
        state = rt.action_state()
        if state.fault:
            raise ConflictError(f"cannot enable the drives: fault ({state.fault}); Reset first")
        if state.stopped:
            raise ConflictError("cannot enable the drives: the robot is stopped; Reset first")
        motion.enable()
        return "drives enabled"

    def home(self) -> str:
        """Home the joints to their endstops, on a rig that can (:class:`Homing`).

        Raises:
            ConflictError: the rig cannot home (the simulated rig, the Dynamixel
                servos), the robot is not idle, or the drives refused (the firmware
                wants the drives enabled; a firmware without the HOME capability).
        """
        rt = self._rt
        rig = rt.rig
        if not isinstance(rig, Homing):
            raise ConflictError(HOMING_UNSUPPORTED)
        why = idle_refusal(rt.action_state(), "home")
        if why is not None:
            raise ConflictError(why)
        try:
            rig.home()
        except (ConnectionError, TimeoutError, RuntimeError) as exc:
            raise ConflictError(f"homing did not start: {exc}") from None
        self._homing_started = True
        return "homing: each joint moves to its endstop"

    def homing(self) -> bool:
        """The rig is homing (its device moves the joints: the console sends rest)."""
        rig = self._rt.rig
        return isinstance(rig, Homing) and rig.homing()

    # --- the cycle --------------------------------------------------------------------------------
    def command(self, theta: FloatArray, p_nom: FloatArray) -> FloatArray | None:
        """The jog's joint-velocity command this cycle (before the supervisor), or None
        when no jog is held (it ends here when it expired or reached a soft limit)."""
        held = self.held
        if held is None:
            return None
        rt = self._rt
        why = jog_refusal(rt.action_state())
        if why is not None:
            self._end_held(why)
            return None
        if rt.rig.t > held.expires_at:
            self._end_held(f"the jog was not refreshed for {JOG_LEASE_S:g} s: stopped")
            return None
        q_dot = self._direction(held.axis, held.direction, theta, p_nom)
        if q_dot is None:
            self._end_held(f"cannot jog {_name(held.axis, held.direction)} here: singular")
            return None
        blocked = self._blocked(held.axis, held.direction, q_dot, theta)
        if blocked:
            self._end_held(blocked)
            return None
        return q_dot * held.speed

    # --- helpers ----------------------------------------------------------------------------------
    def _direction(
        self,
        axis: JogAxis,
        direction: int,
        theta: FloatArray | None = None,
        p_nom: FloatArray | None = None,
    ) -> FloatArray | None:
        """The joints' velocity per unit of jog speed (rad/s per rad/s, or per mm/s);
        None where the Cartesian direction is undefined (singular, unknown pose)."""
        rt = self._rt
        joint = JogHold(axis, direction, 0.0, 0.0).joint
        if joint is not None:
            out = np.zeros(3)
            out[joint] = float(direction)
            return out
        th = rt.snapshot.theta if theta is None and rt.snapshot is not None else theta
        p = rt.p_nom if p_nom is None else p_nom
        if th is None or not (np.all(np.isfinite(th)) and np.all(np.isfinite(p))):
            return None
        e = np.zeros(3)
        e["xyz".index(axis)] = float(direction)
        try:
            return inverse_jacobian(th, p, rt.geom) @ e
        except ValueError:
            return None

    def _blocked(
        self,
        axis: JogAxis,
        direction: int,
        q_dot: FloatArray | None,
        theta: FloatArray | None = None,
    ) -> str:
        """Why a jog that moves the joints along ``q_dot`` is at a soft limit ('' if it
        is not)."""
        rt = self._rt
        th = rt.snapshot.theta if theta is None and rt.snapshot is not None else theta
        if q_dot is None or th is None:
            return ""
        lo, hi = self.soft_limits()
        for i in range(3):
            if q_dot[i] > 1e-9 and th[i] >= hi - LIMIT_REACHED_RAD:
                return f"joint {i} is at its soft limit (max {hi:.2f} rad)"
            if q_dot[i] < -1e-9 and th[i] <= lo + LIMIT_REACHED_RAD:
                return f"joint {i} is at its soft limit (min {lo:.2f} rad)"
        return ""

    def _end_held(self, why: str) -> bool:
        if self.held is None:
            return False
        log.info("jog %s ended: %s", _name(self.held.axis, self.held.direction), why)
        self.held = None
        self.note = why
        self._rt.motion.ramping = True
        return True


def _name(axis: JogAxis, direction: int) -> str:
    sign = "+" if direction > 0 else "−"
    return f"joint {axis[-1]} {sign}" if axis.startswith("joint") else f"{sign}{axis}"
