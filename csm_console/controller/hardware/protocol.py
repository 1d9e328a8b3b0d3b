"""The serial wire protocol between the console and the Delta robot's joint firmware.

Pure functions and frozen dataclasses, no I/O (docs/serial-protocol.md is the reference):

* a frame is ``COBS(header ‖ body ‖ crc16) ‖ 0x00``;
* the header is the message type (u8) and a sequence number (u16, one counter per
  direction, wraps at 2¹⁶);
* the body is a fixed little-endian layout per message type (``struct``);
* the CRC is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final
  XOR) over the unstuffed header and body, sent little-endian.

:func:`encode` turns one message into a complete frame (delimiter included) and refuses
anything that cannot be represented — in particular non-finite joint velocities.
:class:`FrameDecoder` turns a byte stream, cut anywhere, back into messages, counting and
dropping every frame that fails COBS, length or CRC checks and resynchronising at the
next 0x00.

Length: about 630 lines, one wire protocol: its message types, their byte layouts and
the codec stay together, so that a change to a message is made in one file (the CRC and
COBS primitives are :mod:`csm_console.controller.hardware.cobs`).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import Any, ClassVar, Final

from csm_console.controller.hardware.cobs import cobs_decode, cobs_encode, crc16

__all__ = [
    "MAX_FRAME_BYTES",
    "PROTOCOL_VERSION",
    "Ack",
    "Disable",
    "Enable",
    "FaultCode",
    "FrameDecoder",
    "Heartbeat",
    "Hello",
    "HelloAck",
    "Home",
    "Message",
    "MsgType",
    "Nack",
    "NackReason",
    "ProtocolError",
    "StatusFlags",
    "Stop",
    "Telemetry",
    "VelocityCommand",
    "cobs_decode",
    "cobs_encode",
    "crc16",
    "decode_payload",
    "encode",
    "encode_payload",
    "fault_text",
    "frame_payload",
    "reason_text",
    "seq_diff",
]

PROTOCOL_VERSION: Final = 1
"""Bumped on any incompatible change of a layout or of the meaning of a field."""

MAX_FRAME_BYTES: Final = 256
"""Longest encoded frame (without its delimiter) the decoder accepts; longer runs of
non-zero bytes are discarded as a framing error."""

FIRMWARE_VERSION_BYTES: Final = 16
"""Width of the NUL-padded UTF-8 firmware version string in HELLO_ACK."""

_HEADER = struct.Struct("<BH")
_CRC = struct.Struct("<H")


class ProtocolError(ValueError):
    """A payload that is not a valid message (unknown type, wrong length)."""


class MsgType(IntEnum):
    """Message type codes: host → firmware below 0x80, firmware → host from 0x80."""

    HELLO = 0x01
    ENABLE = 0x02
    DISABLE = 0x03
    VELOCITY_COMMAND = 0x04
    STOP = 0x05
    HEARTBEAT = 0x06
    HOME = 0x07
    """Capability :attr:`StatusFlags.CAN_HOME` (protocol version 1 with homing)."""
    HELLO_ACK = 0x81
    ACK = 0x82
    NACK = 0x83
    TELEMETRY = 0x84


class StatusFlags(IntFlag):
    """TELEMETRY ``flags`` bits (u16)."""

    ENABLED = 0x0001
    """Drives enabled and commands accepted."""
    MOVING = 0x0002
    """Some joint turns faster than the firmware's standstill threshold."""
    WATCHDOG_TRIPPED = 0x0004
    """Latched: no command or heartbeat arrived within the watchdog timeout."""
    LIMIT_HIT = 0x0008
    """Latched: a joint would have entered its limit margin."""
    FAULT = 0x0010
    """Latched: any fault (``fault_code`` says which); cleared by ENABLE."""
    STOPPING = 0x0020
    """A category-1 stop is decelerating the joints."""
    NO_SESSION = 0x0040
    """No valid HELLO since the firmware (re)started: the host must handshake again."""
    HOMING = 0x0080
    """Homing runs (HOME, or the board's HOME button): the firmware moves the joints."""
    HOMED = 0x0100
    """The joints' zero was set by homing since the firmware started."""
    CAN_HOME = 0x0200
    """Capability: the firmware accepts HOME (set in every frame of a firmware that does)."""


class FaultCode(IntEnum):
    """TELEMETRY ``fault_code``: why the firmware latched (0 = no fault)."""

    NONE = 0
    WATCHDOG = 1
    JOINT_LIMIT = 2
    NON_FINITE_COMMAND = 3
    STOP_REQUESTED = 4
    RESET = 5
    HOMING = 6

    @property
    def text(self) -> str:
        """A sentence for the operator."""
        return _FAULT_TEXT[self]


_FAULT_TEXT: Final = {
    FaultCode.NONE: "no fault",
    FaultCode.WATCHDOG: "command watchdog tripped: no command or heartbeat in time",
    FaultCode.JOINT_LIMIT: "a joint reached its limit margin",
    FaultCode.NON_FINITE_COMMAND: "received a non-finite joint velocity",
    FaultCode.STOP_REQUESTED: "stopped by the host (STOP)",
    FaultCode.RESET: "firmware restarted",
    FaultCode.HOMING: (
        "homing failed: an endstop not found within the travel, one still triggered after "
        "the back-off, or homing took too long"
    ),
}


class NackReason(IntEnum):
    """NACK ``reason``: why the firmware refused a message."""

    NOT_ENABLED = 1
    NON_FINITE = 2
    BAD_MESSAGE = 3
    UNKNOWN_TYPE = 4
    VERSION_MISMATCH = 5
    LATE_COMMAND = 6
    NO_SESSION = 7
    STILL_MOVING = 8
    JOINT_LIMIT = 9
    BAD_VALUE = 10
    HOMING = 11

    @property
    def text(self) -> str:
        """A sentence for the operator."""
        return _NACK_TEXT[self]


_NACK_TEXT: Final = {
    NackReason.NOT_ENABLED: "the drives are disabled (send ENABLE first)",
    NackReason.NON_FINITE: "the command holds a NaN or an infinity",
    NackReason.BAD_MESSAGE: "malformed message",
    NackReason.UNKNOWN_TYPE: "unknown message type",
    NackReason.VERSION_MISMATCH: "protocol version mismatch",
    NackReason.LATE_COMMAND: "the command is stale or out of order",
    NackReason.NO_SESSION: "no HELLO since the firmware started",
    NackReason.STILL_MOVING: "the joints are still moving (decelerating or homing)",
    NackReason.JOINT_LIMIT: "the command drives a joint further into its limit",
    NackReason.BAD_VALUE: "a value is outside its range",
    NackReason.HOMING: "homing runs: the firmware moves the joints",
}


def reason_text(code: int) -> str:
    """Operator text for a NACK reason code (unknown codes are named as such)."""
    try:
        return NackReason(code).text
    except ValueError:
        return f"unknown reason {code}"


def fault_text(code: int) -> str:
    """Operator text for a fault code (unknown codes are named as such)."""
    try:
        return FaultCode(code).text
    except ValueError:
        return f"unknown fault {code}"


# --- messages -----------------------------------------------------------------------
# Every message carries the frame header's sequence number as ``seq`` (u16).


@dataclass(frozen=True)
class Hello:
    """Host → firmware: open a session. Body: ``protocol_version`` u16."""

    TYPE: ClassVar[MsgType] = MsgType.HELLO
    protocol_version: int = PROTOCOL_VERSION
    seq: int = 0


@dataclass(frozen=True)
class HelloAck:
    """Firmware → host: the answer to HELLO.

    Attributes:
        protocol_version: the firmware's protocol version (u16).
        joint_count: number of joints (u8; 3 on the Delta).
        telemetry_hz: TELEMETRY rate, Hz (u16).
        watchdog_ms: command watchdog timeout, ms (u16).
        firmware_version: UTF-8, at most 16 bytes (NUL-padded on the wire).
    """

    TYPE: ClassVar[MsgType] = MsgType.HELLO_ACK
    protocol_version: int
    joint_count: int
    telemetry_hz: int
    watchdog_ms: int
    firmware_version: str
    seq: int = 0


@dataclass(frozen=True)
class Enable:
    """Host → firmware: enable the drives and clear a latched fault (empty body)."""

    TYPE: ClassVar[MsgType] = MsgType.ENABLE
    seq: int = 0


@dataclass(frozen=True)
class Disable:
    """Host → firmware: decelerate to zero, then disable the drives (empty body)."""

    TYPE: ClassVar[MsgType] = MsgType.DISABLE
    seq: int = 0


@dataclass(frozen=True)
class Stop:
    """Host → firmware: category-1 stop — decelerate, disable, latch until ENABLE."""

    TYPE: ClassVar[MsgType] = MsgType.STOP
    seq: int = 0


@dataclass(frozen=True)
class Heartbeat:
    """Host → firmware: keep the watchdog alive without commanding motion (empty body)."""

    TYPE: ClassVar[MsgType] = MsgType.HEARTBEAT
    seq: int = 0


@dataclass(frozen=True)
class Home:
    """Host → firmware: home every joint to its endstop (capability
    :attr:`StatusFlags.CAN_HOME`).

    Attributes:
        endstop_angles: the encoder angle each joint is set to where its endstop
            triggers, 3× f32, rad (the rig's: the endstop's angle plus the encoder's
            offset). Must be finite (``encode`` refuses anything else).
    """

    TYPE: ClassVar[MsgType] = MsgType.HOME
    endstop_angles: tuple[float, float, float]
    seq: int = 0


@dataclass(frozen=True)
class VelocityCommand:
    """Host → firmware: joint velocities to apply now.

    Attributes:
        host_time_us: the host's clock when the command was computed, µs (u32, wraps);
            the firmware uses it to refuse stale or reordered commands.
        q_dot: joint velocities, 3× f32, rad/s. Must be finite (``encode`` refuses
            anything else; the firmware NACKs and faults if one arrives anyway).
    """

    TYPE: ClassVar[MsgType] = MsgType.VELOCITY_COMMAND
    host_time_us: int
    q_dot: tuple[float, float, float]
    seq: int = 0


@dataclass(frozen=True)
class Ack:
    """Firmware → host: ENABLE, DISABLE or STOP ``acked_seq`` was carried out."""

    TYPE: ClassVar[MsgType] = MsgType.ACK
    acked_type: int
    acked_seq: int
    seq: int = 0


@dataclass(frozen=True)
class Nack:
    """Firmware → host: message ``acked_seq`` of type ``acked_type`` was refused.

    ``reason`` is a :class:`NackReason` code (u16).
    """

    TYPE: ClassVar[MsgType] = MsgType.NACK
    acked_type: int
    acked_seq: int
    reason: int
    seq: int = 0


@dataclass(frozen=True)
class Telemetry:
    """Firmware → host at a fixed rate (250 Hz by default).

    Attributes:
        device_time_us: firmware clock when the encoders were read, µs (u32, wraps).
        encoders: encoder angles θ_i1, 3× f32, rad.
        velocities: joint velocities, 3× f32, rad/s.
        flags: :class:`StatusFlags` bits (u16).
        fault_code: :class:`FaultCode` of the latched fault, 0 if none (u16).
        last_command_seq: ``seq`` of the last VELOCITY_COMMAND applied (u16).
        last_command_host_us: its ``host_time_us`` echoed back, µs (u32): the host can
            measure command → telemetry latency.
        rejected_commands: commands NACKed since start-up (u16, wraps).
        late_commands: commands refused as stale or out of order (u16, wraps).
        rx_errors: frames the firmware dropped (COBS, length, CRC) (u16, wraps).
    """

    TYPE: ClassVar[MsgType] = MsgType.TELEMETRY
    device_time_us: int
    encoders: tuple[float, float, float]
    velocities: tuple[float, float, float]
    flags: int
    fault_code: int
    last_command_seq: int
    last_command_host_us: int = 0
    rejected_commands: int = 0
    late_commands: int = 0
    rx_errors: int = 0
    seq: int = 0


Message = (
    Hello
    | HelloAck
    | Enable
    | Disable
    | Stop
    | Heartbeat
    | Home
    | VelocityCommand
    | Ack
    | Nack
    | Telemetry
)

_BODY: Final = {
    MsgType.HELLO: struct.Struct("<H"),
    MsgType.HELLO_ACK: struct.Struct(f"<HBHH{FIRMWARE_VERSION_BYTES}s"),
    MsgType.ENABLE: struct.Struct("<"),
    MsgType.DISABLE: struct.Struct("<"),
    MsgType.STOP: struct.Struct("<"),
    MsgType.HEARTBEAT: struct.Struct("<"),
    MsgType.HOME: struct.Struct("<3f"),
    MsgType.VELOCITY_COMMAND: struct.Struct("<I3f"),
    MsgType.ACK: struct.Struct("<BH"),
    MsgType.NACK: struct.Struct("<BHH"),
    MsgType.TELEMETRY: struct.Struct("<I3f3fHHHIHHH"),
}
"""Body layout of every message type (little-endian, no padding)."""


def _fields(msg: Message) -> tuple[object, ...]:
    """The body values of ``msg`` in wire order."""
    match msg:
        case Hello():
            return (msg.protocol_version,)
        case HelloAck():
            raw = msg.firmware_version.encode("utf-8")
            if len(raw) > FIRMWARE_VERSION_BYTES:
                raise ValueError(
                    f"firmware_version is {len(raw)} bytes; at most {FIRMWARE_VERSION_BYTES}"
                )
            return (msg.protocol_version, msg.joint_count, msg.telemetry_hz, msg.watchdog_ms, raw)
        case Enable() | Disable() | Stop() | Heartbeat():
            return ()
        case Home():
            return _finite3(msg.endstop_angles, "endstop_angles")
        case VelocityCommand():
            return (msg.host_time_us, *_finite3(msg.q_dot, "q_dot"))
        case Ack():
            return (msg.acked_type, msg.acked_seq)
        case Nack():
            return (msg.acked_type, msg.acked_seq, msg.reason)
        case Telemetry():
            return (
                msg.device_time_us,
                *msg.encoders,
                *msg.velocities,
                msg.flags,
                msg.fault_code,
                msg.last_command_seq,
                msg.last_command_host_us,
                msg.rejected_commands,
                msg.late_commands,
                msg.rx_errors,
            )
    raise TypeError(f"not a protocol message: {msg!r}")  # pragma: no cover


def _finite3(values: tuple[float, float, float], name: str) -> tuple[float, ...]:
    """Three finite float32-representable numbers (a body's 3×f32)."""
    v = tuple(values)
    if len(v) != 3:
        raise ValueError(f"{name} must hold 3 values; got {len(v)}")
    for x in v:
        if not (isinstance(x, int | float) and math.isfinite(x)):
            raise ValueError(f"{name} must be finite; got {values!r}")
        if abs(x) > 3.4e38:
            raise ValueError(f"{name} overflows float32: {values!r}")
    return v


def _build(kind: MsgType, seq: int, v: tuple[Any, ...]) -> Message:
    """The message of type ``kind`` from its unpacked body values (``struct`` order)."""
    match kind:
        case MsgType.HELLO:
            return Hello(protocol_version=v[0], seq=seq)
        case MsgType.HELLO_ACK:
            try:
                version = v[4].rstrip(b"\x00").decode("utf-8")
            except UnicodeDecodeError as exc:
                raise ProtocolError(f"firmware version is not UTF-8: {v[4]!r}") from exc
            return HelloAck(v[0], v[1], v[2], v[3], version, seq=seq)
        case MsgType.ENABLE:
            return Enable(seq=seq)
        case MsgType.DISABLE:
            return Disable(seq=seq)
        case MsgType.STOP:
            return Stop(seq=seq)
        case MsgType.HEARTBEAT:
            return Heartbeat(seq=seq)
        case MsgType.HOME:
            return Home((v[0], v[1], v[2]), seq=seq)
        case MsgType.VELOCITY_COMMAND:
            # Non-finite values are passed through: the firmware must see them to refuse.
            return VelocityCommand(v[0], (v[1], v[2], v[3]), seq=seq)
        case MsgType.ACK:
            return Ack(v[0], v[1], seq=seq)
        case MsgType.NACK:
            return Nack(v[0], v[1], v[2], seq=seq)
        case MsgType.TELEMETRY:
            return Telemetry(
                device_time_us=v[0],
                encoders=(v[1], v[2], v[3]),
                velocities=(v[4], v[5], v[6]),
                flags=v[7],
                fault_code=v[8],
                last_command_seq=v[9],
                last_command_host_us=v[10],
                rejected_commands=v[11],
                late_commands=v[12],
                rx_errors=v[13],
                seq=seq,
            )
    raise ProtocolError(f"unknown message type {kind}")  # pragma: no cover


# --- messages ⇄ frames -----------------------------------------------------------------


def encode_payload(msg: Message) -> bytes:
    """Header ‖ body of ``msg`` (unstuffed, without CRC).

    Raises:
        ValueError: a field is out of its range (u8/u16/u32), a float is not finite or
            overflows f32, or the firmware version string is too long.
    """
    if not 0 <= msg.seq <= 0xFFFF:
        raise ValueError(f"seq must be a u16; got {msg.seq}")
    try:
        return _HEADER.pack(int(msg.TYPE), msg.seq) + _BODY[msg.TYPE].pack(*_fields(msg))
    except struct.error as exc:
        raise ValueError(f"cannot encode {msg!r}: {exc}") from exc


def frame_payload(payload: bytes) -> bytes:
    """The wire frame for an unstuffed payload: ``COBS(payload ‖ crc16) ‖ 0x00``.

    Low level: it does not check that ``payload`` is a valid message (tests use it to
    craft frames :func:`encode` refuses to build).
    """
    return cobs_encode(payload + _CRC.pack(crc16(payload))) + b"\x00"


def encode(msg: Message) -> bytes:
    """A complete frame for ``msg``, delimiter included (see :func:`encode_payload`)."""
    return frame_payload(encode_payload(msg))


def decode_payload(payload: bytes) -> Message:
    """The message in an unstuffed payload (header ‖ body, CRC already removed).

    Raises:
        ProtocolError: unknown message type or a body of the wrong length.
    """
    if len(payload) < _HEADER.size:
        raise ProtocolError(f"payload of {len(payload)} bytes is shorter than the header")
    type_code, seq = _HEADER.unpack_from(payload)
    try:
        kind = MsgType(type_code)
    except ValueError as exc:
        raise ProtocolError(f"unknown message type 0x{type_code:02x}") from exc
    body = payload[_HEADER.size :]
    layout = _BODY[kind]
    if len(body) != layout.size:
        raise ProtocolError(f"{kind.name} body is {len(body)} bytes; expected {layout.size}")
    return _build(kind, seq, layout.unpack(body))


def seq_diff(a: int, b: int) -> int:
    """Signed wrapping difference ``a − b`` of two u16 sequence numbers, in [−2¹⁵, 2¹⁵)."""
    return ((a - b + 0x8000) & 0xFFFF) - 0x8000


class FrameDecoder:
    """Stream → messages. Feed it bytes as they arrive, cut anywhere.

    Every frame that fails COBS decoding or is too long counts as a framing error, every
    frame whose CRC does not match counts as a CRC error, and every CRC-valid frame that
    is not a valid message (unknown type, wrong length) counts as a bad message; all
    three are dropped and decoding resumes after the next 0x00.

    Attributes:
        crc_errors: frames dropped for a CRC mismatch.
        framing_errors: frames dropped for bad COBS, a length below header + CRC, or an
            overlong run without a delimiter.
        bad_messages: frames with a valid CRC but an unknown type or wrong body length.
        frames: messages decoded.
    """

    def __init__(self, max_frame_bytes: int = MAX_FRAME_BYTES) -> None:
        self.max_frame_bytes = max_frame_bytes
        self.crc_errors = 0
        self.framing_errors = 0
        self.bad_messages = 0
        self.frames = 0
        self._buf = bytearray()
        self._overflow = False  # discarding until the next delimiter

    @property
    def errors(self) -> int:
        """All frames dropped so far."""
        return self.crc_errors + self.framing_errors + self.bad_messages

    def reset(self) -> None:
        """Forget a partial frame (e.g. after reopening the port); counters are kept."""
        self._buf.clear()
        self._overflow = False

    def feed(self, data: bytes) -> list[Message]:
        """Decode every frame completed by ``data``; keep the unfinished tail."""
        out: list[Message] = []
        start = 0
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                self._append(data[start:])
                return out
            self._append(data[start:end])
            frame, overflow = bytes(self._buf), self._overflow
            self.reset()
            start = end + 1
            if overflow:
                self.framing_errors += 1
            elif frame:  # consecutive delimiters are idle fill, not errors
                msg = self._decode_frame(frame)
                if msg is not None:
                    out.append(msg)

    def _append(self, chunk: bytes) -> None:
        if self._overflow or not chunk:
            return
        if len(self._buf) + len(chunk) > self.max_frame_bytes:
            self._buf.clear()
            self._overflow = True
            return
        self._buf += chunk

    def _decode_frame(self, frame: bytes) -> Message | None:
        try:
            raw = cobs_decode(frame)
        except ValueError:
            self.framing_errors += 1
            return None
        if len(raw) < _HEADER.size + _CRC.size:
            self.framing_errors += 1
            return None
        payload, (crc,) = raw[: -_CRC.size], _CRC.unpack(raw[-_CRC.size :])
        if crc16(payload) != crc:
            self.crc_errors += 1
            return None
        try:
            msg = decode_payload(payload)
        except ProtocolError:
            self.bad_messages += 1
            return None
        self.frames += 1
        return msg
