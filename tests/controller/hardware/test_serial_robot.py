"""SerialRobot against the firmware emulator through a pty (the real ``serial.Serial``
path) and a TCP socket: handshake, motion, watchdog, stop, firmware restarts, link loss,
garbage on the line, and the firmware's refusal of what it must refuse.

Timing numbers (watchdog trip, stop, link-loss detection) are printed; run with ``-s``.
"""

from __future__ import annotations

import itertools
import math
import os
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import serial

from csm_console.controller.hardware.protocol import (
    PROTOCOL_VERSION,
    Enable,
    FaultCode,
    FrameDecoder,
    Hello,
    HelloAck,
    MsgType,
    Nack,
    NackReason,
    StatusFlags,
    Telemetry,
    VelocityCommand,
    encode,
    frame_payload,
)
from csm_console.controller.hardware.serial_robot import (
    CommandRejectedError,
    SerialRobot,
)
from csm_console.controller.sim.firmware import FirmwareConfig, FirmwareEmulator, default_emulator
from csm_console.controller.sim.firmware_servers import PtyServer, serve_pty, serve_tcp
from csm_console.controller.sim.links import open_pty
from tests.controller.hardware.conftest import wait_for
from tests.controller.hardware.serial_host import RawHost, collect, drive

PERIOD = 1.0 / FirmwareConfig().telemetry_hz
SLACK = 0.025  # scheduling jitter allowed on a loaded 2-core machine, s


@pytest.fixture
def server() -> Iterator[PtyServer]:
    srv = serve_pty(default_emulator)
    yield srv
    srv.close()


@pytest.fixture
def robot(server: PtyServer) -> Iterator[SerialRobot]:
    r = SerialRobot(server.slave_path)
    r.connect()
    yield r
    r.close()


# --- handshake -----------------------------------------------------------------------


def test_handshake_and_telemetry_rate(server: PtyServer) -> None:
    r = SerialRobot(server.slave_path)
    try:
        ack = r.connect()
        assert ack.protocol_version == PROTOCOL_VERSION
        assert ack.joint_count == 3
        assert ack.firmware_version == FirmwareConfig().firmware_version
        st = r.status()
        assert st["connected"] and not st["enabled"]
        assert st["firmware_version"] == ack.firmware_version
        samples = collect(r, 0.3)
        assert 0.3 / PERIOD * 0.5 < len(samples) < 0.3 / PERIOD * 1.3
        assert all(not s.enabled for s in samples)
        dt = np.diff([s.telemetry.device_time_us for s in samples]) * 1e-6
        assert abs(float(np.median(dt)) - PERIOD) < 0.001
    finally:
        r.close()


def test_connect_without_firmware_fails_clearly() -> None:
    master, path = open_pty()  # nobody answers on the master side
    try:
        r = SerialRobot(path, handshake_timeout_s=0.2)
        t0 = time.monotonic()
        with pytest.raises(TimeoutError, match="HELLO_ACK"):
            r.connect()
        assert time.monotonic() - t0 < 1.0
    finally:
        os.close(master)
    with pytest.raises(serial.SerialException):
        SerialRobot("/dev/does-not-exist").connect()


def test_command_validation_never_sends(robot: SerialRobot) -> None:
    for bad in ([math.nan, 0, 0], [0, math.inf, 0], [0, 0], [[0, 0, 0]]):
        with pytest.raises(ValueError):
            robot.command(bad)
    assert robot.status()["commands_sent"] == 0


# --- motion --------------------------------------------------------------------------


def test_nothing_moves_before_enable(server: PtyServer, robot: SerialRobot) -> None:
    first = robot.wait_telemetry(timeout=0.1)
    assert first is not None
    drive(robot, (1.0, -1.0, 0.5), 0.15)
    last = robot.wait_telemetry(timeout=0.1)
    assert last is not None and not last.enabled
    assert np.array_equal(last.encoders, first.encoders)
    assert np.all(last.velocities == 0.0)
    sent = robot.status()["commands_sent"]
    assert sent >= 5
    assert wait_for(lambda: robot.status()["commands_rejected"] == sent, 0.5) is not None
    assert robot.last_nack is not None and robot.last_nack.reason == NackReason.NOT_ENABLED
    assert server.emulator.status()["accepted_commands"] == 0


def test_command_shows_up_in_telemetry(robot: SerialRobot) -> None:
    robot.enable()
    assert wait_for(lambda: robot.enabled, 0.1) is not None
    e0 = robot.latest_telemetry().encoders  # type: ignore[union-attr]
    drive(robot, (0.5, -0.5, 0.0), 0.25)
    s = robot.wait_telemetry(timeout=0.1)
    assert s is not None and s.enabled
    moved = s.encoders - e0
    assert moved[0] > 0.05 and moved[1] < -0.05 and abs(moved[2]) < 1e-3
    np.testing.assert_allclose(s.velocities, [0.5, -0.5, 0.0], atol=0.05)
    assert s.flags & StatusFlags.MOVING
    assert s.telemetry.last_command_seq != 0
    st = robot.status()
    assert st["commands_sent"] >= 5 and st["commands_rejected"] == 0
    assert st["crc_errors"] == st["framing_errors"] == st["dropped_frames"] == 0


def test_watchdog_stops_within_its_timeout_and_the_deceleration_time(
    server: PtyServer, robot: SerialRobot
) -> None:
    fw = server.emulator
    dyn = fw.robot.dynamics
    v0 = 2.0  # above a·τ, so that the stop has an acceleration-limited phase
    robot.enable()
    t_last = drive(robot, (v0, v0, v0), 0.3)
    samples = collect(robot, 0.5)
    trip = next(s for s in samples if s.flags & StatusFlags.WATCHDOG_TRIPPED)
    t_trip_host = trip.host_time_s - t_last
    # firmware side: from the arrival of the last command to the trip
    (t_fw_trip, code) = fw.trips[-1]
    t_fw_cmd = fw._t_command  # the firmware's own record
    t_trip_fw = t_fw_trip - t_fw_cmd
    # joint speed just before the trip, and the stop that follows
    before = [s for s in samples if s.telemetry.device_time_us < trip.telemetry.device_time_us]
    v_trip = float(np.max(np.abs(before[-1].velocities))) if before else v0
    eps = fw.config.standstill_rad_s
    stopped = next(s for s in samples if np.max(np.abs(s.velocities)) < eps)
    t_stop = (stopped.telemetry.device_time_us - trip.telemetry.device_time_us) * 1e-6
    # lag τ with the acceleration cap a: accel-limited down to a·τ, then exponential
    a, tau = dyn.max_accel, dyn.tau_s
    t_bound = max(0.0, v_trip - a * tau) / a + tau * math.log(min(v_trip, a * tau) / eps)
    # deceleration never beyond the limit
    after = [s for s in samples if s.telemetry.device_time_us >= trip.telemetry.device_time_us]
    dv = np.diff([s.velocities for s in after], axis=0)
    dt = np.diff([s.telemetry.device_time_us for s in after]) * 1e-6
    decel = float(np.max(np.abs(dv) / dt[:, None]))
    print(
        f"\nwatchdog: trip {t_trip_fw * 1e3:.1f} ms after the last command (firmware clock), "
        f"flag seen by the host {t_trip_host * 1e3:.1f} ms after the last send; "
        f"stop from {v_trip:.2f} rad/s to < {eps} rad/s in {t_stop * 1e3:.0f} ms "
        f"(model bound {t_bound * 1e3:.0f} ms, pure max_accel {v_trip / a * 1e3:.0f} ms); "
        f"peak deceleration {decel:.1f} rad/s² (limit {a})"
    )
    assert code is FaultCode.WATCHDOG
    assert 0.100 <= t_trip_fw <= 0.100 + 2 * fw.config.tick_s + SLACK
    assert t_trip_host <= 0.100 + PERIOD + SLACK
    assert not trip.enabled and trip.telemetry.fault_code == FaultCode.WATCHDOG
    assert t_stop <= t_bound + 2 * PERIOD
    assert decel <= a * 1.05
    # latched: commands are refused until ENABLE
    e0 = robot.latest_telemetry().encoders  # type: ignore[union-attr]
    drive(robot, (v0, v0, v0), 0.1)
    assert np.allclose(robot.wait_telemetry(timeout=0.1).encoders, e0, atol=1e-3)  # type: ignore[union-attr]
    assert robot.status()["fault_code"] == FaultCode.WATCHDOG


def test_stop_decelerates_disables_and_latches(server: PtyServer, robot: SerialRobot) -> None:
    robot.enable()
    drive(robot, (1.0, 0.0, -1.0), 0.15)
    robot.stop()
    s = robot.wait_telemetry(timeout=0.1)
    assert s is not None and not s.enabled
    assert s.telemetry.fault_code == FaultCode.STOP_REQUESTED
    with pytest.raises(CommandRejectedError, match="decelerating"):
        robot.enable()  # still moving: reset must not happen mid-stop
    assert wait_for(lambda: not (robot.latest_telemetry().flags & StatusFlags.MOVING), 0.5)  # type: ignore[union-attr]
    robot.command((1.0, 0.0, 0.0))
    time.sleep(0.05)
    assert not robot.enabled and server.emulator.applied_command == (0.0, 0.0, 0.0)
    robot.enable()
    assert wait_for(lambda: robot.enabled, 0.1) is not None
    assert robot.status()["fault"] is None
    robot.disable()
    assert wait_for(lambda: not robot.enabled, 0.1) is not None


def test_heartbeats_keep_it_enabled_but_hold_still(robot: SerialRobot) -> None:
    robot.enable()
    drive(robot, (0.5, 0.5, 0.5), 0.1)
    t_end = time.monotonic() + 0.4
    while time.monotonic() < t_end:
        assert robot.heartbeat()
        time.sleep(0.02)
    s = robot.wait_telemetry(timeout=0.1)
    assert s is not None and s.enabled  # no watchdog trip
    assert not s.flags & StatusFlags.WATCHDOG_TRIPPED
    assert np.max(np.abs(s.velocities)) < 0.02  # the command expired after 100 ms


def test_the_bridge_spans_a_late_loop_but_not_a_dead_one(server: PtyServer) -> None:
    """watchdog_bridge_s: a loop 0.3 s late (a loaded host) keeps the drives enabled,
    the robot holding still once its command expired; a loop silent for good lets the
    watchdog trip about bridge + watchdog after its last command."""
    bridge = 0.4
    robot = SerialRobot(server.slave_path, watchdog_bridge_s=bridge)
    robot.connect()
    try:
        robot.enable()
        drive(robot, (0.5, 0.5, 0.5), 0.1)
        time.sleep(0.3)  # three watchdogs without a command of the loop's
        s = robot.wait_telemetry(timeout=0.1)
        assert s is not None and s.enabled and not s.flags & StatusFlags.WATCHDOG_TRIPPED
        assert np.max(np.abs(s.velocities)) < 0.02  # the command expired after 100 ms
        assert robot.status()["bridge_heartbeats"] >= 4
        t_last = drive(robot, (0.5, 0.5, 0.5), 0.1)
        s = wait_for(lambda: not robot.enabled, bridge + 0.5)
        assert s is not None, "the watchdog did not trip after the bridge"
        t_trip = server.emulator.trips[-1][0] - server.emulator._t_command
        assert server.emulator.trips[-1][1] is FaultCode.WATCHDOG
        assert time.monotonic() - t_last >= bridge
        assert bridge <= t_trip <= bridge + 0.1 + 0.1 + SLACK, t_trip
    finally:
        robot.close()


def test_a_bridge_must_be_a_finite_time() -> None:
    for bad in (-0.1, math.nan):
        with pytest.raises(ValueError, match="watchdog_bridge_s"):
            SerialRobot("loop://", watchdog_bridge_s=bad)


# --- restarts, reconnection, link loss -----------------------------------------------


def _assert_stays_still(robot: SerialRobot, fw: FirmwareEmulator) -> None:
    """Commands before ENABLE produce no motion (once the coast after the stop is over:
    below the standstill speed the residual creep is < ε·τ = 0.4 mrad)."""
    assert wait_for(lambda: not (robot.latest_telemetry().flags & StatusFlags.MOVING), 0.5)  # type: ignore[union-attr]
    assert robot.wait_telemetry(timeout=0.1) is not None
    e0 = robot.wait_telemetry(timeout=0.1).encoders  # type: ignore[union-attr]
    drive(robot, (1.0, 1.0, 1.0), 0.15)
    s = robot.wait_telemetry(timeout=0.1)
    assert s is not None and not s.enabled
    np.testing.assert_allclose(s.encoders, e0, atol=1e-3)
    assert fw.applied_command == (0.0, 0.0, 0.0)


def test_firmware_restart_with_downtime_reconnects_disabled(
    server: PtyServer, robot: SerialRobot
) -> None:
    fw = server.emulator
    robot.enable()
    drive(robot, (0.5, 0.5, 0.5), 0.1)
    fw.restart(downtime_s=0.3)
    t_down = wait_for(lambda: not robot.connected, 0.3)
    assert t_down is not None and t_down <= 0.1 + SLACK + PERIOD
    assert "link down" in (robot.status()["fault"] or "")
    assert wait_for(lambda: robot.connected, 1.5) is not None
    st = robot.status()
    print(f"\nrestart: link down after {t_down * 1e3:.0f} ms; reconnects={st['reconnects']}")
    assert st["reconnects"] == 1 and not robot.enabled
    assert robot.wait_telemetry(timeout=0.1) is not None
    assert robot.status()["fault_code"] == FaultCode.RESET
    _assert_stays_still(robot, fw)
    robot.enable()
    drive(robot, (0.5, 0.0, 0.0), 0.1)
    s = robot.wait_telemetry(timeout=0.1)
    assert s is not None and s.velocities[0] > 0.2


def test_firmware_restart_without_downtime_rehandshakes(
    server: PtyServer, robot: SerialRobot
) -> None:
    fw = server.emulator
    robot.enable()
    fw.restart()
    assert wait_for(lambda: robot.status()["firmware_resets"] == 1, 0.2) is not None
    assert wait_for(lambda: robot.connected, 0.5) is not None
    assert robot.status()["reconnects"] == 1
    assert not fw.enabled and not robot.enabled
    _assert_stays_still(robot, fw)


def test_new_emulator_on_the_same_tcp_port() -> None:
    first = default_emulator()
    srv = serve_tcp(0, lambda: first)
    port = srv.port
    r = SerialRobot(srv.url, reconnect_interval_s=0.05)
    try:
        r.connect()
        r.enable()
        drive(r, (0.5, 0.5, 0.5), 0.1)
        srv.close()  # the firmware goes away altogether
        t_down = wait_for(lambda: not r.connected, 0.5)
        assert t_down is not None and t_down <= 0.1 + SLACK
        # a new firmware on the same port, driving the same (still moving) robot
        second = FirmwareEmulator(first.robot)
        srv = serve_tcp(port, lambda: second)
        assert wait_for(lambda: r.connected, 1.5) is not None
        assert r.status()["reconnects"] == 1 and not r.enabled
        _assert_stays_still(r, second)
        r.enable()
        assert wait_for(lambda: r.enabled, 0.1) is not None
    finally:
        r.close()
        srv.close()


def test_tcp_client_drop_is_survived() -> None:
    srv = serve_tcp(0)
    r = SerialRobot(srv.url, reconnect_interval_s=0.05)
    try:
        r.connect()
        srv.drop_client()
        assert wait_for(lambda: not r.connected, 0.3) is not None
        assert wait_for(lambda: r.connected, 1.0) is not None
        assert srv.clients == 2
    finally:
        r.close()
        srv.close()


@pytest.mark.parametrize("how", ["close", "silence"])
def test_link_loss_is_reported_within_the_link_timeout(how: str) -> None:
    srv = serve_pty(default_emulator)
    r = SerialRobot(srv.slave_path)
    try:
        r.connect()
        assert r.wait_telemetry(timeout=0.1) is not None
        if how == "close":
            srv.close()  # master closed: the pty vanishes
        else:
            srv.emulator.stop()  # firmware hangs: the port stays open, telemetry stops
        t_down = wait_for(lambda: not r.status()["connected"], 0.5, step=0.001)
        st = r.status()
        print(f"\nlink loss ({how}): reported after {(t_down or math.nan) * 1e3:.0f} ms")
        assert t_down is not None and t_down <= r.link_timeout_s + SLACK
        assert st["fault"] and st["last_link_fault"]
        assert not st["enabled"] and not r.command((0.0, 0.0, 0.0))
        assert r.status()["commands_dropped"] == 1
    finally:
        r.close()
        srv.close()


# --- garbage and hostile input -----------------------------------------------------------


def test_driver_survives_garbage_on_the_line() -> None:
    """Random bytes injected into the firmware → host stream (between and inside
    telemetry frames): errors are counted, no corrupt telemetry is accepted, the link
    stays up."""
    master, path = open_pty()
    fw = default_emulator()
    fw.attach(master)
    fw.start()
    r = SerialRobot(path)
    rng = np.random.default_rng(1)
    stop = threading.Event()

    def inject() -> None:
        while not stop.wait(0.02):
            junk = rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
            try:
                os.write(master, junk)
            except OSError:
                pass

    try:
        r.connect()
        e0 = r.wait_telemetry(timeout=0.1).encoders  # type: ignore[union-attr]
        injector = threading.Thread(target=inject)
        injector.start()
        samples = collect(r, 0.4)
        stop.set()
        injector.join()
        st = r.status()
        print(
            f"\ngarbage: {st['crc_errors']} CRC + {st['framing_errors']} framing errors, "
            f"{len(samples)} telemetry accepted, {st['dropped_frames']} dropped"
        )
        assert st["connected"] and st["crc_errors"] + st["framing_errors"] > 5
        assert len(samples) > 20
        for s in samples:  # the robot stands still: every accepted frame says so
            assert np.array_equal(s.encoders, e0) and np.all(s.velocities == 0.0)
            assert s.telemetry.flags == StatusFlags.CAN_HOME and s.telemetry.fault_code == 0
        t_us = [s.telemetry.device_time_us for s in samples]
        assert all(b > a for a, b in itertools.pairwise(t_us))
    finally:
        stop.set()
        r.close()
        fw.close()


def test_firmware_refuses_a_non_finite_command_and_faults(server: PtyServer) -> None:
    fw = server.emulator
    host = RawHost(server.slave_path)
    try:
        host.send(lambda s: Hello(seq=s))
        host.receive(HelloAck)
        host.send(lambda s: Enable(seq=s))
        assert wait_for(lambda: fw.enabled, 0.2) is not None
        seq = host.seq
        host.seq += 1
        payload = struct.pack("<BHI3f", MsgType.VELOCITY_COMMAND, seq, 0, 1.0, math.nan, 1.0)
        host.port.write(frame_payload(payload))
        nack = host.receive(Nack)
        assert isinstance(nack, Nack) and nack.acked_seq == seq
        assert nack.reason == NackReason.NON_FINITE
        t = host.receive(Telemetry, pred=lambda m: isinstance(m, Telemetry) and m.fault_code != 0)
        assert isinstance(t, Telemetry)
        assert t.fault_code == FaultCode.NON_FINITE_COMMAND and not t.flags & StatusFlags.ENABLED
        assert fw.applied_command == (0.0, 0.0, 0.0)
        assert np.all(fw.robot.omega == 0.0)
    finally:
        host.close()


def test_firmware_survives_garbage_and_refuses_stale_commands(server: PtyServer) -> None:
    fw = server.emulator
    host = RawHost(server.slave_path)
    rng = np.random.default_rng(2)
    try:
        host.port.write(rng.integers(0, 256, 500, dtype=np.uint8).tobytes() + b"\x00")
        host.send(lambda s: Hello(seq=s))
        host.receive(HelloAck)
        host.send(lambda s: Enable(seq=s))
        assert wait_for(lambda: fw.enabled, 0.2) is not None
        now_us = int(time.monotonic() * 1e6)
        host.send(lambda s: VelocityCommand(now_us & 0xFFFFFFFF, (0.1, 0.0, 0.0), seq=s))
        # 200 ms older than the first: refused as stale
        stale = host.send(
            lambda s: VelocityCommand((now_us - 200_000) & 0xFFFFFFFF, (0.2, 0.0, 0.0), seq=s)
        )
        nack = host.receive(Nack)
        assert isinstance(nack, Nack) and nack.acked_seq == stale
        assert nack.reason == NackReason.LATE_COMMAND
        assert fw.applied_command == (pytest.approx(0.1), 0.0, 0.0)
        st = fw.status()
        assert st["late_commands"] == 1
        assert st["rx_crc_errors"] + st["rx_framing_errors"] >= 1
    finally:
        host.close()


def test_joint_limit_trips_and_refuses_driving_further(server: PtyServer) -> None:
    fw = server.emulator
    lo, hi = fw.robot.dynamics.joint_limits
    margin = fw.config.limit_margin_rad
    r = SerialRobot(server.slave_path)
    try:
        r.connect()
        r.enable()
        # joint 0 from about −0.15 rad towards its upper limit at 3 rad/s
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end and r.enabled:
            r.command((3.0, 0.0, 0.0))
            time.sleep(0.01)
        assert wait_for(lambda: not (r.latest_telemetry().flags & StatusFlags.MOVING), 0.5)  # type: ignore[union-attr]
        s = r.latest_telemetry()
        assert s is not None and s.flags & StatusFlags.LIMIT_HIT
        assert s.telemetry.fault_code == FaultCode.JOINT_LIMIT
        theta = float(fw.robot.theta[0])
        print(f"\njoint limit: joint 0 stopped at {theta:.3f} rad (limit {hi}, margin {margin})")
        assert theta < hi and theta > hi - 3 * margin
        r.enable()
        rejected = r.status()["commands_rejected"]
        r.command((0.5, 0.0, 0.0))  # further into the limit: refused if inside the margin
        if theta >= hi - margin:
            assert wait_for(lambda: r.status()["commands_rejected"] > rejected, 0.2) is not None
        r.command((-0.5, 0.0, 0.0))  # away from it: accepted
        assert wait_for(lambda: fw.applied_command[0] == pytest.approx(-0.5), 0.2) is not None
        assert lo < theta
    finally:
        r.close()


# --- accounting of the telemetry stream ----------------------------------------------


def test_dropped_and_out_of_order_telemetry_are_counted() -> None:
    """A scripted firmware: HELLO_ACK, then telemetry with a gap of 3 and one stale
    frame."""
    master, path = open_pty()
    os.set_blocking(master, False)
    r = SerialRobot(path)
    done = threading.Event()

    def telemetry(seq: int) -> bytes:
        return encode(Telemetry(seq * 4000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0, 0, 0, seq=seq))

    def firmware() -> None:
        decoder = FrameDecoder()
        while not done.is_set():
            try:
                data = os.read(master, 4096)
            except OSError:
                time.sleep(0.002)
                continue
            if any(isinstance(m, Hello) for m in decoder.feed(data)):
                break
        script = [0, 1, 2, 6, 7, 5, 8, 9] + list(range(10, 60))
        os.write(master, encode(HelloAck(PROTOCOL_VERSION, 3, 250, 100, "script", seq=0xFFFF)))
        for seq in script:
            os.write(master, telemetry(seq))
            time.sleep(PERIOD)

    fake = threading.Thread(target=firmware)
    fake.start()
    try:
        r.connect()
        fake.join(timeout=2)
        time.sleep(0.02)
        st = r.status()
        assert st["dropped_frames"] == 3  # 3, 4, 5 missing when 6 arrives
        assert st["late_frames"] >= 1  # 5 after 7
        assert r.latest_telemetry().telemetry.seq == 59  # type: ignore[union-attr]
    finally:
        done.set()
        fake.join(timeout=2)
        r.close()
        os.close(master)


# --- the command line ----------------------------------------------------------------


def test_emulate_firmware_command_line() -> None:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from csm_console.tools.cli import main; "
            "sys.exit(main(['emulate-firmware', '--pty', '--seed', '3']))",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/")
        r = SerialRobot(path, handshake_timeout_s=1.0)
        try:
            assert r.connect().joint_count == 3
        finally:
            r.close()
        proc.terminate()
        assert proc.wait(timeout=5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
