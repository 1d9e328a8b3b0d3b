"""What the emulated firmware enforces on its own, whatever the host does, and how it
answers (:class:`FirmwareRules`): each message handled (HELLO, ENABLE, DISABLE, STOP,
HEARTBEAT, HOME, VELOCITY_COMMAND: refused when disabled, homing, stale, reordered,
non-finite or into a joint's margin), the command watchdog and timeout, the joint-limit
margins, the category-1 stop, and the frames it sends (ACK, NACK, TELEMETRY). Homing
itself is :mod:`csm_console.controller.sim.firmware_homing`.
"""

from __future__ import annotations

import math

from csm_console.controller.hardware.protocol import (
    PROTOCOL_VERSION,
    Ack,
    Disable,
    Enable,
    FaultCode,
    Heartbeat,
    Hello,
    HelloAck,
    Home,
    Message,
    Nack,
    NackReason,
    StatusFlags,
    Stop,
    Telemetry,
    VelocityCommand,
    encode,
    seq_diff,
)
from csm_console.controller.sim.firmware_homing import FirmwareHoming

__all__ = ["FirmwareRules"]

_U32 = 1 << 32


class FirmwareRules(FirmwareHoming):
    """The firmware's protocol handling and safety rules (module docstring), run by the
    emulator's loop with ``lock`` held."""

    def _frame(self, msg: Message) -> bytes:
        frame = encode(msg)
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF
        return frame

    def _ack(self, msg: Message) -> bytes:
        return self._frame(Ack(int(msg.TYPE), msg.seq, seq=self._tx_seq))

    def _nack(self, msg: Message, reason: NackReason) -> bytes:
        return self._frame(Nack(int(msg.TYPE), msg.seq, int(reason), seq=self._tx_seq))

    def _telemetry(self, t: float) -> bytes:
        r = self.robot
        enc = self._encoders()
        om = r.omega
        self.telemetry_sent += 1
        return self._frame(
            Telemetry(
                device_time_us=int((t - self._t_boot) * 1e6) % _U32,
                encoders=(float(enc[0]), float(enc[1]), float(enc[2])),
                velocities=(float(om[0]), float(om[1]), float(om[2])),
                flags=int(self.flags()),
                fault_code=int(self._fault),
                last_command_seq=self._last_cmd_seq or 0,
                last_command_host_us=self._last_cmd_host_us,
                rejected_commands=self.rejected_commands & 0xFFFF,
                late_commands=self.late_commands & 0xFFFF,
                rx_errors=self._decoder.errors & 0xFFFF,
                seq=self._tx_seq,
            )
        )

    def _trip(self, code: FaultCode, t: float) -> None:
        """Category-1 stop: command zero (the dynamics decelerate), disable, latch; it
        ends homing too, not homed."""
        self._homing = None
        self._enabled = False
        self._stopping = True
        self._fault = code
        self._latched |= StatusFlags.FAULT
        if code is FaultCode.WATCHDOG:
            self._latched |= StatusFlags.WATCHDOG_TRIPPED
        elif code is FaultCode.JOINT_LIMIT:
            self._latched |= StatusFlags.LIMIT_HIT
        self._apply((0.0, 0.0, 0.0), t)
        self.trips.append((t, code))

    def _handle(self, msg: Message, t: float) -> bytes | None:
        match msg:
            case Hello():
                ok = msg.protocol_version == PROTOCOL_VERSION
                if ok:
                    self._session = True
                    self._last_cmd_seq = None
                    self._delay_us = None
                cfg = self.config
                return self._frame(
                    HelloAck(
                        protocol_version=PROTOCOL_VERSION,
                        joint_count=3,
                        telemetry_hz=round(cfg.telemetry_hz),
                        watchdog_ms=round(cfg.watchdog_s * 1000),
                        firmware_version=cfg.firmware_version,
                        seq=self._tx_seq,
                    )
                )
            case Enable():
                if not self._session:
                    return self._nack(msg, NackReason.NO_SESSION)
                if self._moving() or self._homing is not None:
                    return self._nack(msg, NackReason.STILL_MOVING)
                self._enabled = True
                self._stopping = False
                self._fault = FaultCode.NONE
                self._latched = StatusFlags(0)
                self._apply((0.0, 0.0, 0.0), t)
                self._t_alive = t
                return self._ack(msg)
            case Disable():
                if self._enabled:
                    self._homing = None  # ends homing, not homed
                    self._enabled = False
                    self._stopping = True
                    self._apply((0.0, 0.0, 0.0), t)
                return self._ack(msg)
            case Stop():
                self._trip(FaultCode.STOP_REQUESTED, t)
                return self._ack(msg)
            case Heartbeat():
                if self._enabled:
                    self._t_alive = t
                return None
            case VelocityCommand():
                return self._velocity_command(msg, t)
            case Home():
                refusal = self._home_refusal(msg)
                if refusal is not None:
                    self.rejected_commands += 1
                    return self._nack(msg, refusal)
                self._start_homing(msg, t)
                return self._ack(msg)
            case _:  # a firmware → host message sent to the firmware
                self.rejected_commands += 1
                return self._nack(msg, NackReason.UNKNOWN_TYPE)

    def _velocity_command(self, msg: VelocityCommand, t: float) -> bytes | None:
        q = msg.q_dot
        reason: NackReason | None = None
        if not self._session:
            reason = NackReason.NO_SESSION
        elif not all(math.isfinite(v) for v in q):
            reason = NackReason.NON_FINITE
            if self._enabled:
                self._trip(FaultCode.NON_FINITE_COMMAND, t)
        elif not self._enabled:
            reason = NackReason.NOT_ENABLED
        elif self._homing is not None:
            reason = NackReason.HOMING  # the firmware moves the joints
        elif self._is_late(msg, t):
            reason = NackReason.LATE_COMMAND
            self.late_commands += 1
        elif self._into_limit(q):
            reason = NackReason.JOINT_LIMIT
            self._apply((0.0, 0.0, 0.0), t)
        if reason is not None:
            self.rejected_commands += 1
            return self._nack(msg, reason)
        self._apply((float(q[0]), float(q[1]), float(q[2])), t)
        self._t_command = self._t_alive = t
        self._last_cmd_seq = msg.seq
        self._last_cmd_host_us = msg.host_time_us
        self.accepted_commands += 1
        return None

    def _is_late(self, msg: VelocityCommand, t: float) -> bool:
        """Reordered (sequence number not after the last applied one) or stale (its
        host time stamp is older than the freshest stamp seen, offset removed)."""
        if self._last_cmd_seq is not None and seq_diff(msg.seq, self._last_cmd_seq) <= 0:
            return True
        now_us = int((t - self._t_boot) * 1e6)
        raw = (now_us - msg.host_time_us) % _U32
        delay = float(raw - _U32 if raw >= _U32 // 2 else raw)
        # the smallest delay seen is the clock offset; let it relax for clock drift
        if self._delay_us is not None:
            self._delay_us += (t - self._t_delay) * 1e6 * self.config.clock_drift_allowance
        self._t_delay = t
        if self._delay_us is None or delay < self._delay_us:
            self._delay_us = delay
        return delay - self._delay_us > self.config.max_command_age_s * 1e6

    def _soft_limits(self) -> tuple[float, float]:
        lo, hi = self.robot.dynamics.joint_limits
        m = self.config.limit_margin_rad
        return lo + m, hi - m

    def _into_limit(self, q: tuple[float, float, float]) -> bool:
        """Would ``q`` drive a joint that is inside its margin further in?"""
        lo, hi = self._soft_limits()
        theta = self.robot.theta
        eps = self.robot.dynamics.stiction
        return any(
            (th >= hi and v > eps) or (th <= lo and v < -eps)
            for th, v in zip(theta, q, strict=True)
        )

    def _supervise(self, t: float) -> None:
        """Watchdog, command expiry, limits, end of a stop."""
        cfg = self.config
        if self._enabled:
            if t - self._t_alive > cfg.watchdog_s:
                self._trip(FaultCode.WATCHDOG, t)
            elif self._homing is None and t - self._t_command > cfg.command_timeout_s:
                self._apply((0.0, 0.0, 0.0), t)  # hold: no fresh command
            # homing runs past the soft limit to the endstop, which is what it looks for
            if self._enabled and self._homing is None and self._limit_ahead():
                self._trip(FaultCode.JOINT_LIMIT, t)
            fault = self._homing_tick(t) if self._enabled else None
            if fault is not None:
                self._trip(fault, t)
        if self._stopping and not self._moving():
            self._stopping = False

    def _limit_ahead(self) -> bool:
        """Would a joint moving towards its limit stop inside the margin? The stopping
        distance of the lag + acceleration-limited servo is ≈ ω·τ + ω²/(2·a)."""
        lo, hi = self._soft_limits()
        dyn = self.robot.dynamics
        for th, om in zip(self.robot.theta, self.robot.omega, strict=True):
            if abs(om) <= self.config.standstill_rad_s:
                continue
            reach = th + om * dyn.tau_s + om * abs(om) / (2.0 * dyn.max_accel)
            if (om > 0 and reach >= hi) or (om < 0 and reach <= lo):
                return True
        return False
