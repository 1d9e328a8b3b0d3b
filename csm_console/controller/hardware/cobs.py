"""The serial protocol's framing primitives (docs/serial-protocol.md, "Frames"):
CRC-16/CCITT-FALSE and Consistent Overhead Byte Stuffing, pure functions on bytes.
:mod:`csm_console.controller.hardware.protocol` builds its frames with them."""

from __future__ import annotations

import binascii

__all__ = ["cobs_decode", "cobs_encode", "crc16"]


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data``: poly 0x1021, init 0xFFFF, MSB first, no final XOR.

    ``crc16(b"123456789") == 0x29B1``.
    """
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: ``data`` without any 0x00 byte.

    The output is ``len(data) + 1 + len(data) // 254`` bytes at most (delimiter not
    included). Matches the reference vectors of Cheshire & Baker (1999).
    """
    out = bytearray()
    i, n = 0, len(data)
    while True:
        j = i
        while j < n and j - i < 254 and data[j] != 0:
            j += 1
        if j - i == 254:  # a full block: no implied zero after it
            out.append(0xFF)
            out += data[i:j]
            i = j
            if i == n:
                break
            continue
        out.append(j - i + 1)
        out += data[i:j]
        if j == n:
            break
        i = j + 1  # skip the zero the code byte stands for
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode`; raises ValueError on a malformed block."""
    if not data:
        raise ValueError("empty COBS frame")
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise ValueError(f"zero byte inside a COBS frame at {i}")
        end = i + code
        if end > n:
            raise ValueError(f"COBS block at {i} runs {end - n} bytes past the frame")
        block = data[i + 1 : end]
        if 0 in block:
            raise ValueError("zero byte inside a COBS block")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)
