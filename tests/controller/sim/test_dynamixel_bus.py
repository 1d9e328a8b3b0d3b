"""The Dynamixel bus emulator, with the official ROBOTIS SDK (``dynamixel_sdk``) as its
client over a pty: the SDK's own packet code, CRC check and byte stuffing."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator

import dynamixel_sdk.port_handler
import pytest
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)
from hypothesis import given
from hypothesis import strategies as st

from csm_console.controller.hardware.dynamixel_table import ADDR, HardwareError, to_signed
from csm_console.controller.sim.dynamixel_bus import BusConfig, DynamixelBus, default_bus
from csm_console.controller.sim.dynamixel_packets import (
    ALERT,
    PacketDecoder,
    StatusError,
    crc16,
    encode_packet,
    stuff,
    unstuff,
)
from csm_console.controller.sim.dynamixel_servers import PtyBus, serve_pty

IDS = (1, 2, 3)


@pytest.fixture(autouse=True)
def _short_gil_switch_interval() -> Iterator[None]:
    """The emulator answers from a thread of this interpreter while the SDK's own
    PortHandler spins in its read loop: a 0.5 ms GIL switch interval (the console's
    setting) lets it answer on a busy machine."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    yield
    sys.setswitchinterval(old)


@pytest.fixture(autouse=True)
def _patient_sdk(monkeypatch: pytest.MonkeyPatch) -> None:
    """The SDK waits 2 × LATENCY_TIMER + 2 ms (34 ms) for a status packet: real servos
    answer within microseconds, a thread of this process on a loaded 2-core machine may
    not be scheduled that soon. 250 ms makes that 502 ms; nothing else changes."""
    monkeypatch.setattr(dynamixel_sdk.port_handler, "LATENCY_TIMER", 250)


@pytest.fixture
def server() -> Iterator[PtyBus]:
    """Three emulated servos (IDs 1, 2, 3) on the default simulated robot, on a pty."""
    srv = serve_pty(default_bus(config=BusConfig(wire_timing=False)))  # bus time: elsewhere
    yield srv
    srv.close()


@pytest.fixture
def bus(server: PtyBus) -> DynamixelBus:
    return server.bus


@pytest.fixture
def sdk(server: PtyBus) -> Iterator[tuple[PortHandler, PacketHandler]]:
    """The SDK's PortHandler on the pty's slave (pyserial), 1 Mbit/s, Protocol 2.0."""
    port = PortHandler(server.slave_path)
    assert port.openPort() and port.setBaudRate(1_000_000)
    yield port, PacketHandler(2.0)
    port.closePort()


def ok(result: int, error: int = 0, what: object = None) -> None:
    assert result == COMM_SUCCESS and error == 0, (result, error, what)


# --- packets ---------------------------------------------------------------------------


def test_ping_packet_of_the_e_manual() -> None:
    # e-Manual, Protocol 2.0, PING example: ID 1 → FF FF FD 00 01 03 00 01 19 4E
    assert encode_packet(1, 0x01) == bytes.fromhex("FFFFFD000103000119 4E".replace(" ", ""))


@given(st.binary(max_size=200))
def test_crc_is_the_sdks(data: bytes) -> None:
    assert crc16(data) == PacketHandler(2.0).updateCRC(0, list(data), len(data))


@given(st.lists(st.sampled_from([0x00, 0xFD, 0xFF, 0x42]), max_size=60).map(bytes))
def test_stuffing_round_trip(body: bytes) -> None:
    stuffed = stuff(body)
    assert unstuff(stuffed) == body
    assert b"\xff\xff\xfd\xfd" in stuffed or b"\xff\xff\xfd" not in body


def test_decoder_resynchronises_after_garbage_and_a_bad_crc() -> None:
    good = encode_packet(2, 0x02, bytes([132, 0, 4, 0]))
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    dec = PacketDecoder()
    packets = dec.feed(b"\x00\xff\x13" + bytes(bad) + good[:5])
    packets += dec.feed(good[5:])
    assert [(p.id, p.instruction, p.params) for p in packets] == [(2, 0x02, bytes([132, 0, 4, 0]))]
    assert dec.crc_errors == 1


# --- the SDK against the emulator --------------------------------------------------------


def test_ping(sdk) -> None:
    port, ph = sdk
    for dxl_id in IDS:
        model, result, error = ph.ping(port, dxl_id)
        ok(result, error)
        assert model == 1020  # XM430-W350
    _, result, _ = ph.ping(port, 7)
    assert result == COMM_RX_TIMEOUT
    found, result = ph.broadcastPing(port)
    ok(result)
    assert sorted(found) == list(IDS)


REGISTERS = [  # (address, size, a value to write) — torque off, so EEPROM is writable
    (ADDR.RETURN_DELAY_TIME, 1, 0),
    (ADDR.OPERATING_MODE, 1, 1),
    (ADDR.VELOCITY_LIMIT, 4, 150),
    (ADDR.MAX_POSITION_LIMIT, 4, 3500),
    (ADDR.MIN_POSITION_LIMIT, 4, 600),
    (ADDR.STATUS_RETURN_LEVEL, 1, 2),
    (ADDR.BUS_WATCHDOG, 1, 5),
    (ADDR.GOAL_VELOCITY, 4, -42),
    (ADDR.INDIRECT_ADDRESS_1, 2, ADDR.PRESENT_POSITION),
    (ADDR.TORQUE_ENABLE, 1, 1),  # last: EEPROM is locked from here on
]


def test_write_and_read_back_each_register(sdk) -> None:
    port, ph = sdk
    write = {1: ph.write1ByteTxRx, 2: ph.write2ByteTxRx, 4: ph.write4ByteTxRx}
    read = {1: ph.read1ByteTxRx, 2: ph.read2ByteTxRx, 4: ph.read4ByteTxRx}
    for addr, size, value in REGISTERS:
        ok(*write[size](port, 2, addr, value & ((1 << 8 * size) - 1)), what=("write", addr))
        raw, result, error = read[size](port, 2, addr)
        ok(result, error, ("read", addr))
        assert to_signed(raw, size) == value, addr
    # read-only registers refuse writes, EEPROM refuses them with the torque on
    for addr in (ADDR.MODEL_NUMBER, ADDR.HARDWARE_ERROR_STATUS, ADDR.PRESENT_POSITION):
        result, error = ph.write1ByteTxRx(port, 2, addr, 1)
        assert result == COMM_SUCCESS and error == StatusError.ACCESS
    result, error = ph.write1ByteTxRx(port, 2, ADDR.OPERATING_MODE, 3)
    assert error == StatusError.ACCESS
    # beyond the Velocity Limit
    result, error = ph.write4ByteTxRx(port, 2, ADDR.GOAL_VELOCITY, 151)
    assert error == StatusError.DATA_LIMIT
    # the read-only registers read what the servo measures
    for addr, size in ((ADDR.MODEL_NUMBER, 2), (ADDR.PRESENT_TEMPERATURE, 1), (ADDR.MOVING, 1)):
        _, result, error = read[size](port, 2, addr)
        ok(result, error)


def test_byte_stuffing_through_the_sdk(sdk) -> None:
    """A value whose bytes are the header pattern: the SDK stuffs the WRITE, the
    emulator stuffs its status packet and the SDK removes the stuffing."""
    port, ph = sdk
    value = 0x00FDFFFF  # little-endian FF FF FD 00
    ok(*ph.write4ByteTxRx(port, 1, ADDR.MIN_POSITION_LIMIT, value))
    raw, result, error = ph.read4ByteTxRx(port, 1, ADDR.MIN_POSITION_LIMIT)
    ok(result, error)
    assert raw == value


def _velocity_mode(port, ph, goal_ids=IDS) -> None:
    for dxl_id in goal_ids:
        ok(*ph.write1ByteTxRx(port, dxl_id, ADDR.OPERATING_MODE, 1))
        ok(*ph.write1ByteTxRx(port, dxl_id, ADDR.TORQUE_ENABLE, 1))


def test_sync_write_and_sync_read_round_trip(sdk, bus: DynamixelBus) -> None:
    port, ph = sdk
    _velocity_mode(port, ph)
    goals = {1: 40, 2: -25, 3: 0}
    sw = GroupSyncWrite(port, ph, ADDR.GOAL_VELOCITY, 4)
    for dxl_id, v in goals.items():
        assert sw.addParam(dxl_id, list((v & 0xFFFFFFFF).to_bytes(4, "little")))
    ok(sw.txPacket())
    sr = GroupSyncRead(port, ph, ADDR.GOAL_VELOCITY, 4)
    for dxl_id in IDS:
        sr.addParam(dxl_id)
    ok(sr.txRxPacket())
    assert {i: to_signed(sr.getData(i, ADDR.GOAL_VELOCITY, 4), 4) for i in IDS} == goals
    time.sleep(0.3)  # the joints reach their goal velocity (40 ms lag)
    sr = GroupSyncRead(port, ph, ADDR.PRESENT_VELOCITY, 8)  # velocity and position
    for dxl_id in IDS:
        sr.addParam(dxl_id)
    ok(sr.txRxPacket())
    velocity = {i: to_signed(sr.getData(i, ADDR.PRESENT_VELOCITY, 4), 4) for i in IDS}
    assert all(abs(velocity[i] - goals[i]) <= 1 for i in IDS), velocity
    for k, dxl_id in enumerate(IDS):
        with bus.lock:
            theta = float(bus.robot.encoders_at(bus.robot.t)[k])
        ticks = to_signed(sr.getData(dxl_id, ADDR.PRESENT_POSITION, 4), 4)
        # the joint moves ≤ 1 rad/s × a few ms between the read and this look
        assert abs(bus.servos[k].joint.theta(ticks) - theta) < 0.02


def test_bus_watchdog_stops_a_joint_100_ms_after_the_last_packet(sdk, bus: DynamixelBus) -> None:
    port, ph = sdk
    _velocity_mode(port, ph, (1,))
    ok(*ph.write1ByteTxRx(port, 1, ADDR.BUS_WATCHDOG, 5))  # 5 × 20 ms
    for _ in range(20):  # keep the host talking for 200 ms
        time.sleep(0.01)
        ok(*ph.write4ByteTxRx(port, 1, ADDR.GOAL_VELOCITY, 40))  # ≈ 0.96 rad/s
    t_last = bus.now()  # the last status packet is in: the host goes silent
    with bus.lock:
        assert bus.robot.omega[0] > 0.9
    time.sleep(0.3)
    trips = bus.watchdog_trips(1)
    assert len(trips) == 1
    stop_after = trips[0] - bus.last_packet_time(1)  # on the servo's side
    print(f"bus watchdog tripped {stop_after * 1000:.1f} ms after the last packet")
    assert 0.1 <= stop_after <= 0.125
    # on the host's side (its last reply came in a little after the servo got the packet)
    assert 0.08 <= trips[0] - t_last <= 0.125
    with bus.lock:
        assert abs(bus.robot.omega[0]) < 0.01  # stopped
    raw, result, error = ph.read1ByteTxRx(port, 1, ADDR.BUS_WATCHDOG)
    ok(result, error)
    assert to_signed(raw, 1) == -1
    # goal writes are refused until the watchdog is cleared with 0
    result, error = ph.write4ByteTxRx(port, 1, ADDR.GOAL_VELOCITY, 10)
    assert error == StatusError.DATA_RANGE
    ok(*ph.write1ByteTxRx(port, 1, ADDR.BUS_WATCHDOG, 0))
    ok(*ph.write4ByteTxRx(port, 1, ADDR.GOAL_VELOCITY, 10))


def test_a_corrupted_byte_is_rejected_by_the_sdks_crc_check(sdk, bus: DynamixelBus) -> None:
    port, ph = sdk
    bus.corrupt_next_status()
    _, result, _ = ph.read4ByteTxRx(port, 3, ADDR.PRESENT_POSITION)
    assert result == COMM_RX_CORRUPT
    assert bus.status()["corrupted_sent"] == 1
    _, result, error = ph.read4ByteTxRx(port, 3, ADDR.PRESENT_POSITION)  # the next is fine
    ok(result, error)
    # and the emulator refuses a corrupted instruction: no answer at all
    packet = bytearray(encode_packet(3, 0x01))
    packet[-1] ^= 0x01
    port.clearPort()
    port.writePort(bytes(packet))
    time.sleep(0.05)
    assert port.readPort(64) == b""
    assert bus.status()["rx_crc_errors"] == 1


def test_overload_latches_until_reboot(sdk, bus: DynamixelBus) -> None:
    port, ph = sdk
    _velocity_mode(port, ph, (2,))
    bus.inject_hardware_error(2, HardwareError.OVERLOAD)
    raw, result, error = ph.read1ByteTxRx(port, 2, ADDR.HARDWARE_ERROR_STATUS)
    assert result == COMM_SUCCESS and error == ALERT and raw == HardwareError.OVERLOAD
    raw, _, _ = ph.read1ByteTxRx(port, 2, ADDR.TORQUE_ENABLE)
    assert raw == 0  # the torque went off
    result, error = ph.write1ByteTxRx(port, 2, ADDR.TORQUE_ENABLE, 1)
    assert error & ~ALERT == StatusError.RESULT_FAIL
    result, error = ph.reboot(port, 2)  # answered before the restart: still alerting
    assert result == COMM_SUCCESS and error == ALERT
    time.sleep(0.1)  # the servo restarts
    raw, result, error = ph.read1ByteTxRx(port, 2, ADDR.HARDWARE_ERROR_STATUS)
    ok(result, error)
    assert raw == 0
    ok(*ph.write1ByteTxRx(port, 2, ADDR.TORQUE_ENABLE, 1))


def test_a_servo_that_stops_answering(sdk, bus: DynamixelBus) -> None:
    port, ph = sdk
    bus.set_silent(3)
    _, result, _ = ph.ping(port, 3)
    assert result == COMM_RX_TIMEOUT
    sr = GroupSyncRead(port, ph, ADDR.PRESENT_POSITION, 4)
    for dxl_id in IDS:
        sr.addParam(dxl_id)
    assert sr.txRxPacket() == COMM_RX_TIMEOUT
    bus.set_silent(3, False)
    ok(sr.txRxPacket())
