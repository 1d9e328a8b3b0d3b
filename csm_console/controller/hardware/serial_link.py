"""The serial link to the joint firmware: the port, the HELLO handshake, the reader thread
that decodes TELEMETRY and the replies, the writes and the link's state
(:class:`SerialLink`), and what the link delivers (:class:`TelemetrySample`). The
commands and the status on top of it are
:class:`~csm_console.controller.hardware.serial_robot.SerialRobot`'s.

When the port errors or telemetry stops for longer than ``link_timeout_s`` the reader
marks the link down, closes the port and keeps trying to reopen it and handshake again.
The protocol is described in docs/serial-protocol.md.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from csm_console.controller.arrays import FloatArray
from csm_console.controller.hardware.protocol import (
    PROTOCOL_VERSION,
    Ack,
    FrameDecoder,
    Heartbeat,
    Hello,
    HelloAck,
    Message,
    MsgType,
    Nack,
    StatusFlags,
    Telemetry,
    encode,
    reason_text,
    seq_diff,
)
from csm_console.controller.hardware.robot_link import RobotLink
from csm_console.controller.math.validation import require_numbers

__all__ = ["CommandRejectedError", "SerialLink", "TelemetrySample"]

log = logging.getLogger(__name__)


def _serial_for_url(url: str, **kwargs: Any) -> Any:
    """``serial.serial_for_url``, imported when a port is opened: pyserial imports
    ``termios`` and ``fcntl`` on POSIX, which the simulated rig must not need."""
    import serial

    return serial.serial_for_url(url, **kwargs)


class CommandRejectedError(RuntimeError):
    """The firmware NACKed ENABLE, DISABLE or STOP.

    Attributes:
        reason: the :class:`~csm_console.controller.hardware.protocol.NackReason` code.
    """

    def __init__(self, what: str, reason: int) -> None:
        super().__init__(f"firmware refused {what}: {reason_text(reason)}")
        self.reason = reason


@dataclass(frozen=True)
class TelemetrySample:
    """One TELEMETRY message as received.

    Attributes:
        seq: host-side count of accepted telemetry messages (1, 2, …; never wraps or
            resets, unlike the firmware's u16 sequence number ``telemetry.seq``).
        host_time_s: ``time.monotonic()`` when the reader thread decoded it, s.
        telemetry: the message (device time, encoders, velocities, flags, …).
    """

    seq: int
    host_time_s: float
    telemetry: Telemetry

    @property
    def encoders(self) -> FloatArray:
        """Encoder angles θ_i1, shape (3,), rad."""
        return np.array(self.telemetry.encoders, dtype=np.float64)

    @property
    def velocities(self) -> FloatArray:
        """Joint velocities, shape (3,), rad/s."""
        return np.array(self.telemetry.velocities, dtype=np.float64)

    @property
    def flags(self) -> StatusFlags:
        return StatusFlags(self.telemetry.flags)

    @property
    def enabled(self) -> bool:
        return bool(self.flags & StatusFlags.ENABLED)


class SerialLink(RobotLink[TelemetrySample]):
    """The link to the firmware: the port, opened and reopened by the reader thread,
    the handshake, the decoding of what arrives and the writing of messages, with the
    state they share (one lock, ``_lock``, and its condition ``_cond``). Its arguments
    are :class:`~csm_console.controller.hardware.serial_robot.SerialRobot`'s.

    Thread safety: the reader thread is the only one that reads from the port or opens
    and closes it; writers take ``_write_lock``.
    """

    thread_name = "serial-robot"

    def __init__(
        self,
        url: str,
        *,
        baudrate: int = 1_000_000,
        timeout: float = 0.005,
        write_timeout: float = 0.05,
        link_timeout_s: float = 0.1,
        reconnect_interval_s: float = 0.1,
        handshake_timeout_s: float = 0.5,
        reply_timeout_s: float = 0.25,
        late_threshold_s: float = 0.02,
        watchdog_bridge_s: float = 0.0,
        serial_factory: Callable[..., Any] | None = None,
    ) -> None:
        super().__init__(url, threading.RLock())  # the state below
        self.baudrate = baudrate
        self.timeout = timeout
        self.write_timeout = write_timeout
        self.link_timeout_s = link_timeout_s
        self.reconnect_interval_s = reconnect_interval_s
        self.handshake_timeout_s = handshake_timeout_s
        self.reply_timeout_s = reply_timeout_s
        self.late_threshold_s = late_threshold_s
        self.watchdog_bridge_s = watchdog_bridge_s
        require_numbers(
            self,
            positive=(
                "timeout",
                "write_timeout",
                "link_timeout_s",
                "reconnect_interval_s",
                "handshake_timeout_s",
                "reply_timeout_s",
                "late_threshold_s",
            ),
            non_negative=("watchdog_bridge_s",),
        )
        self._open_port = serial_factory or _serial_for_url

        self._cond = threading.Condition(self._lock)  # telemetry, replies, session
        self._write_lock = threading.Lock()  # one writer at a time
        self._port: Any = None
        self._decoder = FrameDecoder()
        self._tx_seq = 0
        self._session = False  # HELLO_ACK received on the current port
        self._session_t = math.inf  # when it was received (monotonic, s)
        self._link_error: str | None = None  # set by writers, handled by the reader
        self._handshakes = 0
        self._hello_ack: HelloAck | None = None
        self._version_error: str | None = None
        self._replies: dict[int, tuple[Ack | Nack, int]] = {}  # acked seq → (reply, rx count)
        self._rx_count = 0
        self._last_rx = -math.inf  # monotonic time of the last message received
        self._last_tx = -math.inf  # … of the last frame written
        self._last_caller_tx = -math.inf  # … of the last one a caller (not the bridge) sent
        self.bridge_heartbeats = 0
        self._last_fw_seq: int | None = None
        self._best_delay: float | None = None  # min(host_rx − device_time), s
        self._fault: str | None = None
        self._last_link_fault: str | None = None
        self.dropped_frames = 0
        self.late_frames = 0
        self.firmware_resets = 0
        self.commands_dropped = 0
        self.commands_rejected = 0
        self.last_nack: Nack | None = None

    # -- reading ------------------------------------------------------------------------

    def wait_telemetry(
        self, after_seq: int | None = None, timeout: float = 0.1
    ) -> TelemetrySample | None:
        """Wait for a telemetry sample with ``seq > after_seq`` (host-side count; None:
        newer than the newest now). Returns it, or None on timeout."""
        deadline = time.monotonic() + timeout
        with self._cond:
            if after_seq is None:
                after_seq = self._rx_count
            while self._latest is None or self._latest.seq <= after_seq:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._latest

    # -- writing ------------------------------------------------------------------------

    def _send(
        self, make: Callable[[int], Message], *, need_session: bool, caller: bool = True
    ) -> int | None:
        """Encode ``make(seq)`` with the next sequence number and write it. Returns the
        sequence number used, or None if the link is down (nothing written). ``caller``:
        sent for a caller of the driver (the control loop), not by the link itself."""
        with self._write_lock:
            with self._lock:
                port = self._port
                if port is None or self._link_error is not None:
                    return None
                if need_session and not self._session:
                    return None
                seq = self._tx_seq
                frame = encode(make(seq))  # raises ValueError before anything is sent
                self._tx_seq = (seq + 1) & 0xFFFF
            try:
                port.write(frame)
            except OSError as exc:  # incl. pyserial's SerialException (an OSError)
                with self._lock:
                    if self._link_error is None:
                        self._link_error = f"write failed: {exc}"
                return None
            now = time.monotonic()
            with self._lock:
                self._last_tx = now
                if caller:
                    self._last_caller_tx = now
            return seq

    def _bridge(self, now: float) -> None:
        """Bridge the caller's silence (reader thread): a HEARTBEAT once half the
        firmware's watchdog passed without a frame, while the caller's last one is at
        most ``watchdog_bridge_s`` old. A control loop on a loaded, non-real-time host
        that runs a cycle late keeps the drives enabled (its last command still expires
        after the firmware's command lifetime: the robot holds still meanwhile); a loop
        silent for longer — hung, or dead — lets the watchdog trip, as it must."""
        if self.watchdog_bridge_s <= 0:
            return
        with self._lock:
            ack = self._hello_ack
            if not self._session or ack is None:
                return
            due = now - self._last_tx > 0.5e-3 * ack.watchdog_ms
            bridged = now - self._last_caller_tx <= self.watchdog_bridge_s
        if due and bridged:
            if self._send(lambda s: Heartbeat(seq=s), need_session=True, caller=False) is not None:
                with self._lock:
                    self.bridge_heartbeats += 1

    # -- the reader thread -------------------------------------------------------------

    def _open(self) -> Any:
        port = self._open_port(
            self.url,
            baudrate=self.baudrate,
            timeout=self.timeout,
            write_timeout=self.write_timeout,
        )
        try:
            port.reset_input_buffer()
        except (OSError, AttributeError):  # SerialException is an OSError
            pass
        return port

    def _run(self) -> None:
        hello_at = -math.inf  # when the last HELLO was sent
        handshake_deadline = time.monotonic() + self.handshake_timeout_s
        down_since: float | None = None
        was_session = False
        with self._lock:
            self._last_rx = time.monotonic()
        while not self._halt.is_set():
            with self._lock:
                port = self._port
            if port is None:  # link down: try to reopen every reconnect_interval_s
                if down_since is not None:
                    wait = down_since + self.reconnect_interval_s - time.monotonic()
                    if wait > 0 and self._halt.wait(wait):
                        break
                down_since = time.monotonic()
                try:
                    port = self._open()
                except (OSError, ValueError) as exc:  # SerialException is an OSError
                    log.debug("reopening %s failed: %s", self.url, exc)
                    continue
                with self._lock:
                    self._port = port
                    self._link_error = None
                    self._last_rx = time.monotonic()
                    self._decoder.reset()
                hello_at = -math.inf
                handshake_deadline = time.monotonic() + self.handshake_timeout_s
            try:
                n = port.in_waiting
                data = port.read(n if n > 0 else 1)
            except (OSError, TypeError, AttributeError) as exc:  # SerialException too
                self._link_down(f"read failed: {exc}")
                was_session = False
                continue
            now = time.monotonic()
            with self._lock:
                if data:
                    for msg in self._decoder.feed(bytes(data)):
                        self._on_message(msg, now)
                error, session, last_rx = self._link_error, self._session, self._last_rx
            if error is not None:
                self._link_down(error)
                was_session = False
                continue
            if now - last_rx > self.link_timeout_s:
                self._link_down(
                    f"link down: no data from the firmware for {now - last_rx:.3f} s "
                    f"(> {self.link_timeout_s} s)"
                )
                was_session = False
                continue
            prev, was_session = was_session, session
            if not session:
                if prev:  # the firmware restarted: handshake again on this port
                    hello_at = -math.inf
                    handshake_deadline = now + self.handshake_timeout_s
                if now > handshake_deadline:
                    self._link_down(
                        f"handshake failed: no HELLO_ACK within {self.handshake_timeout_s} s"
                    )
                    was_session = False
                    continue
                if now - hello_at > 0.05:  # (re)send HELLO every 50 ms
                    hello_at = now
                    self._send(
                        lambda s: Hello(PROTOCOL_VERSION, seq=s), need_session=False, caller=False
                    )
                continue
            self._bridge(now)
        with self._lock:
            port, self._port = self._port, None
            self._session = False
            self._cond.notify_all()
        _close_quietly(port)

    def _link_down(self, reason: str) -> None:
        """Close the port, report ``reason``; the loop reopens it later."""
        with self._lock:
            was_up = self._session
            port, self._port = self._port, None
            self._session = False
            self._link_error = None
            self._fault = reason
            self._last_link_fault = reason
            self._replies.clear()
            self._cond.notify_all()
        if was_up:
            log.warning("serial robot %s: %s", self.url, reason)
        _close_quietly(port)

    def _on_message(self, msg: Message, now: float) -> None:
        """Handle one decoded message (reader thread, ``_lock`` held)."""
        self._last_rx = now
        if isinstance(msg, HelloAck):
            self._on_hello_ack(msg)
        elif not self._session:
            return  # anything before the handshake belongs to an older session
        elif isinstance(msg, Telemetry):
            if msg.flags & StatusFlags.NO_SESSION:  # the firmware restarted under us
                self._session = False
                self.firmware_resets += 1
                self._fault = "firmware restarted: handshaking again (the robot stays disabled)"
                self._last_link_fault = self._fault
                log.warning("serial robot %s: %s", self.url, self._fault)
                return
            self._on_telemetry(msg, now)
        elif isinstance(msg, Ack | Nack):
            self._count_seq(msg.seq)
            if isinstance(msg, Nack) and msg.acked_type == MsgType.VELOCITY_COMMAND:
                self.commands_rejected += 1
                self.last_nack = msg
            elif isinstance(msg, Nack) and msg.acked_type == MsgType.HEARTBEAT:
                self.last_nack = msg
            else:
                self._replies[msg.acked_seq] = (msg, self._rx_count)
                if len(self._replies) > 64:  # replies nobody waited for
                    self._replies.pop(next(iter(self._replies)))
                self._cond.notify_all()

    def _on_hello_ack(self, msg: HelloAck) -> None:
        if msg.protocol_version != PROTOCOL_VERSION:
            self._version_error = (
                f"firmware at {self.url!r} speaks protocol version {msg.protocol_version}; "
                f"this console speaks {PROTOCOL_VERSION}"
            )
            self._fault = self._version_error
            self._cond.notify_all()
            return
        if self._session:
            return  # a duplicate answer to a resent HELLO
        self._session = True
        self._session_t = time.monotonic()
        self._hello_ack = msg
        self._handshakes += 1
        if self._handshakes > 1:
            self.reconnects += 1
        self._last_fw_seq = msg.seq
        self._best_delay = None
        self._fault = None
        self._cond.notify_all()
        log.info("serial robot %s: connected to %s", self.url, msg.firmware_version)

    def _count_seq(self, seq: int) -> bool:
        """Track the firmware's sequence numbers; False if ``seq`` is old (reordered)."""
        if self._last_fw_seq is None:
            self._last_fw_seq = seq
            return True
        gap = seq_diff(seq, self._last_fw_seq)
        if gap <= 0:
            self.late_frames += 1
            return False
        self.dropped_frames += gap - 1
        self._last_fw_seq = seq
        return True

    def _on_telemetry(self, msg: Telemetry, now: float) -> None:
        if not self._count_seq(msg.seq):
            return  # out of order: never replaces a newer sample
        # arrival delay relative to the fastest seen (removes the clock offset; the
        # device clock wraps every 71 min, which only resets the estimate)
        delay = now - msg.device_time_us * 1e-6
        if self._best_delay is None or delay < self._best_delay or delay > self._best_delay + 60:
            self._best_delay = delay
        elif delay - self._best_delay > self.late_threshold_s:
            self.late_frames += 1
        self._rx_count += 1
        self._latest = TelemetrySample(self._rx_count, now, msg)
        self._cond.notify_all()


def _close_quietly(port: Any) -> None:
    if port is None:
        return
    try:
        port.close()
    except Exception as exc:  # a dead port may fail to close; nothing left to do
        log.debug("closing the port failed: %s", exc)
