"""Driver for the Delta robot's joint firmware over a serial link (pyserial).

:class:`SerialRobot` opens any pyserial URL (``/dev/ttyUSB0``, ``socket://host:port``,
``loop://``, a pty path), performs the HELLO handshake, decodes TELEMETRY in a reader
thread and sends commands from the caller's thread (the control loop). When the port
errors or telemetry stops for longer than ``link_timeout_s`` it marks the link down,
closes the port and keeps trying to reopen it and handshake again — but it never sends
ENABLE by itself: after a link loss the firmware's watchdog has latched, and only an
explicit :meth:`SerialRobot.enable` starts the robot again. The protocol is described
in docs/serial-protocol.md.

The link itself — the port, the handshake, the reader thread and the writes — is
:class:`~csm_console.controller.hardware.serial_link.SerialLink`, which :class:`SerialRobot`
extends with the commands, the telemetry's waits and the status; what both robot
drivers share is :mod:`csm_console.controller.hardware.robot_link`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.hardware.protocol import (
    Disable,
    Enable,
    FaultCode,
    Heartbeat,
    HelloAck,
    Home,
    Message,
    Nack,
    StatusFlags,
    Stop,
    VelocityCommand,
    fault_text,
    reason_text,
)
from csm_console.controller.hardware.robot_link import LinkDownError
from csm_console.controller.hardware.serial_link import (
    CommandRejectedError,
    SerialLink,
    TelemetrySample,
    _close_quietly,
)

__all__ = [
    "DEFAULT_ENDSTOP_ANGLES_RAD",
    "CommandRejectedError",
    "LinkDownError",
    "SerialRobot",
    "TelemetrySample",
]

DEFAULT_ENDSTOP_ANGLES_RAD = (1.70, 1.70, 1.70)
"""The encoder angle each joint is set to where its endstop triggers, by default: the
firmware's endstop angle (firmware/core/fw_config.h ``FW_ENDSTOP_ANGLE_RAD``), rad."""


class SerialRobot(SerialLink):
    """The robot behind a serial link.

    Args:
        url: a pyserial URL or device path (``serial.serial_for_url``).
        baudrate: line rate, Bd (250 Hz telemetry needs ≥ 230400; USB CDC ignores it).
        timeout: read timeout of the port, s (the reader thread's polling period).
        write_timeout: write timeout of the port, s; a write that times out downs the
            link.
        link_timeout_s: telemetry silence after which the link is declared down, s.
        reconnect_interval_s: pause between attempts to reopen the port, s.
        handshake_timeout_s: how long to wait for HELLO_ACK, s.
        reply_timeout_s: how long :meth:`enable`, :meth:`disable` and :meth:`stop` wait
            for the ACK, s.
        late_threshold_s: telemetry arriving this much later than the fastest one seen
            (device clock offset removed) counts as a late frame, s.
        watchdog_bridge_s: how long the link may bridge the caller's silence with
            HEARTBEATs of its own, s: a control loop late by up to this long keeps the
            drives enabled (its last command expires after the firmware's command
            lifetime, so the robot holds still meanwhile); a longer silence lets the
            firmware's watchdog trip. 0 (the default): never — the protocol's watchdog
            as it is, what its tests measure; the console's rigs bridge 0.5 s.
        serial_factory: opens the port (tests); default ``serial.serial_for_url``.
        endstop_angles_rad: what :meth:`home` sends: the encoder angle each joint is set
            to where its endstop triggers, shape (3,), rad (the rig's endstop angle plus
            its encoder's offset).

    Thread safety: every public method may be called from any thread; the reader
    thread is the only one that reads from the port or opens and closes it.
    """

    def __init__(
        self,
        url: str,
        *,
        endstop_angles_rad: ArrayLike = DEFAULT_ENDSTOP_ANGLES_RAD,
        **link: Any,
    ) -> None:
        angles = np.asarray(endstop_angles_rad, dtype=np.float64)
        if angles.shape != (3,) or not np.all(np.isfinite(angles)):
            raise ValueError(f"endstop_angles_rad must be 3 finite angles; got {angles!r}")
        super().__init__(url, **link)
        self.endstop_angles_rad = (float(angles[0]), float(angles[1]), float(angles[2]))

    # -- lifecycle ---------------------------------------------------------------------

    def connect(self) -> HelloAck:
        """Open the port, handshake, and start the reader thread (which reconnects on
        its own from then on). Returns the firmware's HELLO_ACK.

        Raises:
            serial.SerialException: the port cannot be opened.
            TimeoutError: no HELLO_ACK within ``handshake_timeout_s``.
            LinkDownError: the firmware speaks another protocol version.
        """
        self._refuse_second_connect()
        port = self._open()  # raises for a wrong path, a refused socket, …
        with self._lock:
            self._port = port
        self._start_thread()
        deadline = time.monotonic() + self.handshake_timeout_s
        with self._cond:
            while not self._session and self._version_error is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(left)
            ack, error = self._hello_ack, self._version_error
            session = self._session
        if not session or ack is None:
            self.close()
            if error is not None:
                raise LinkDownError(error)
            raise TimeoutError(
                f"no HELLO_ACK from the firmware at {self.url!r} within "
                f"{self.handshake_timeout_s:.2f} s: is the firmware running, is this the "
                f"right port, is the baud rate {self.baudrate}?"
            )
        return ack

    def close(self) -> None:
        """Stop the reader thread and close the port (the firmware's watchdog will stop
        the robot if it was moving)."""
        self._stop_thread()
        with self._lock:
            port, self._port = self._port, None
            self._session = False
            self._cond.notify_all()
        _close_quietly(port)

    # -- commands ----------------------------------------------------------------------

    def enable(self) -> None:
        """Enable the drives (clears a latched fault). Blocks until the firmware ACKs and
        the telemetry that follows the ACK has arrived (so :attr:`enabled` is current).

        Raises:
            LinkDownError: not connected.
            CommandRejectedError: the firmware refused (e.g. still decelerating).
            TimeoutError: no reply within ``reply_timeout_s``.
        """
        self._request(Enable, "ENABLE")

    def disable(self) -> None:
        """Decelerate to zero and disable the drives; blocks until ACKed."""
        self._request(Disable, "DISABLE")

    def stop(self) -> None:
        """Category-1 stop: decelerate, disable, latched until :meth:`enable`. Blocks
        until ACKed. Not a certified emergency stop."""
        self._request(Stop, "STOP")

    def home(self) -> None:
        """Home every joint to its endstop (HOME with :attr:`endstop_angles_rad`); the
        firmware moves the joints and sets their zero, the host keeps its watchdog fed
        with :meth:`heartbeat` meanwhile (:attr:`homing`). Blocks until the ACK and the
        telemetry after it.

        Raises:
            RuntimeError: the firmware cannot home (no CAN_HOME flag in its telemetry).
            LinkDownError: not connected.
            CommandRejectedError: the firmware refused (disabled, moving, …).
            TimeoutError: no reply within ``reply_timeout_s``.
        """
        if not self.connected:
            raise LinkDownError(f"cannot send HOME: link to {self.url!r} is down")
        if not self._flag(StatusFlags.CAN_HOME):  # or no telemetry of this session yet
            self.wait_telemetry(timeout=self.reply_timeout_s)
        if not self._flag(StatusFlags.CAN_HOME):
            raise RuntimeError(
                f"the firmware at {self.url!r} cannot home: its telemetry has no CAN_HOME "
                "flag (protocol 1 without HOME; docs/serial-protocol.md)"
            )
        angles = self.endstop_angles_rad
        self._request(lambda seq: Home(angles, seq=seq), "HOME")

    @property
    def homing(self) -> bool:
        """The newest telemetry of this session says homing runs."""
        return self._flag(StatusFlags.HOMING)

    @property
    def homed(self) -> bool:
        """The joints' zero was set by homing since the firmware started."""
        return self._flag(StatusFlags.HOMED)

    def fault(self) -> str | None:
        """A fault the firmware latched by itself (its watchdog, a joint limit, a
        non-finite command, a restart, a failed homing), from this session's newest
        telemetry; None without one, and for the host's own STOP
        (:class:`~csm_console.controller.hardware.serial_rig.FaultingDrive`)."""
        if not self._flag(StatusFlags.FAULT):
            return None
        sample = self.latest_telemetry()
        code = sample.telemetry.fault_code if sample is not None else FaultCode.NONE
        if code in (FaultCode.NONE, FaultCode.STOP_REQUESTED):
            return None
        return f"the firmware stopped the robot: {fault_text(code)}"

    def reset(self) -> None:
        """Clear the firmware's latch without moving: ENABLE (at standstill; a zero
        command) then DISABLE. Nothing is sent without a latched fault.

        Raises:
            LinkDownError, CommandRejectedError, TimeoutError: as :meth:`enable`.
        """
        if self.fault() is None:
            return
        self.enable()
        self.disable()

    def command(self, q_dot: ArrayLike) -> bool:
        """Send joint velocities (shape (3,), rad/s, finite) to apply now.

        Returns False (and counts it) when the link is down; the firmware's NACKs arrive
        asynchronously (``status()["commands_rejected"]``).

        Raises:
            ValueError: not 3 finite numbers (nothing is sent).
        """
        q = self._joint_velocities(q_dot)
        host_us = int(time.monotonic() * 1e6) & 0xFFFFFFFF
        sent = self._send(
            lambda seq: VelocityCommand(host_us, (float(q[0]), float(q[1]), float(q[2])), seq=seq),
            need_session=True,
        )
        with self._lock:
            if sent is None:
                self.commands_dropped += 1
                return False
            self.commands_sent += 1
            return True

    def heartbeat(self) -> bool:
        """Keep the firmware's watchdog alive without commanding motion. False if the
        link is down."""
        return self._send(lambda seq: Heartbeat(seq=seq), need_session=True) is not None

    # -- telemetry and status ----------------------------------------------------------

    @property
    def connected(self) -> bool:
        """Port open and handshake done."""
        with self._lock:
            return self._session

    @property
    def enabled(self) -> bool:
        """The firmware's ENABLED flag in the newest telemetry (False when the link is
        down)."""
        return self._flag(StatusFlags.ENABLED)

    def _flag(self, flag: StatusFlags) -> bool:
        """``flag`` in the newest telemetry of this session (False when the link is down)."""
        with self._lock:
            latest = self._latest
            return bool(
                self._session
                and latest is not None
                and latest.host_time_s >= self._session_t
                and latest.flags & flag
            )

    def status(self) -> dict[str, Any]:
        """Link and firmware state and counters (a fresh dict, JSON-serialisable)."""
        with self._lock:
            latest = self._latest
            fresh = self._session and latest is not None and latest.host_time_s >= self._session_t
            # flags and fault only from this session's telemetry, never a stale sample
            t = latest.telemetry if fresh and latest is not None else None
            now = time.monotonic()
            code = t.fault_code if t is not None else 0
            fault = self._fault
            if fault is None and t is not None and t.flags & StatusFlags.FAULT:
                fault = fault_text(code)
            return {
                "url": self.url,
                "connected": self._session,
                "port_open": self._port is not None,
                "enabled": self.enabled,
                "homing": self.homing,
                "homed": self.homed,
                "endstop_angles_rad": list(self.endstop_angles_rad),
                "flags": [f.name for f in StatusFlags if t is not None and t.flags & f],
                "fault": fault,
                "fault_code": code,
                "fault_text": fault_text(code),
                "last_link_fault": self._last_link_fault,
                "crc_errors": self._decoder.crc_errors,
                "framing_errors": self._decoder.framing_errors,
                "bad_messages": self._decoder.bad_messages,
                "dropped_frames": self.dropped_frames,
                "late_frames": self.late_frames,
                "bridge_heartbeats": self.bridge_heartbeats,
                "reconnects": self.reconnects,
                "firmware_resets": self.firmware_resets,
                "commands_sent": self.commands_sent,
                "commands_dropped": self.commands_dropped,
                "commands_rejected": self.commands_rejected,
                "last_nack": reason_text(self.last_nack.reason) if self.last_nack else None,
                "telemetry_received": self._rx_count,
                "last_telemetry_age_s": (
                    now - self._latest.host_time_s if self._latest is not None else None
                ),
                "firmware_version": (self._hello_ack.firmware_version if self._hello_ack else None),
                "protocol_version": (self._hello_ack.protocol_version if self._hello_ack else None),
                "firmware_rejected_commands": t.rejected_commands if t else 0,
                "firmware_late_commands": t.late_commands if t else 0,
                "firmware_rx_errors": t.rx_errors if t else 0,
            }

    # -- internals ----------------------------------------------------------------------

    def _request(self, kind: Callable[..., Message], what: str) -> None:
        seq = self._send(lambda s: kind(seq=s), need_session=True)
        if seq is None:
            raise LinkDownError(f"cannot send {what}: link to {self.url!r} is down")
        deadline = time.monotonic() + self.reply_timeout_s
        with self._cond:
            while seq not in self._replies:
                left = deadline - time.monotonic()
                if not self._session:
                    raise LinkDownError(f"link to {self.url!r} went down during {what}")
                if left <= 0:
                    raise TimeoutError(f"no reply to {what} within {self.reply_timeout_s} s")
                self._cond.wait(left)
            reply, rx_count = self._replies.pop(seq)
            if isinstance(reply, Nack):
                raise CommandRejectedError(what, reply.reason)
            # wait for the telemetry sent after the ACK, so that ``enabled`` is current
            while self._rx_count <= rx_count and self._session:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no telemetry after the ACK of {what}")
                self._cond.wait(left)
