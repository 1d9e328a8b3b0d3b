"""Dynamixel Protocol 2.0 packets (pure): the codec the bus emulator speaks.

A packet is ``FF FF FD 00 | ID | LEN_L LEN_H | INST | params | CRC_L CRC_H``, with byte
stuffing (``FF FF FD`` in the body is followed by an extra ``FD``) and the CRC-16 of
polynomial 0x8005 over everything before the CRC (ROBOTIS e-Manual, "Protocol 2.0").
:func:`encode_packet` builds one; :class:`PacketDecoder` splits a byte stream into
:class:`Packet` s, counting CRC and framing errors.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from enum import IntEnum

__all__ = [
    "ALERT",
    "BROADCAST_ID",
    "HEADER",
    "MAX_PACKET",
    "Instruction",
    "Packet",
    "PacketDecoder",
    "StatusError",
    "crc16",
    "encode_packet",
    "status_packet",
    "stuff",
    "unstuff",
]

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
ALERT = 0x80
"""Status error bit: a hardware error is latched (read Hardware Error Status)."""
MAX_PACKET = 1024


class Instruction(IntEnum):
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REBOOT = 0x08
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83


class StatusError(IntEnum):
    NONE = 0
    RESULT_FAIL = 1
    INSTRUCTION = 2
    CRC = 3
    DATA_RANGE = 4
    DATA_LENGTH = 5
    DATA_LIMIT = 6
    ACCESS = 7


@functools.cache
def _crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return tuple(table)


def crc16(data: bytes, crc: int = 0) -> int:
    """CRC-16 of Protocol 2.0 (polynomial 0x8005, initial 0, not reflected)."""
    table = _crc_table()
    for b in data:
        crc = ((crc << 8) ^ table[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Byte stuffing: an ``FD`` after every ``FF FF FD`` of ``body`` (instruction and
    parameters), so that the header pattern never appears inside a packet."""
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and out[-3:-1] == b"\xff\xff":
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Undo :func:`stuff`: drop the ``FD`` that follows each ``FF FF FD``."""
    out = bytearray()
    i = 0
    while i < len(body):
        b = body[i]
        out.append(b)
        if b == 0xFD and out[-3:-1] == b"\xff\xff" and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1
        i += 1
    return bytes(out)


def encode_packet(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    """A complete Protocol 2.0 packet: header, ID, length, stuffed body, CRC-16."""
    body = stuff(bytes([instruction]) + bytes(params))
    length = len(body) + 2
    head = HEADER + bytes([dxl_id & 0xFF, length & 0xFF, length >> 8])
    crc = crc16(head + body)
    return head + body + bytes([crc & 0xFF, crc >> 8])


def status_packet(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    """A status packet (instruction 0x55) with its error byte and parameters."""
    return encode_packet(dxl_id, Instruction.STATUS, bytes([error & 0xFF]) + bytes(params))


@dataclass(frozen=True)
class Packet:
    """A received packet, unstuffed: ``params`` excludes the instruction and CRC."""

    id: int
    instruction: int
    params: bytes
    size: int  # bytes on the wire


@dataclass
class PacketDecoder:
    """Splits a byte stream into packets; counts CRC and framing errors."""

    crc_errors: int = 0
    framing_errors: int = 0
    _buf: bytearray = field(default_factory=bytearray)

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes) -> list[Packet]:
        buf = self._buf
        buf.extend(data)
        out: list[Packet] = []
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # keep a possible partial header at the end
                keep = next((k for k in (3, 2, 1) if HEADER.startswith(bytes(buf[-k:]))), 0)
                if len(buf) > keep:
                    del buf[: len(buf) - keep]
                return out
            if start:
                del buf[:start]
            if len(buf) < 7:
                return out
            length = buf[5] | buf[6] << 8
            if length < 3 or length > MAX_PACKET:
                self.framing_errors += 1
                del buf[:1]
                continue
            total = 7 + length
            if len(buf) < total:
                return out
            raw = bytes(buf[:total])
            if crc16(raw[:-2]) != (raw[-2] | raw[-1] << 8):
                self.crc_errors += 1
                del buf[:1]  # resynchronise on the next header
                continue
            del buf[:total]
            body = unstuff(raw[7:-2])
            out.append(Packet(raw[4], body[0], body[1:], total))
