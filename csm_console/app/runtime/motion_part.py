"""The runtime's motion part: tracking on and off, the stops and their latch, faults,
Reset, and the command that is sent (the supervisor's: within the safety limits, or a
ramp to rest).

Whatever moves the robot (tracking, a trial, a pre-plan, a jog) ends through
:meth:`MotionPart.end_motion` or :meth:`MotionPart.stop`, so a stop reaches everything
that runs: it ends a pre-plan and a trial too (kept and marked), then brings the robot
to rest at the stop deceleration.
"""

from __future__ import annotations

import logging
import threading
from datetime import UTC, datetime
from typing import TYPE_CHECKING

from csm_console.app.runtime.host import ConflictError
from csm_console.app.runtime.supervisor import Supervisor
from csm_console.app.snapshot import StopReason
from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.controllers import CSMController

if TYPE_CHECKING:  # the part is composed by the runtime, which it does not import
    from csm_console.app.runtime.core import Runtime

__all__ = ["MotionPart"]

log = logging.getLogger(__name__)


class MotionPart:
    """Tracking, stops, faults and the sent command of one runtime.

    Args:
        rt: the runtime this part belongs to.
        supervisor: the stop latch, the stop ramp, the stale-frame rule and faults.
    """

    def __init__(self, rt: Runtime, supervisor: Supervisor) -> None:
        self._rt = rt
        self.supervisor = supervisor
        self.tracking = False

    # the supervisor's state, as the actions and the readers name it
    @property
    def stopped(self) -> bool:
        return self.supervisor.stopped

    @property
    def stop_reason(self) -> StopReason | None:
        return self.supervisor.stop_reason

    @property
    def fault(self) -> str | None:
        return self.supervisor.fault

    @fault.setter
    def fault(self, message: str | None) -> None:
        self.supervisor.fault = message

    @property
    def ramping(self) -> bool:
        """The robot decelerates to rest (after a stop, the end of tracking, a fault)."""
        return self.supervisor.ramping

    @ramping.setter
    def ramping(self, on: bool) -> None:
        self.supervisor.ramping = on

    @property
    def moving(self) -> bool:
        """The robot is commanded to move: tracking, a trial, a pre-plan or a jog runs."""
        rt = self._rt
        return self.tracking or rt.trials.running is not None or rt.preplan.running or rt.jog.active

    def enable(self) -> None:
        """Enable the drives (the operator's start is the explicit enable).

        Raises:
            ConflictError: the drives did not enable; why.
        """
        try:
            self._rt.setup.enable()
        except (ConnectionError, TimeoutError, RuntimeError) as exc:
            raise ConflictError(f"the robot's drives did not enable: {exc}") from None
        self._rt.jog.drives_enabled = True

    def disable(self) -> None:
        self._rt.jog.drives_enabled = False  # whether or not the drive acknowledges it
        try:
            self._rt.setup.disable()
        except (ConnectionError, TimeoutError, RuntimeError) as exc:
            log.warning("disabling the drives after a stop failed: %s", exc)

    def start_tracking(self) -> None:
        rt = self._rt
        rt.require_idle("start tracking")
        if rt.controller is None:
            raise ConflictError("no pre-plan yet: run or load one first")
        if rt.targets.target.mode == "none":
            raise ConflictError("no target: click it in two cameras or track the ring")
        self.enable()
        rt.controller.start()
        self.servo()

    def servo(self) -> None:
        """The robot follows the controller (tracking, or a trial)."""
        self.tracking = True
        self.ramping = False

    def stop_tracking(self) -> None:
        """Bring the robot to rest (not latched). A trial's motion is the trial: it ends
        too, kept and marked cancelled (a trial left running would go on recording, and
        be scored, with the robot at rest — or, during its move to the start pose, the
        move would carry on)."""
        if not self.tracking:
            raise ConflictError("not tracking")
        if self._rt.trials.running is not None:
            self._rt.trials.finish("cancelled", "tracking stopped by the operator")
        self.end_motion()

    def stop(self, reason: StopReason | None = None) -> None:
        """Category-1 stop: decelerate to rest, then disable; latched until reset.

        Args:
            reason: why (default: the operator's STOP, now). A stop while the latch is
                already set keeps the first reason: that is what has to be dealt with.
        """
        rt = self._rt
        now = datetime.now(UTC).isoformat(timespec="seconds")
        self.supervisor.latch_stop(reason or StopReason("operator", now))
        why = self.stop_reason.describe() if self.stop_reason else "stopped"
        if rt.preplan.running:
            rt.preplan.end()
        if rt.trials.running is not None:
            rt.trials.finish("cancelled", why)
        rt.jog.release(f"stopped: {why}")
        self.end_motion()

    def halt_if_moving(self, reason: StopReason) -> bool:
        """The category-1 stop of :meth:`stop` for ``reason``, if the robot is commanded
        to move; True if it stopped it."""
        if not self.moving:
            return False
        self.stop(reason)
        return True

    def halt_on_fault(self) -> None:
        """A fault is latched: whatever moves ends (a trial fails, with the fault)."""
        rt = self._rt
        if not (self.fault and self.moving):
            return
        if rt.trials.running is not None:
            rt.trials.finish("failed", self.fault)
        if rt.preplan.running:
            rt.preplan.end()
        rt.jog.release(f"fault: {self.fault}")
        self.end_motion()

    def reset(self) -> None:
        """Clear the stop latch and any fault; does not move and does not start."""
        if self.ramping:
            raise ConflictError("the robot is still decelerating; wait for it to stop")
        try:
            self._rt.setup.reset_drives()  # reboots a faulted drive (the operator's decision)
        except (ConnectionError, TimeoutError, RuntimeError) as exc:
            raise ConflictError(f"the robot's drives did not reset: {exc}") from None
        self.supervisor.clear()
        if isinstance(self._rt.controller, CSMController):
            self._rt.controller.reset()
            self._rt.targets.apply()

    def end_motion(self) -> None:
        """The controller stops and the robot comes to rest (not latched)."""
        if self._rt.controller is not None:
            self._rt.controller.stop()
        self.tracking = False
        self.ramping = True

    def command(self, q_dot: FloatArray, theta: FloatArray, p_nom: FloatArray) -> FloatArray:
        """The command that is sent (``Supervisor.command``): the controller's within the
        safety limits, or a ramp to rest at the stop deceleration (category 1) after a
        stop, the end of tracking, a lost target or a fault; at rest after a stop or a
        fault the drives are disabled (off the loop thread: the drive's acknowledgement
        takes a round trip).

        Args:
            q_dot: the controller's command, shape (3,), rad/s.
            theta: the encoders, shape (3,), rad.
            p_nom: the nominal end-effector of ``theta``, shape (3,), mm.
        """
        q_dot, disable = self.supervisor.command(q_dot, theta, p_nom)
        if disable:
            threading.Thread(target=self.disable, name="disable", daemon=True).start()
        return q_dot
