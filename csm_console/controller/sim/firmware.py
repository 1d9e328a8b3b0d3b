"""Firmware emulator: the robot's joint controller, speaking the serial protocol
(docs/serial-protocol.md) over a pty, a TCP socket or any byte stream, and driving a
:class:`~csm_console.controller.sim.robot.SimRobot` in real time.

It enforces what the real firmware must enforce on its own, whatever the host does:

* nothing moves until ENABLE (after a HELLO); commands while disabled are NACKed;
* a command watchdog: no valid VELOCITY_COMMAND or HEARTBEAT for ``watchdog_s`` →
  category-1 stop (command zero; the joint dynamics decelerate within their
  acceleration limit), drives disabled, latched until ENABLE;
* a command is applied for at most ``command_timeout_s`` (heartbeats alone hold still);
* stale or reordered commands (host time stamp, sequence number) are refused;
* non-finite joint velocities are refused and fault the drives;
* joint-limit margins: a joint that would stop inside its margin trips a latched stop,
  and a command that drives a joint further into its margin is refused.

Its byte links are in :mod:`csm_console.controller.sim.links`; ``csm-console emulate-firmware
--pty`` (:mod:`csm_console.controller.sim.firmware_servers`) runs one on a pseudo-terminal, so the
console's real pyserial path can be exercised without hardware.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.hardware.protocol import (
    PROTOCOL_VERSION,
    Ack,
    Disable,
    Enable,
    FaultCode,
    FrameDecoder,
    Heartbeat,
    Hello,
    HelloAck,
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
from csm_console.controller.math.validation import require_numbers
from csm_console.controller.sim.device import EmulatedDevice
from csm_console.controller.sim.links import Stream
from csm_console.controller.sim.robot import SimRobot

__all__ = ["FirmwareConfig", "FirmwareEmulator", "default_emulator"]

FloatArray = NDArray[np.float64]

_U32 = 1 << 32


@dataclass(frozen=True)
class FirmwareConfig:
    """Firmware parameters.

    Attributes:
        telemetry_hz: TELEMETRY rate, Hz.
        watchdog_s: longest gap between valid commands/heartbeats while enabled, s.
        command_timeout_s: a velocity command is applied for at most this long, s.
        max_command_age_s: refuse commands whose host time stamp is this much older
            than the freshest one seen (after removing the clock offset), s.
        clock_drift_allowance: how fast the estimated host→firmware delay may grow
            (relative clock drift tolerated), s/s.
        limit_margin_rad: soft limits this far inside the joint limits, rad.
        standstill_rad_s: joints slower than this count as stopped, rad/s.
        tick_s: control tick, s (the emulator sleeps at most this long).
        firmware_version: reported in HELLO_ACK (≤ 16 UTF-8 bytes).
    """

    telemetry_hz: float = 250.0
    watchdog_s: float = 0.100
    command_timeout_s: float = 0.100
    max_command_age_s: float = 0.100
    clock_drift_allowance: float = 1e-3
    limit_margin_rad: float = 0.10
    standstill_rad_s: float = 0.01
    tick_s: float = 0.001
    firmware_version: str = "csm-emu 0.1.0"

    def __post_init__(self) -> None:
        require_numbers(
            self,
            positive=(
                "telemetry_hz",
                "watchdog_s",
                "command_timeout_s",
                "max_command_age_s",
                "standstill_rad_s",
                "tick_s",
            ),
            non_negative=("clock_drift_allowance", "limit_margin_rad"),
        )
        if len(self.firmware_version.encode("utf-8")) > 16:
            raise ValueError("FirmwareConfig.firmware_version must be at most 16 bytes")
        if self.watchdog_s * 1000 > 0xFFFF or self.telemetry_hz > 0xFFFF:
            raise ValueError("FirmwareConfig: watchdog_s or telemetry_hz out of range")


# --- the firmware ----------------------------------------------------------------------


class FirmwareEmulator(EmulatedDevice):
    """The joint firmware of the Delta robot, emulated on a :class:`SimRobot`.

    Args:
        robot: the simulated robot (its true dynamics). The emulator owns its time
            from :meth:`start` on: only the emulator thread advances it.
        stream: the link to the host (attach one later with :meth:`attach`).
        config: firmware parameters.
        clock: seconds, monotonic; default: ``robot.t`` at :meth:`start` plus the
            ``time.monotonic()`` elapsed since.

    Attributes:
        lock: held while the robot is advanced or read; take it to read ``robot``.
    """

    thread_name = "firmware-emulator"

    def __init__(
        self,
        robot: SimRobot,
        stream: Stream | None = None,
        *,
        config: FirmwareConfig | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        super().__init__(robot, stream, clock)
        self.config = config or FirmwareConfig()
        self._period = 1.0 / self.config.telemetry_hz
        self.trips: list[tuple[float, FaultCode]] = []
        """(firmware time, fault) of every category-1 stop, across restarts."""
        self._boot(self.robot.t, first=True)

    # -- state -------------------------------------------------------------------------

    def _boot(self, t: float, *, first: bool) -> None:
        """Power-on state: disabled, no session, counters and sequence numbers at 0."""
        self._t_boot = t
        self._down_until = -math.inf
        self._decoder = FrameDecoder()
        self._tx_seq = 0
        self._session = False
        self._enabled = False
        self._fault = FaultCode.NONE if first else FaultCode.RESET
        self._latched = StatusFlags(0) if first else StatusFlags.FAULT
        self._stopping = False
        # drives off at power-on, whatever the robot was doing (a previous firmware may
        # have left it moving): command zero unconditionally
        self._command: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.robot.command(self._command, max(t, self.robot.t))
        self._t_command = -math.inf
        self._t_alive = -math.inf
        self._last_cmd_seq: int | None = None
        self._last_cmd_host_us = 0
        self._delay_us: float | None = None  # best (smallest) host→firmware stamp offset
        self._t_delay = t
        self._next_telemetry = t
        self.rejected_commands = 0
        self.late_commands = 0
        self.accepted_commands = 0
        self.telemetry_sent = 0
        self.tx_dropped = 0

    @property
    def enabled(self) -> bool:
        with self.lock:
            return self._enabled

    @property
    def fault(self) -> FaultCode:
        with self.lock:
            return self._fault

    @property
    def applied_command(self) -> tuple[float, float, float]:
        """The joint velocities being applied now, rad/s."""
        with self.lock:
            return self._command

    def flags(self) -> StatusFlags:
        """The TELEMETRY flags now."""
        with self.lock:
            f = StatusFlags(self._latched)
            if self._enabled:
                f |= StatusFlags.ENABLED
            if self._moving():
                f |= StatusFlags.MOVING
            if self._stopping:
                f |= StatusFlags.STOPPING
            if not self._session:
                f |= StatusFlags.NO_SESSION
            return f

    def _moving(self) -> bool:
        return bool(np.max(np.abs(self.robot.omega)) > self.config.standstill_rad_s)

    # -- what the console's simulated cameras use (other threads) -----------------------

    def true_positions_at(self, times: ArrayLike) -> FloatArray:
        """True platform positions at recorded times (within the last second), shape
        (n, 3), mm, base frame."""
        with self.lock:
            return self.robot.positions_at(times)

    # -- lifecycle ---------------------------------------------------------------------

    def _link_attached(self) -> None:
        with self.lock:
            self._decoder.reset()

    def _started(self) -> None:
        self._boot(self.now(), first=True)

    def restart(self, downtime_s: float = 0.0) -> None:
        """Simulate a firmware reset: the drives drop out (the robot decelerates where it
        is), the session, enable and counters are cleared, fault RESET is latched, and
        the firmware is silent (ignores input, sends nothing) for ``downtime_s``."""
        with self.lock:
            t = self.now()
            self.robot.advance_to(t)
            self._boot(t, first=False)
            self._down_until = t + downtime_s
            self._next_telemetry = t + downtime_s

    # -- the firmware loop -------------------------------------------------------------

    def _run(self) -> None:
        cfg = self.config
        while not self._halt.is_set():
            link = self._link
            data = b""
            if link is None:
                time.sleep(cfg.tick_s)
            else:
                got = link.read(cfg.tick_s)
                if got is not None:
                    data = got
                else:  # the peer went away
                    with self._write_lock:
                        if self._link is link:
                            self._link = None
                            self._link_gone.set()
                    link.close()
            out = self._tick(data)
            if out:
                self._send(out)

    def _send(self, frames: list[bytes]) -> None:
        with self._write_lock:
            link = self._link
            if link is None:
                self.tx_dropped += len(frames)
                return
            if not link.write(b"".join(frames)):
                self.tx_dropped += len(frames)

    def _tick(self, data: bytes) -> list[bytes]:
        """One control tick at the current time: messages, safety, telemetry."""
        out: list[bytes] = []
        with self.lock:
            t = self.now()
            self.robot.advance_to(t)
            if t < self._down_until:
                return out  # rebooting: deaf and mute
            for msg in self._decoder.feed(data):
                reply = self._handle(msg, t)
                if reply is not None:
                    out.append(reply)
            self._supervise(t)
            if t >= self._next_telemetry:
                out.append(self._telemetry(t))
                self._next_telemetry += self._period
                if self._next_telemetry < t:  # overrun: resync rather than burst
                    self._next_telemetry = t + self._period
        return out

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
        enc = r.encoders_at(r.t)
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

    def _apply(self, q_dot: tuple[float, float, float], t: float) -> None:
        if q_dot != self._command:
            self._command = q_dot
            self.robot.command(q_dot, t)

    def _trip(self, code: FaultCode, t: float) -> None:
        """Category-1 stop: command zero (the dynamics decelerate), disable, latch."""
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
                if self._moving():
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
            elif t - self._t_command > cfg.command_timeout_s:
                self._apply((0.0, 0.0, 0.0), t)  # hold: no fresh command
            if self._enabled and self._limit_ahead():
                self._trip(FaultCode.JOINT_LIMIT, t)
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

    def status(self) -> dict[str, object]:
        """Counters and state, for tests and the CLI."""
        with self.lock:
            return {
                "session": self._session,
                "enabled": self._enabled,
                "fault": self._fault.name,
                "flags": int(self.flags()),
                "command": self._command,
                "accepted_commands": self.accepted_commands,
                "rejected_commands": self.rejected_commands,
                "late_commands": self.late_commands,
                "rx_crc_errors": self._decoder.crc_errors,
                "rx_framing_errors": self._decoder.framing_errors,
                "telemetry_sent": self.telemetry_sent,
                "tx_dropped": self.tx_dropped,
                "attached": self._link is not None,
            }


def default_emulator(seed: int = 0, config: FirmwareConfig | None = None) -> FirmwareEmulator:
    """The console's default simulated robot (``RigConfig()``, robot drawn with
    ``seed``, at home) behind an unattached, unstarted emulator."""
    from csm_console.controller.sim.rig import RigConfig, SimRig

    rig = RigConfig()
    robot = SimRobot(SimRig.draw_robot(rig, seed), rig.dynamics, rig.home())
    return FirmwareEmulator(robot, config=config)
