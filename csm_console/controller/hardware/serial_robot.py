"""Driver for the Delta robot's joint firmware over a serial link (pyserial).

:class:`SerialRobot` opens any pyserial URL (``/dev/ttyUSB0``, ``socket://host:port``,
``loop://``, a pty path), performs the HELLO handshake, decodes TELEMETRY in a reader
thread and sends commands from the caller's thread (the control loop). When the port
errors or telemetry stops for longer than ``link_timeout_s`` it marks the link down,
closes the port and keeps trying to reopen it and handshake again — but it never sends
ENABLE by itself: after a link loss the firmware's watchdog has latched, and only an
explicit :meth:`SerialRobot.enable` starts the robot again. The protocol is described
in docs/serial-protocol.md.

Length: about 640 lines, nearly all of them :class:`SerialRobot`, whose reader thread,
reconnect, handshake and senders share one lock and the link's state; split apart they
would have to expose that state to each other.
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
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.hardware.protocol import (
    PROTOCOL_VERSION,
    Ack,
    Disable,
    Enable,
    FrameDecoder,
    Heartbeat,
    Hello,
    HelloAck,
    Message,
    MsgType,
    Nack,
    StatusFlags,
    Stop,
    Telemetry,
    VelocityCommand,
    encode,
    fault_text,
    reason_text,
    seq_diff,
)
from csm_console.controller.math.validation import require_numbers

__all__ = ["CommandRejectedError", "LinkDownError", "SerialRobot", "TelemetrySample"]

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


def _serial_for_url(url: str, **kwargs: Any) -> Any:
    """``serial.serial_for_url``, imported when a port is opened: pyserial imports
    ``termios`` and ``fcntl`` on POSIX, which the simulated rig must not need."""
    import serial

    return serial.serial_for_url(url, **kwargs)


class LinkDownError(ConnectionError):
    """The link to the firmware is down (or the handshake failed)."""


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


class SerialRobot:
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
        serial_factory: opens the port (tests); default ``serial.serial_for_url``.

    Thread safety: every public method may be called from any thread; the reader
    thread is the only one that reads from the port or opens and closes it.
    """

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
        serial_factory: Callable[..., Any] | None = None,
    ) -> None:
        self.url = url
        self.baudrate = baudrate
        self.timeout = timeout
        self.write_timeout = write_timeout
        self.link_timeout_s = link_timeout_s
        self.reconnect_interval_s = reconnect_interval_s
        self.handshake_timeout_s = handshake_timeout_s
        self.reply_timeout_s = reply_timeout_s
        self.late_threshold_s = late_threshold_s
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
        )
        self._open_port = serial_factory or _serial_for_url

        self._lock = threading.RLock()  # state below
        self._cond = threading.Condition(self._lock)  # telemetry, replies, session
        self._write_lock = threading.Lock()  # one writer at a time
        self._port: Any = None
        self._thread: threading.Thread | None = None
        self._halt = threading.Event()
        self._decoder = FrameDecoder()
        self._tx_seq = 0
        self._session = False  # HELLO_ACK received on the current port
        self._session_t = math.inf  # when it was received (monotonic, s)
        self._link_error: str | None = None  # set by writers, handled by the reader
        self._handshakes = 0
        self._hello_ack: HelloAck | None = None
        self._version_error: str | None = None
        self._replies: dict[int, tuple[Ack | Nack, int]] = {}  # acked seq → (reply, rx count)
        self._latest: TelemetrySample | None = None
        self._rx_count = 0
        self._last_rx = -math.inf  # monotonic time of the last message received
        self._last_fw_seq: int | None = None
        self._best_delay: float | None = None  # min(host_rx − device_time), s
        self._fault: str | None = None
        self._last_link_fault: str | None = None
        self.dropped_frames = 0
        self.late_frames = 0
        self.reconnects = 0
        self.firmware_resets = 0
        self.commands_sent = 0
        self.commands_dropped = 0
        self.commands_rejected = 0
        self.last_nack: Nack | None = None

    # -- lifecycle ---------------------------------------------------------------------

    def connect(self) -> HelloAck:
        """Open the port, handshake, and start the reader thread (which reconnects on
        its own from then on). Returns the firmware's HELLO_ACK.

        Raises:
            serial.SerialException: the port cannot be opened.
            TimeoutError: no HELLO_ACK within ``handshake_timeout_s``.
            LinkDownError: the firmware speaks another protocol version.
        """
        if self._thread is not None:
            raise RuntimeError("SerialRobot.connect() called twice")
        port = self._open()  # raises for a wrong path, a refused socket, …
        with self._lock:
            self._port = port
        self._halt.clear()
        self._thread = threading.Thread(target=self._run, name="serial-robot", daemon=True)
        self._thread.start()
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
        self._halt.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)
        with self._lock:
            port, self._port = self._port, None
            self._session = False
            self._cond.notify_all()
        _close_quietly(port)

    def __enter__(self) -> SerialRobot:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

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

    def command(self, q_dot: ArrayLike) -> bool:
        """Send joint velocities (shape (3,), rad/s, finite) to apply now.

        Returns False (and counts it) when the link is down; the firmware's NACKs arrive
        asynchronously (``status()["commands_rejected"]``).

        Raises:
            ValueError: not 3 finite numbers (nothing is sent).
        """
        q = np.asarray(q_dot, dtype=np.float64)
        if q.shape != (3,) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint velocity command must be 3 finite numbers; got {q_dot!r}")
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
        with self._lock:
            latest = self._latest
            return (
                self._session
                and latest is not None
                and latest.host_time_s >= self._session_t
                and latest.enabled
            )

    def latest_telemetry(self) -> TelemetrySample | None:
        """The newest telemetry received (None before the first)."""
        with self._lock:
            return self._latest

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

    # -- internals: writing ------------------------------------------------------------

    def _send(self, make: Callable[[int], Message], *, need_session: bool) -> int | None:
        """Encode ``make(seq)`` with the next sequence number and write it. Returns the
        sequence number used, or None if the link is down (nothing written)."""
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
            return seq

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

    # -- internals: the reader thread --------------------------------------------------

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
                    self._send(lambda s: Hello(PROTOCOL_VERSION, seq=s), need_session=False)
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
