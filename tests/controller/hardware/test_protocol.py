"""The wire protocol: CRC and COBS vectors, message round trips, refusal of non-finite
commands, and a framing fuzz (noise, truncation, bit flips, arbitrary read splits)."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from csm_console.controller.hardware.protocol import (
    MAX_FRAME_BYTES,
    Ack,
    Disable,
    Enable,
    FrameDecoder,
    Heartbeat,
    Hello,
    HelloAck,
    Home,
    Message,
    MsgType,
    Nack,
    ProtocolError,
    Stop,
    Telemetry,
    VelocityCommand,
    cobs_decode,
    cobs_encode,
    crc16,
    decode_payload,
    encode,
    encode_payload,
    frame_payload,
    seq_diff,
)


def crc16_bitwise(data: bytes) -> int:
    """Reference CRC-16/CCITT-FALSE, bit by bit."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def test_crc16_known_vectors() -> None:
    assert crc16(b"123456789") == 0x29B1
    assert crc16(b"") == 0xFFFF
    assert crc16(b"\x00") == 0xE1F0
    assert crc16(b"A") == 0xB915


@given(st.binary(max_size=300))
def test_crc16_matches_bitwise_reference(data: bytes) -> None:
    assert crc16(data) == crc16_bitwise(data)


# Cheshire & Baker's examples (as listed on Wikipedia's COBS page).
_BLOCK = bytes(range(1, 255))  # 01 … FE
COBS_VECTORS = [
    (b"", b"\x01"),
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (_BLOCK, b"\xff" + _BLOCK),
    (b"\x00" + _BLOCK, b"\x01\xff" + _BLOCK),
    (_BLOCK + b"\xff", b"\xff" + _BLOCK + b"\x02\xff"),
    (bytes(range(2, 256)) + b"\x00", b"\xff" + bytes(range(2, 256)) + b"\x01\x01"),
    (bytes(range(3, 256)) + b"\x00\x01", b"\xfe" + bytes(range(3, 256)) + b"\x02\x01"),
]


@pytest.mark.parametrize(("raw", "stuffed"), COBS_VECTORS)
def test_cobs_known_vectors(raw: bytes, stuffed: bytes) -> None:
    assert cobs_encode(raw) == stuffed
    assert cobs_decode(stuffed) == raw


@given(st.binary(max_size=1200))
def test_cobs_round_trip_has_no_zeros(data: bytes) -> None:
    stuffed = cobs_encode(data)
    assert 0 not in stuffed
    assert len(stuffed) <= len(data) + 1 + len(data) // 254
    assert cobs_decode(stuffed) == data


@pytest.mark.parametrize("bad", [b"", b"\x00", b"\x05\x11\x22", b"\x03\x11\x00"])
def test_cobs_decode_rejects_malformed(bad: bytes) -> None:
    with pytest.raises(ValueError):
        cobs_decode(bad)


# --- messages ------------------------------------------------------------------------

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
f32x3 = st.tuples(f32, f32, f32)

messages: st.SearchStrategy[Message] = st.one_of(
    st.builds(Hello, protocol_version=u16, seq=u16),
    st.builds(
        HelloAck,
        protocol_version=u16,
        joint_count=u8,
        telemetry_hz=u16,
        watchdog_ms=u16,
        firmware_version=st.text(st.characters(min_codepoint=1, max_codepoint=0x7FF), max_size=8),
        seq=u16,
    ),
    st.builds(Enable, seq=u16),
    st.builds(Disable, seq=u16),
    st.builds(Stop, seq=u16),
    st.builds(Heartbeat, seq=u16),
    st.builds(VelocityCommand, host_time_us=u32, q_dot=f32x3, seq=u16),
    st.builds(Home, endstop_angles=f32x3, seq=u16),
    st.builds(Ack, acked_type=u8, acked_seq=u16, seq=u16),
    st.builds(Nack, acked_type=u8, acked_seq=u16, reason=u16, seq=u16),
    st.builds(
        Telemetry,
        device_time_us=u32,
        encoders=f32x3,
        velocities=f32x3,
        flags=u16,
        fault_code=u16,
        last_command_seq=u16,
        last_command_host_us=u32,
        rejected_commands=u16,
        late_commands=u16,
        rx_errors=u16,
        seq=u16,
    ),
)


@given(messages)
def test_every_message_round_trips(msg: Message) -> None:
    frame = encode(msg)
    assert frame.endswith(b"\x00") and 0 not in frame[:-1]
    assert decode_payload(encode_payload(msg)) == msg
    decoder = FrameDecoder()
    assert decoder.feed(frame) == [msg]
    assert decoder.errors == 0


def test_every_message_type_is_covered() -> None:
    example = {
        Hello(),
        HelloAck(1, 3, 250, 100, "fw"),
        Enable(),
        Disable(),
        Stop(),
        Heartbeat(),
        VelocityCommand(0, (0.0, 0.0, 0.0)),
        Home((1.7, 1.7, 1.7)),
        Ack(2, 0),
        Nack(4, 0, 1),
        Telemetry(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0, 0, 0),
    }
    assert {m.TYPE for m in example} == set(MsgType)
    telemetry_frame = encode(Telemetry(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0, 0, 0))
    assert len(telemetry_frame) <= 52  # 250 Hz × 52 B fits 230400 Bd with room


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e39])
def test_non_finite_velocity_cannot_be_encoded(bad: float) -> None:
    with pytest.raises(ValueError):
        encode(VelocityCommand(0, (0.0, bad, 0.0)))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e39])
def test_a_non_finite_endstop_angle_cannot_be_encoded(bad: float) -> None:
    with pytest.raises(ValueError, match="endstop_angles"):
        encode(Home((1.7, bad, 1.7)))
    with pytest.raises(ValueError, match="3 values"):
        encode(Home((1.7, 1.7)))  # type: ignore[arg-type]


def test_home_is_twelve_bytes_of_three_float32s() -> None:
    payload = encode_payload(Home((1.5, -0.25, 1.75), seq=7))
    assert payload == struct.pack("<BH3f", 0x07, 7, 1.5, -0.25, 1.75)


@pytest.mark.parametrize(
    "msg",
    [
        Enable(seq=0x10000),
        Hello(protocol_version=-1),
        VelocityCommand(1 << 32, (0.0, 0.0, 0.0)),
        HelloAck(1, 3, 250, 100, "x" * 17),
        Ack(256, 0),
    ],
)
def test_out_of_range_fields_cannot_be_encoded(msg: Message) -> None:
    with pytest.raises(ValueError):
        encode(msg)


def test_a_crafted_non_finite_command_decodes_for_the_firmware_to_refuse() -> None:
    payload = struct.pack("<BHI3f", MsgType.VELOCITY_COMMAND, 7, 0, 0.0, math.nan, 0.0)
    (msg,) = FrameDecoder().feed(frame_payload(payload))
    assert isinstance(msg, VelocityCommand) and math.isnan(msg.q_dot[1])


def test_decode_payload_rejects_unknown_type_and_wrong_length() -> None:
    with pytest.raises(ProtocolError):
        decode_payload(b"\x7f\x00\x00")
    with pytest.raises(ProtocolError):
        decode_payload(encode_payload(Hello()) + b"\x00")
    decoder = FrameDecoder()
    assert decoder.feed(frame_payload(b"\x7f\x00\x00")) == []
    assert decoder.bad_messages == 1


def test_seq_diff_wraps() -> None:
    assert seq_diff(1, 0) == 1
    assert seq_diff(0, 0xFFFF) == 1
    assert seq_diff(0xFFFF, 0) == -1
    assert seq_diff(5, 5) == 0


# --- framing fuzz ----------------------------------------------------------------------

# (floats exactly representable in f32, so that decode(encode(m)) == m)
SAMPLE = [
    Telemetry(123456, (0.125, -0.25, 0.375), (1.5, 0.0, -2.25), 0x23, 1, 42, 99, 1, 2, 3, seq=7),
    VelocityCommand(987654321, (0.5, -0.25, 3.0), seq=65535),
    HelloAck(1, 3, 250, 100, "csm-emu 0.1.0", seq=0),
    Nack(4, 12, 2, seq=8),
    Enable(seq=3),
]


NEXT = Heartbeat(seq=11)
"""The good frame sent after a damaged one."""


def _check_only_real(decoded: list[Message], sent: list[Message]) -> None:
    for msg in decoded:
        assert msg in sent, f"corrupt frame accepted: {msg!r}"


@settings(max_examples=150, derandomize=True)
@given(st.binary(min_size=1, max_size=600))
def test_random_noise_is_never_accepted_and_the_decoder_resyncs(noise: bytes) -> None:
    decoder = FrameDecoder()
    _check_only_real(decoder.feed(noise), [])
    good = SAMPLE[0]
    # the noise may leave a partial frame: the next delimiter ends it, then we resync
    out = decoder.feed(b"\x00" + encode(good))
    assert out[-1:] == [good]
    _check_only_real(out, [good])


@settings(max_examples=100, derandomize=True)
@given(st.sampled_from(SAMPLE), st.data())
def test_truncated_frames_are_dropped_and_the_next_one_decodes(
    msg: Message, data: st.DataObject
) -> None:
    frame = encode(msg)
    cut = data.draw(st.integers(0, len(frame) - 2))
    decoder = FrameDecoder()
    out = decoder.feed(frame[:cut] + b"\x00" + encode(SAMPLE[1]))
    assert out == [SAMPLE[1]]
    assert decoder.errors == (1 if cut > 0 else 0)


def test_every_single_bit_flip_is_rejected() -> None:
    """All 8·n single-bit errors in each sample frame (its delimiter included): no
    corrupt message comes out, and the following good frame always decodes."""
    for msg in SAMPLE:
        frame = encode(msg)
        for bit in range(8 * len(frame)):
            bad = bytearray(frame)
            bad[bit // 8] ^= 1 << (bit % 8)
            decoder = FrameDecoder()
            out = decoder.feed(bytes(bad) + b"\x00" + encode(NEXT))
            assert out == [NEXT], f"flip of bit {bit} in {msg!r}: decoded {out!r}"
            assert decoder.errors >= 1


def test_split_at_every_byte_boundary() -> None:
    stream = b"".join(encode(m) for m in SAMPLE)
    for cut in range(len(stream) + 1):
        decoder = FrameDecoder()
        assert decoder.feed(stream[:cut]) + decoder.feed(stream[cut:]) == SAMPLE
    decoder = FrameDecoder()
    assert [m for b in stream for m in decoder.feed(bytes([b]))] == SAMPLE


@settings(max_examples=100, derandomize=True)
@given(
    st.lists(st.sampled_from(SAMPLE), min_size=1, max_size=12),
    st.lists(st.binary(max_size=40), max_size=12),
    st.lists(st.integers(1, 64), min_size=1, max_size=50),
)
def test_interleaved_noise_random_read_sizes(
    sent: list[Message], noises: list[bytes], sizes: list[int]
) -> None:
    """Good frames, each preceded by noise and a delimiter, read in random chunk sizes:
    every good frame comes out, in order, and nothing else."""
    stream = b"".join(
        (noises[i] if i < len(noises) else b"") + b"\x00" + encode(m) for i, m in enumerate(sent)
    )
    decoder = FrameDecoder()
    out: list[Message] = []
    pos, k = 0, 0
    while pos < len(stream):
        n = sizes[k % len(sizes)]
        out += decoder.feed(stream[pos : pos + n])
        pos, k = pos + n, k + 1
    assert out == sent


def test_overlong_frames_are_discarded() -> None:
    decoder = FrameDecoder()
    out = decoder.feed(b"\x01" * (MAX_FRAME_BYTES + 10) + b"\x00" + encode(SAMPLE[0]))
    assert out == [SAMPLE[0]]
    assert decoder.framing_errors == 1
