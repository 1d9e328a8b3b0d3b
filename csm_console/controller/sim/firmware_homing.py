"""The emulated firmware's homing (docs/serial-protocol.md, HOME): every joint seeks its
endstop at the homing speed, its encoder's zero is set where the endstop triggers (to
the angle the host sent), then each backs off below it. The endstops are the simulated
robot's: a joint's true angle at or above ``FirmwareConfig.endstop_rad``.

Homing ends with the HOMED flag, or fails (a latched category-1 stop, fault HOMING) when
a joint travels ``homing_max_travel_rad`` without its endstop, an endstop is still
triggered after the back-off, or it takes longer than ``homing_timeout_s``; a STOP, the
watchdog and DISABLE end it too, not homed.
"""

from __future__ import annotations

import math

from csm_console.controller.arrays import FloatArray
from csm_console.controller.hardware.protocol import FaultCode, Home, NackReason
from csm_console.controller.sim.firmware_state import FirmwareState

__all__ = ["FirmwareHoming"]


class FirmwareHoming(FirmwareState):
    """HOME and the homing tick, with ``lock`` held (the rules call them)."""

    def _encoders(self) -> FloatArray:
        """The encoder angles the telemetry reports: the robot's, zeroed by homing, rad."""
        return self.robot.encoders_at(self.robot.t) + self._zero

    def _home_refusal(self, msg: Home) -> NackReason | None:
        """Why HOME is refused now (None: it starts)."""
        lo, hi = self.robot.dynamics.joint_limits
        if not self._session:
            return NackReason.NO_SESSION
        if not all(math.isfinite(a) for a in msg.endstop_angles):
            return NackReason.NON_FINITE
        if not all(lo <= a <= hi for a in msg.endstop_angles):
            return NackReason.BAD_VALUE
        if not self._enabled:
            return NackReason.NOT_ENABLED
        if self._moving() or self._homing is not None:
            return NackReason.STILL_MOVING
        return None

    def _start_homing(self, msg: Home, t: float) -> None:
        self._apply((0.0, 0.0, 0.0), t)
        self._homing = "seek"
        self._homed = False
        self._found = set()
        self._home_endstop = tuple(float(a) for a in msg.endstop_angles)  # type: ignore[assignment]
        th = self.robot.theta
        self._home_start = (float(th[0]), float(th[1]), float(th[2]))
        self._home_t0 = self._t_alive = t

    def _homing_tick(self, t: float) -> FaultCode | None:
        """One tick of homing: the joints' commands, the zero set at each endstop. Returns
        the fault that ends it (the caller trips), or None."""
        if self._homing is None:
            return None
        cfg = self.config
        theta = self.robot.theta
        if t - self._home_t0 > cfg.homing_timeout_s:
            return FaultCode.HOMING
        v = [0.0, 0.0, 0.0]
        if self._homing == "seek":
            raw = self.robot.encoders_at(self.robot.t)
            for j in range(3):
                if j in self._found:
                    continue
                if theta[j] >= cfg.endstop_rad:  # found: this joint reads the host's angle
                    self._found.add(j)
                    self._zero[j] = self._home_endstop[j] - float(raw[j])
                elif theta[j] - self._home_start[j] > cfg.homing_max_travel_rad:
                    return FaultCode.HOMING
                else:
                    v[j] = cfg.homing_speed_rad_s
            if len(self._found) == 3:
                self._homing = "backoff"
        else:
            enc = self._encoders()
            for j in range(3):
                if enc[j] > self._home_endstop[j] - cfg.homing_backoff_rad:
                    v[j] = -cfg.homing_speed_rad_s
            if v == [0.0, 0.0, 0.0]:
                if any(th >= cfg.endstop_rad for th in theta):
                    return FaultCode.HOMING  # a switch that stays closed: stuck
                self._homing = None
                self._homed = True
        self._apply((v[0], v[1], v[2]), t)
        return None
