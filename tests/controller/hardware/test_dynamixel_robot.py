"""The Dynamixel driver (official SDK) against the bus emulator over a pty: start-up
configuration, the per-cycle sync write/read, safety and counters, bus times."""

from __future__ import annotations

import math
import statistics
import sys
import time
from collections.abc import Iterator

import dynamixel_sdk.port_handler
import numpy as np
import pytest

from csm_console.controller.hardware.dynamixel_robot import DriveFaultError, DynamixelRobot
from csm_console.controller.hardware.dynamixel_table import (
    ADDR,
    READ_BLOCK,
    HardwareError,
    JointConfig,
    to_signed,
)
from csm_console.controller.sim.dynamixel_bus import BusConfig, DynamixelBus, default_bus
from csm_console.controller.sim.dynamixel_servers import PtyBus, serve_pty
from tests.controller.hardware.conftest import wait_for

JOINTS = (
    JointConfig(id=1, sign=1, zero_ticks=2048, max_speed_rad_s=2.5, limits_rad=(-1.2, 1.5)),
    JointConfig(id=2, sign=-1, gear_ratio=2.0, zero_ticks=1000, max_speed_rad_s=2.5),
    JointConfig(id=3, sign=1, zero_ticks=3000, max_speed_rad_s=2.5),
)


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


def serve(baudrate: int = 1_000_000) -> PtyBus:
    return serve_pty(default_bus(joints=JOINTS, config=BusConfig(baudrate=baudrate)))


@pytest.fixture
def server() -> Iterator[PtyBus]:
    srv = serve()
    yield srv
    srv.close()


@pytest.fixture
def robot(server: PtyBus) -> Iterator[DynamixelRobot]:
    r = DynamixelRobot(server.slave_path, JOINTS)
    r.connect()
    yield r
    r.close()


def reg(bus: DynamixelBus, dxl_id: int, addr: int, size: int) -> int:
    return to_signed(bus.register(dxl_id, addr, size), size)


def test_start_up_writes_the_servos_settings(server: PtyBus, robot: DynamixelRobot) -> None:
    bus = server.bus
    for j in JOINTS:
        assert reg(bus, j.id, ADDR.OPERATING_MODE, 1) == 1  # velocity mode
        assert reg(bus, j.id, ADDR.TORQUE_ENABLE, 1) == 0  # nothing moves until enable
        assert reg(bus, j.id, ADDR.BUS_WATCHDOG, 1) == 5  # 100 ms
        assert reg(bus, j.id, ADDR.RETURN_DELAY_TIME, 1) == 0
        assert reg(bus, j.id, ADDR.VELOCITY_LIMIT, 4) == j.velocity_limit_units()
        lo, hi = j.position_limit_ticks()
        assert reg(bus, j.id, ADDR.MIN_POSITION_LIMIT, 4) == max(lo, 0)
        assert reg(bus, j.id, ADDR.MAX_POSITION_LIMIT, 4) == min(hi, 4095)
        targets = [bus.register(j.id, ADDR.INDIRECT_ADDRESS_1 + 2 * n, 2) for n in range(11)]
        assert targets == [a + b for a, size in READ_BLOCK for b in range(size)]
    assert robot.models == (1020, 1020, 1020)
    # the encoders through sign, gear ratio and zero equal the simulated robot's
    sample = robot.latest_telemetry()
    assert sample is not None
    with server.bus.lock:
        truth = server.bus.robot.encoders_at(server.bus.robot.t)
    np.testing.assert_allclose(sample.encoders, truth, atol=2 * JOINTS[1].rad_per_tick)


def test_commands_move_the_joints_and_stop_turns_the_torque_off(
    server: PtyBus, robot: DynamixelRobot
) -> None:
    bus = server.bus
    assert not robot.command([0.5, 0.5, 0.5])  # not enabled: nothing moves
    robot.enable()
    assert robot.enabled
    q = np.array([0.4, -0.3, 0.2])
    for _ in range(30):
        robot.command(q)
        time.sleep(0.01)
    sample = robot.latest_telemetry()
    assert sample is not None
    np.testing.assert_allclose(sample.velocities, q, atol=0.05)
    with bus.lock:
        np.testing.assert_allclose(bus.robot.omega, q, atol=0.05)
    robot.stop()
    assert not robot.enabled
    assert all(reg(bus, j.id, ADDR.TORQUE_ENABLE, 1) == 0 for j in JOINTS)
    status = robot.status()
    assert status["timeouts"] == 0 and status["crc_errors"] == 0 and status["reads"] > 20


def test_a_stale_command_is_replaced_by_zero(server: PtyBus, robot: DynamixelRobot) -> None:
    robot.enable()
    robot.command([0.5, 0.5, 0.5])
    assert wait_for(lambda: server.bus.robot.omega[0] > 0.3, 1.0) is not None
    # no new command: after command_timeout_s (0.1 s) the driver sends zero, although the
    # bus keeps running (the servos' watchdog stays fed)
    assert wait_for(lambda: abs(server.bus.robot.omega[0]) < 0.01, 1.0) is not None
    assert robot.status()["commands_stale"] > 0
    assert server.bus.watchdog_trips(1) == []


def test_a_joint_past_its_limit_is_held(server: PtyBus, robot: DynamixelRobot) -> None:
    robot.enable()
    theta0 = robot.latest_telemetry().encoders[0]  # type: ignore[union-attr]
    assert theta0 < JOINTS[0].limits_rad[1]
    deadline = time.monotonic() + 4.0
    while time.monotonic() < deadline and robot.status()["limit_holds"] == 0:
        robot.command([2.0, 0.0, 0.0])
        time.sleep(0.01)
    assert robot.status()["limit_holds"] > 0
    for _ in range(30):
        robot.command([2.0, 0.0, 0.0])
        time.sleep(0.01)
    theta = robot.latest_telemetry().encoders[0]  # type: ignore[union-attr]
    # it stops just past the limit (the servo's deceleration), and no further
    assert JOINTS[0].limits_rad[1] <= theta < JOINTS[0].limits_rad[1] + 0.15
    for _ in range(20):  # back into the range is allowed
        robot.command([-0.5, 0.0, 0.0])
        time.sleep(0.01)
    assert robot.latest_telemetry().velocities[0] < -0.2  # type: ignore[union-attr]


def test_hardware_error_faults_until_the_operators_reset(
    server: PtyBus, robot: DynamixelRobot
) -> None:
    robot.enable()
    server.bus.inject_hardware_error(2, HardwareError.OVERLOAD | HardwareError.OVERHEATING)
    assert wait_for(lambda: robot.fault() is not None, 1.0) is not None
    fault = robot.fault()
    assert fault is not None
    assert "joint 2 (ID 2)" in fault and "overload" in fault and "overheating" in fault
    assert not robot.enabled
    time.sleep(0.2)
    assert robot.fault() == fault  # latched: the driver never reboots by itself
    assert robot.status()["reboots"] == 0
    with pytest.raises(DriveFaultError, match="joint 2"):
        robot.enable()
    robot.reset()
    assert robot.fault() is None and robot.status()["reboots"] == 1
    assert reg(server.bus, 2, ADDR.OPERATING_MODE, 1) == 1  # configured again
    robot.enable()
    assert robot.enabled


def test_counters_for_corrupted_and_missing_status_packets(
    server: PtyBus, robot: DynamixelRobot
) -> None:
    server.bus.corrupt_next_status()
    assert wait_for(lambda: robot.status()["crc_errors"] >= 1, 1.0) is not None
    status = robot.status()
    assert status["retries"] >= 1 and status["read_failures"] == 0  # the retry read it
    server.bus.set_silent(3)
    assert wait_for(lambda: robot.status()["read_failures"] >= 1, 5.0) is not None
    assert not robot.connected
    status = robot.status()
    assert status["timeouts"] >= 1 and status["retries"] >= 2  # the read and its retries
    server.bus.set_silent(3, False)
    assert wait_for(lambda: robot.connected, 5.0) is not None


def test_the_servos_stop_by_themselves_when_the_host_goes_silent(server: PtyBus) -> None:
    robot = DynamixelRobot(server.slave_path, JOINTS)
    robot.connect()
    robot.enable()
    for _ in range(20):
        robot.command([0.5, 0.5, 0.5])
        time.sleep(0.01)
    robot._halt.set()  # the host dies: its bus thread stops mid-motion
    robot._wake.set()
    assert robot._thread is not None
    robot._thread.join()
    assert wait_for(lambda: server.bus.watchdog_trips(1) != [], 1.0) is not None
    after = server.bus.watchdog_trips(1)[0] - server.bus.last_packet_time(1)
    assert 0.1 <= after <= 0.2, after  # the emulator thread may run late on a busy machine
    assert wait_for(lambda: np.all(np.abs(server.bus.robot.omega) < 0.01), 1.0) is not None
    robot._thread = None
    robot.close()


@pytest.mark.parametrize("baudrate", [1_000_000, 4_000_000])
def test_bus_time_per_cycle(baudrate: int) -> None:
    """One sync write (29 bytes) + one sync read (17 + 3 × 22 bytes): 112 bytes on the
    wire, 1.12 ms at 1 Mbit/s and 0.28 ms at 4 Mbit/s, plus the software's own time."""
    srv = serve(baudrate)
    robot = DynamixelRobot(srv.slave_path, JOINTS, baudrate=baudrate, bus_period_s=0.005)
    try:
        robot.connect()
        time.sleep(1.0)
        times = robot.bus_times()
    finally:
        robot.close()
        srv.close()
    wire_ms = 112 * 10 / baudrate * 1e3
    median = statistics.median(times) * 1e3
    print(
        f"\n{baudrate / 1e6:.0f} Mbit/s: bus cycle median {median:.2f} ms, "
        f"p90 {np.percentile(times, 90) * 1e3:.2f} ms over {len(times)} cycles "
        f"(wire time {wire_ms:.2f} ms)"
    )
    assert len(times) > 50
    assert wire_ms < median < wire_ms + 5.0
    assert not math.isnan(median)


def test_a_reading_is_stamped_when_its_sync_read_is_sent() -> None:
    """A servo latches its position as the instruction arrives; its reply then takes
    its time on the wire (66 bytes: 11.5 ms at 57 600 baud). So no reading is ever
    younger than that reply: stamped at the reply, one fetched just after it would be."""
    baudrate = 57_600
    srv = serve(baudrate)
    robot = DynamixelRobot(srv.slave_path, JOINTS, baudrate=baudrate, bus_period_s=0.05)
    ages = []
    try:
        robot.connect()
        assert wait_for(lambda: robot.latest_telemetry() is not None, 5.0) is not None
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            sample = robot.latest_telemetry()
            assert sample is not None
            ages.append(time.monotonic() - sample.host_time_s)
            time.sleep(0.003)
    finally:
        robot.close()
        srv.close()
    reply_s = 3 * 22 * 10 / baudrate
    assert len(ages) > 100
    assert min(ages) > 0.9 * reply_s, min(ages)


def test_a_watchdog_trip_faults_only_while_moving(server: PtyBus, robot: DynamixelRobot) -> None:
    bus = server.bus
    robot.enable()
    with robot._bus:  # the host stalls for 200 ms with the joints at rest
        time.sleep(0.2)
    assert wait_for(lambda: robot.status()["watchdog_trips"] >= 1, 1.0) is not None
    assert robot.fault() is None  # at rest: the servo held still anyway
    # the drives are still enabled: the bus thread clears the trip by itself (a tripped
    # servo would refuse every Goal Velocity), and the next command moves the joints
    assert wait_for(lambda: reg(bus, 1, ADDR.BUS_WATCHDOG, 1) == 5, 1.0) is not None
    assert robot.enabled
    for _ in range(20):
        robot.command([0.3, 0.3, 0.3])
        time.sleep(0.01)
    assert bus.robot.omega[0] == pytest.approx(0.3, abs=0.05)
    with robot._bus:  # now it stalls mid-motion
        time.sleep(0.2)
    for _ in range(20):
        robot.command([0.3, 0.3, 0.3])
        time.sleep(0.01)
    fault = robot.fault()
    assert fault is not None and "bus watchdog tripped while moving" in fault
    assert abs(bus.robot.omega[0]) < 0.05  # the servo stopped by itself
    robot.reset()
    assert robot.fault() is None and reg(bus, 1, ADDR.BUS_WATCHDOG, 1) == 5
