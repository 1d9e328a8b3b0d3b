"""The supervisor between the controller and the drives: a pure class, no threads.

It holds the stop latch (and its first cause), the latched fault and the stop ramp, and
decides each cycle which frames the controller may use (the stale-frame rule) and which
command is sent (the controller's within the safety limits, or a category-1 ramp to
rest). Not a certified emergency stop: a software stop on top of the drives' own.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from csm_console.app.snapshot import StopReason
from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.rig import Observation
from csm_console.controller.control.safety import SafetyLimits, limit_command
from csm_console.controller.math.kinematics import DeltaGeometry

__all__ = ["Supervisor"]


class Supervisor:
    """Stop latch, stop ramp, stale-frame rule and faults of one rig.

    Args:
        n_cameras: cameras of the rig.
        period_s: the control period, s.
        geom: the nominal model (joint-limit and singularity margins).
        safety: the rig's safety limits.
        stop_decel_rad_s2: the stop ramp's deceleration, rad/s² (capped at the drives'
            acceleration limit).

    Attributes:
        stopped: the stop latch; stop_reason: its first cause.
        fault: the latched fault, or None.
        ramping: decelerating to rest (a stop, the end of a motion, a fault).
        limited: why the last command was limited (safety filter), empty if it was not.
        stale: cameras whose frame was not fresh this cycle.
        fresh_at: per camera, when its last fresh frame was used, s (rig time).
        last_q_dot: the command last sent, shape (3,), rad/s.
        step_rad_s: the largest change over the joints of the command sent this cycle
            from the one sent the cycle before, max_i |Δq̇_i|, rad/s (what a drive sees
            as a current step: the |Δq̇| of csm_console.controller.study.trials.smoothness_arrays).
    """

    def __init__(
        self,
        n_cameras: int,
        period_s: float,
        geom: DeltaGeometry,
        safety: SafetyLimits,
        stop_decel_rad_s2: float,
    ) -> None:
        self.period_s = period_s
        self.geom = geom
        self.safety = safety
        self.decel = min(stop_decel_rad_s2, safety.max_joint_accel)
        self.stopped = False
        self.stop_reason: StopReason | None = None
        self.fault: str | None = None
        self.ramping = False
        self.limited: list[str] = []
        self.stale: tuple[int, ...] = ()
        self._used: list[float | None] = [None] * n_cameras
        self.fresh_at: list[float] = [0.0] * n_cameras
        self.last_q_dot = np.zeros(3)
        self.step_rad_s = 0.0

    @property
    def step_limit_rad_s(self) -> float:
        """The largest change of the command per cycle the acceleration limit lets
        through, max_joint_accel · period, rad/s: a controller whose steps reach it is
        clipped."""
        return self.safety.max_joint_accel * self.period_s

    @property
    def accel_limited(self) -> bool:
        """The acceleration limit cut this cycle's command (``limit_command``'s reason)."""
        return "acceleration limit" in self.limited

    def latch_stop(self, reason: StopReason) -> None:
        """Set the stop latch; a stop while it is set keeps the first reason."""
        if not self.stopped:
            self.stop_reason = reason
        self.stopped = True
        self.ramping = True

    def set_fault(self, message: str) -> None:
        """Latch a fault (the first one stays)."""
        if self.fault is None:
            self.fault = message

    def clear(self) -> None:
        """Reset: clear the latch and the fault (the caller refuses it while ramping)."""
        self.stopped = False
        self.stop_reason = None
        self.fault = None

    def fresh(self, obs: Observation) -> Observation:
        """Only fresh frames reach the controller: a frame older than two periods, or one
        already used (a duplicate), is replaced by a blank image — its markers count as
        not seen, so the controller coasts, dead-reckons or stops instead of acting on
        old news. The original frames stay in the caller's hands for display."""
        max_age = 2.0 * self.period_s
        frames = list(obs.frames)
        stale = []
        for c, (frame, t_frame) in enumerate(zip(obs.frames, obs.frame_times, strict=True)):
            used = self._used[c]
            if obs.t - t_frame > max_age or (used is not None and t_frame <= used):
                frames[c] = np.zeros_like(frame)
                stale.append(c)
            else:
                self._used[c] = t_frame
                self.fresh_at[c] = obs.t
        self.stale = tuple(stale)
        if not stale:
            return obs
        return replace(obs, frames=tuple(frames))

    def command(
        self, q_dot: FloatArray, theta: FloatArray, p_base: FloatArray
    ) -> tuple[FloatArray, bool]:
        """The command that is sent, and whether the drives are to be disabled now.

        Args:
            q_dot: the controller's command, shape (3,), rad/s.
            theta: the encoders, shape (3,), rad.
            p_base: nominal FK of ``theta``, shape (3,), mm, base frame (NaN if unknown).
        Returns:
            (command, shape (3,), rad/s; True once a ramp after a stop or a fault reached
            rest: category 1, at rest then disable).
        """
        self.limited = []
        disable = False
        if self.ramping:
            step = self.decel * self.period_s
            last = self.last_q_dot
            speed = float(np.max(np.abs(last)))
            q_dot = last * (max(0.0, speed - step) / speed) if speed > 0 else np.zeros(3)
            if not np.any(q_dot):
                self.ramping = False
                disable = self.stopped or self.fault is not None
        elif self.stopped or self.fault:
            q_dot = np.zeros(3)
        elif not np.all(np.isfinite(q_dot)) or not np.all(np.isfinite(theta)):
            self.fault = "the controller produced a non-finite command; it was not sent"
            q_dot = np.zeros(3)
        else:
            # joint-limit and singularity margins, speed and acceleration limits
            q_dot, self.limited = limit_command(
                q_dot, self.last_q_dot, theta, self.geom, self.safety, self.period_s, p_base=p_base
            )
        self.step_rad_s = float(np.max(np.abs(q_dot - self.last_q_dot)))
        self.last_q_dot = q_dot
        return q_dot, disable
