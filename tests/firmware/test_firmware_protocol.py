"""The C firmware (firmware/, ATmega2560) in the simavr harness, driven by the project's
real host driver (SerialRobot) over the harness's pty: the protocol checks the Python
emulator's tests make (tests/controller/hardware/test_serial_robot.py) — handshake and
telemetry rate, nothing moves before ENABLE, a velocity command in the telemetry, the
watchdog's stop, STOP's latch and re-enable, heartbeats, non-finite and stale commands,
the joint limit — plus what only the firmware has: the step output decoded by the
harness agrees with the telemetry's step count, and homing finds the true angle.

Built with ``make -C firmware all harness pty`` (tests/firmware/conftest.py). Without
avr-gcc or simavr the module is skipped, except under CI=true, where it fails (.ci/run
installs them).

Differences from the emulator that these tests allow for, each explained where it
appears: the firmware ramps at 30 rad/s² (the emulator's robot lags with τ = 40 ms on
top), so its stops are shorter; and opening the pty can cut one telemetry frame in half
(the harness's UART writes whether or not the host is listening, as a real board does).
"""

from __future__ import annotations

import itertools
import math
import signal
import struct
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from csm_console.controller.hardware.protocol import (
    PROTOCOL_VERSION,
    Ack,
    Disable,
    Enable,
    FaultCode,
    Heartbeat,
    Hello,
    HelloAck,
    Message,
    MsgType,
    Nack,
    NackReason,
    StatusFlags,
    Stop,
    Telemetry,
    VelocityCommand,
    frame_payload,
)
from csm_console.controller.hardware.serial_robot import (
    CommandRejectedError,
    SerialRobot,
    TelemetrySample,
)
from csm_console.controller.sim.firmware import default_emulator
from csm_console.controller.sim.firmware_servers import serve_pty
from tests.controller.hardware.conftest import wait_for
from tests.controller.hardware.serial_host import RawHost, collect, drive

FIRMWARE = Path(__file__).resolve().parents[2] / "firmware"
ELF = FIRMWARE / "build" / "csm-firmware.elf"
HARNESS = FIRMWARE / "build" / "simavr-harness"
NATIVE = FIRMWARE / "build" / "fw-pty"  # the same core on the host HAL, no simavr

PERIOD = 0.004  # telemetry period, s (250 Hz)
SLACK = 0.025  # scheduling jitter allowed on a loaded 2-core machine, s
MAX_ACCEL = 30.0  # the firmware's ramp, rad/s² (firmware/core/fw_config.h)
STEPS_PER_RAD = 200 * 16 * 5 / (2 * math.pi)  # fw_config.h: one step is 0.39 mrad
SOFT_HI = 1.75 - 0.10  # upper soft limit, rad
ENDSTOP = 1.70  # endstop angle, rad
BACKOFF = 1.55  # where homing leaves the joints, rad
FIRMWARE_VERSION = "csm-avr 0.1.0"


@dataclass
class HarnessReport:
    """What the harness printed on stderr when it stopped."""

    text: str

    def angles(self) -> list[float]:
        """Each joint's angle decoded from the step/dir pins, rad."""
        out = []
        for line in self.text.splitlines():
            if line.startswith("harness: joint "):
                out.append(float(line.split("angle ")[1].split(" rad")[0]))
        return out

    def timing_us(self, name: str) -> dict[str, float]:
        """A timing line's median, 99 %, 99.9 % and worst, µs."""
        line = next(x for x in self.text.splitlines() if x.startswith(f"harness: {name}"))
        out = {}
        for key, label in (("median", "median "), ("p99", "99% "), ("p999", "99.9% ")):
            out[key] = float(line.split(label)[1].split(" us")[0])
        out["worst"] = float(line.split("worst ")[1].split(" us")[0])
        out["count"] = float(line.split(": ")[2].split(" times")[0])
        return out

    def worst_lag_ms(self) -> float:
        line = next(x for x in self.text.splitlines() if "worst lag" in x)
        return float(line.rsplit(": ", 1)[1].split(" ms")[0])

    def steps_while_disabled(self) -> list[int]:
        return [
            int(line.split(", ")[-1].split(" while")[0])
            for line in self.text.splitlines()
            if line.startswith("harness: joint ")
        ]


class Harness:
    """``simavr-harness ELF --link PATH [args]`` as a child process."""

    def __init__(self, link: Path, *args: str) -> None:
        self.link = link
        self.proc = subprocess.Popen(
            [str(HARNESS), str(ELF), "--link", str(link), *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stdout is not None
        self.pty = ""
        for line in self.proc.stdout:  # simavr's own lines first, then ours
            if line.startswith("pty: "):
                self.pty = line[5:].strip()
            if line.startswith("link: "):
                break
        if not self.pty:
            raise AssertionError(f"the harness printed no pty: {self.stop().text}")

    def stop(self, sig: int = signal.SIGTERM) -> HarnessReport:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        _, err = self.proc.communicate(timeout=10)
        return HarnessReport(err)


@pytest.fixture
def harness(tmp_path: Path) -> Iterator[Harness]:
    h = Harness(tmp_path / "firmware")
    yield h
    h.stop()


@pytest.fixture
def robot(harness: Harness) -> Iterator[SerialRobot]:
    r = SerialRobot(str(harness.link))
    r.connect()
    yield r
    r.close()


def latest(robot: SerialRobot) -> TelemetrySample:
    s = robot.wait_telemetry(timeout=0.1)
    assert s is not None, robot.status()
    return s


def standing(robot: SerialRobot) -> bool:
    s = robot.latest_telemetry()
    return s is not None and not s.flags & StatusFlags.MOVING


# --- handshake ---------------------------------------------------------------------------


def test_handshake_and_telemetry_rate(harness: Harness) -> None:
    r = SerialRobot(str(harness.link))
    try:
        t0 = time.monotonic()
        ack = r.connect()
        print(f"\nhandshake with the firmware in simavr: {(time.monotonic() - t0) * 1e3:.1f} ms")
        assert ack.protocol_version == PROTOCOL_VERSION
        assert ack.joint_count == 3 and ack.telemetry_hz == 250 and ack.watchdog_ms == 100
        assert ack.firmware_version == FIRMWARE_VERSION
        st = r.status()
        assert st["connected"] and not st["enabled"]
        n0 = r.status()["telemetry_received"]
        samples = collect(r, 1.0)  # the newest at each wake-up: not every one
        received = r.status()["telemetry_received"] - n0
        # on the wall clock as loose as the emulator's test (a loaded machine slows the
        # simulation); on the device's clock exactly 250 Hz: one frame per 4 ms slot
        assert 1.0 / PERIOD * 0.5 < received < 1.0 / PERIOD * 1.3
        first, last = samples[0].telemetry, samples[-1].telemetry
        frames = (last.seq - first.seq) & 0xFFFF  # nothing but telemetry was sent
        span_us = last.device_time_us - first.device_time_us
        # on the device's 4 ms grid, within a stamp's jitter; a slot is skipped only where
        # the host stalled the simulated UART (a loaded machine): at most one in a hundred
        slots = round(span_us / (PERIOD * 1e6))
        assert abs(span_us - slots * PERIOD * 1e6) <= 500
        assert 0 <= slots - frames <= max(1, slots // 100), (slots, frames)
        assert all(not s.enabled and s.telemetry.fault_code == 0 for s in samples)
        # device period between frames the firmware sent one after the other (the reader
        # may hand over only the newest of two frames that arrived together)
        pairs = [
            (a, b)
            for a, b in itertools.pairwise(samples)
            if b.telemetry.seq == (a.telemetry.seq + 1) & 0xFFFF
        ]
        dt = np.array(
            [(b.telemetry.device_time_us - a.telemetry.device_time_us) * 1e-6 for a, b in pairs]
        )
        assert len(dt) > 20
        q = np.percentile(dt, [0, 1, 50, 99, 100]) * 1e3
        print(
            f"telemetry: {received} in 1 s; device period over {len(dt)} pairs, ms: "
            f"min {q[0]:.3f}, 1% {q[1]:.3f}, median {q[2]:.3f}, 99% {q[3]:.3f}, max {q[4]:.3f}"
        )
        assert abs(float(np.median(dt)) - PERIOD) < 1e-4
        assert PERIOD - 0.0015 < float(dt.min()) and float(dt.max()) < PERIOD + 0.0015
        assert r.status()["dropped_frames"] == 0
    finally:
        r.close()


def test_command_validation_never_sends(robot: SerialRobot) -> None:
    for bad in ([math.nan, 0, 0], [0, math.inf, 0], [0, 0], [[0, 0, 0]]):
        with pytest.raises(ValueError):
            robot.command(bad)
    assert robot.status()["commands_sent"] == 0


# --- motion ------------------------------------------------------------------------------


def test_nothing_moves_before_enable(robot: SerialRobot) -> None:
    first = latest(robot)
    drive(robot, (1.0, -1.0, 0.5), 0.15)
    last = latest(robot)
    assert not last.enabled
    assert np.array_equal(last.encoders, first.encoders)
    assert np.all(last.velocities == 0.0)
    sent = robot.status()["commands_sent"]
    assert sent >= 5
    assert wait_for(lambda: robot.status()["commands_rejected"] == sent, 0.5) is not None
    assert robot.last_nack is not None and robot.last_nack.reason == NackReason.NOT_ENABLED
    assert wait_for(lambda: robot.status()["firmware_rejected_commands"] == sent, 0.5) is not None


def test_command_shows_up_in_telemetry_and_in_the_step_output(
    harness: Harness, robot: SerialRobot
) -> None:
    robot.enable()
    assert wait_for(lambda: robot.enabled, 0.1) is not None
    e0 = latest(robot).encoders
    drive(robot, (0.5, -0.5, 0.0), 0.25)
    s = latest(robot)
    assert s.enabled
    moved = s.encoders - e0
    assert moved[0] > 0.05 and moved[1] < -0.05 and abs(moved[2]) < 1e-3
    np.testing.assert_allclose(s.velocities, [0.5, -0.5, 0.0], atol=0.05)
    assert s.flags & StatusFlags.MOVING
    assert s.telemetry.last_command_seq != 0
    st = robot.status()
    assert st["commands_sent"] >= 5 and st["commands_rejected"] == 0
    # opening the pty may cut the frame in flight (the emulator waits for its client;
    # a board's UART, and the harness's, do not): at most that one
    assert st["crc_errors"] + st["framing_errors"] <= 1 and st["dropped_frames"] == 0
    # the command expires after 100 ms; then the step count and the pins agree
    assert wait_for(lambda: standing(robot), 0.5) is not None
    final = latest(robot).encoders
    robot.close()
    report = harness.stop()
    print(f"\nsteps: telemetry {final.tolist()} rad, decoded from the pins {report.angles()} rad")
    np.testing.assert_allclose(report.angles(), final, atol=0.5 / STEPS_PER_RAD)
    assert report.steps_while_disabled() == [0, 0, 0]


def test_watchdog_stops_within_its_timeout_and_the_deceleration_time(
    harness: Harness, robot: SerialRobot
) -> None:
    v0 = 2.0
    robot.enable()
    samples: list[TelemetrySample] = []
    recorder = threading.Thread(target=lambda: samples.extend(collect(robot, 0.9)))
    recorder.start()  # from before the last command: its echo must be seen
    t_last = drive(robot, (v0, v0, v0), 0.3)
    recorder.join()
    trip = next(s for s in samples if s.flags & StatusFlags.WATCHDOG_TRIPPED)
    t_trip_host = trip.host_time_s - t_last
    # firmware side: the trip came after the last sample seen without it, at most 100 ms
    # plus a tick (2 ms) after the first telemetry seen that echoes the last command
    # (seen: the reader may skip frames under load, so that echo may be a later one); on
    # the host's clock not before the watchdog's 100 ms from the last send, but for the
    # harness catching up after it fell behind the wall clock (it then runs flat out)
    last_seq = max(s.telemetry.last_command_seq for s in samples)
    echoed = next(s for s in samples if s.telemetry.last_command_seq == last_seq)
    before = [s for s in samples if s.telemetry.device_time_us < trip.telemetry.device_time_us]
    t_trip_fw = (trip.telemetry.device_time_us - echoed.telemetry.device_time_us) * 1e-6
    t_untripped_fw = (before[-1].telemetry.device_time_us - echoed.telemetry.device_time_us) * 1e-6
    v_trip = float(np.max(np.abs(before[-1].velocities))) if before else v0
    eps = 0.01
    after = [s for s in samples if s.telemetry.device_time_us >= trip.telemetry.device_time_us]
    stopped = next(s for s in after if np.max(np.abs(s.velocities)) < eps)
    t_stop = (stopped.telemetry.device_time_us - trip.telemetry.device_time_us) * 1e-6
    # the velocities are the last control tick's, the time stamp is when the frame was
    # built: up to a tick (2 ms) apart, so a 4 ms slice may hold 6 ms of ramp; only frames
    # the firmware sent one after the other (the reader may skip some under load)
    pairs = [
        (a, b)
        for a, b in itertools.pairwise(after)
        if b.telemetry.seq == (a.telemetry.seq + 1) & 0xFFFF
    ]
    assert pairs
    decel = max(
        float(np.max(np.abs(b.velocities - a.velocities)))
        / ((b.telemetry.device_time_us - a.telemetry.device_time_us) * 1e-6 + 0.002)
        for a, b in pairs
    )
    print(
        f"\nwatchdog: trip between {t_untripped_fw * 1e3:.1f} and {t_trip_fw * 1e3:.1f} ms after "
        f"the echo of the last command (firmware clock), flag seen by the host "
        f"{t_trip_host * 1e3:.1f} ms after the last send; stop from {v_trip:.2f} rad/s to < "
        f"{eps} rad/s in {t_stop * 1e3:.0f} ms (ramp {v_trip / MAX_ACCEL * 1e3:.0f} ms); "
        f"peak deceleration ≤ {decel:.1f} rad/s² over {len(pairs)} consecutive frames"
    )
    assert trip.telemetry.fault_code == FaultCode.WATCHDOG and not trip.enabled
    assert t_trip_host >= 0.100 - SLACK and t_untripped_fw <= 0.100 + 0.002 + 0.0005
    assert t_stop <= v_trip / MAX_ACCEL + 2 * PERIOD
    assert decel <= MAX_ACCEL * 1.05
    e0 = latest(robot).encoders  # latched: commands are refused until ENABLE
    drive(robot, (v0, v0, v0), 0.1)
    np.testing.assert_allclose(latest(robot).encoders, e0, atol=1e-3)
    assert robot.status()["fault_code"] == FaultCode.WATCHDOG
    # on the host's clock the emulator's bound, plus however far the simulation fell
    # behind the wall clock on a loaded machine (then it is late, not the firmware)
    robot.close()
    lag = harness.stop().worst_lag_ms() * 1e-3
    print(f"harness: worst lag behind real time {lag * 1e3:.1f} ms")
    assert t_trip_host <= 0.100 + PERIOD + SLACK + lag


def test_stop_decelerates_disables_and_latches(robot: SerialRobot) -> None:
    robot.enable()
    drive(robot, (2.0, 0.0, -2.0), 0.15)  # the emulator's test: 1 rad/s, whose stop
    robot.stop()  # takes 184 ms there; the firmware's ramp takes 33 ms, 67 from 2 rad/s
    s = latest(robot)
    assert not s.enabled and s.telemetry.fault_code == FaultCode.STOP_REQUESTED
    assert s.flags & StatusFlags.STOPPING
    with pytest.raises(CommandRejectedError, match="decelerating"):
        robot.enable()  # still moving: a reset never happens mid-stop
    assert wait_for(lambda: standing(robot), 0.5) is not None
    e0 = latest(robot).encoders
    robot.command((1.0, 0.0, 0.0))
    time.sleep(0.05)
    s = latest(robot)
    assert not robot.enabled and np.all(s.velocities == 0.0)
    np.testing.assert_array_equal(s.encoders, e0)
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
    s = latest(robot)
    assert s.enabled and not s.flags & StatusFlags.WATCHDOG_TRIPPED
    assert np.max(np.abs(s.velocities)) < 0.02  # the command expired after 100 ms


def test_firmware_restarted_at_the_same_link_reconnects_disabled(
    tmp_path: Path, harness: Harness, robot: SerialRobot
) -> None:
    robot.enable()
    drive(robot, (0.5, 0.5, 0.5), 0.1)
    harness.stop(signal.SIGKILL)  # the board loses power
    assert wait_for(lambda: not robot.connected, 0.1 + SLACK + PERIOD) is not None
    second = Harness(harness.link)  # powered on again: a new pty at the same link
    try:
        took = wait_for(lambda: robot.connected, 2.0)
        assert took is not None, robot.status()
        print(f"\nreconnected {took * 1e3:.0f} ms after the harness printed its pty")
        st = robot.status()
        assert st["reconnects"] == 1 and not robot.enabled
        e0 = latest(robot).encoders
        drive(robot, (1.0, 1.0, 1.0), 0.15)
        s = latest(robot)
        assert not s.enabled and np.array_equal(s.encoders, e0)
        robot.enable()
        drive(robot, (0.5, 0.0, 0.0), 0.1)
        assert latest(robot).velocities[0] > 0.2
    finally:
        robot.close()
        second.stop()


# --- refusals: a bare client without SerialRobot's safety ------------------------------


def test_firmware_refuses_a_non_finite_command_and_faults(harness: Harness) -> None:
    host = RawHost(str(harness.link))
    try:
        host.send(lambda s: Hello(seq=s))
        host.receive(HelloAck)
        host.send(lambda s: Enable(seq=s))
        host.telemetry(lambda t: bool(t.flags & StatusFlags.ENABLED))
        seq = host.seq
        host.seq += 1
        payload = struct.pack("<BHI3f", MsgType.VELOCITY_COMMAND, seq, 0, 1.0, math.nan, 1.0)
        host.port.write(frame_payload(payload))
        nack = host.receive(Nack)
        assert isinstance(nack, Nack) and nack.acked_seq == seq
        assert nack.reason == NackReason.NON_FINITE
        t = host.telemetry(lambda m: m.fault_code != 0)
        assert t.fault_code == FaultCode.NON_FINITE_COMMAND and not t.flags & StatusFlags.ENABLED
        assert t.velocities == (0.0, 0.0, 0.0) and t.rejected_commands == 1
    finally:
        host.close()


def test_firmware_survives_garbage_and_refuses_stale_commands(harness: Harness) -> None:
    host = RawHost(str(harness.link))
    rng = np.random.default_rng(2)
    try:
        host.port.write(rng.integers(0, 256, 500, dtype=np.uint8).tobytes() + b"\x00")
        host.send(lambda s: Hello(seq=s))
        host.receive(HelloAck)
        host.send(lambda s: Enable(seq=s))
        host.telemetry(lambda t: bool(t.flags & StatusFlags.ENABLED))
        now_us = int(time.monotonic() * 1e6)
        first = host.send(lambda s: VelocityCommand(now_us & 0xFFFFFFFF, (0.1, 0.0, 0.0), seq=s))
        stale = host.send(  # 200 ms older than the first: refused as stale
            lambda s: VelocityCommand((now_us - 200_000) & 0xFFFFFFFF, (0.2, 0.0, 0.0), seq=s)
        )
        nack = host.receive(Nack)
        assert isinstance(nack, Nack) and nack.acked_seq == stale
        assert nack.reason == NackReason.LATE_COMMAND
        t = host.telemetry(lambda m: abs(m.velocities[0] - 0.1) < 1e-6)  # ramped up
        assert t.last_command_seq == first and t.velocities[0] == pytest.approx(0.1)
        assert t.late_commands == 1 and t.rx_errors >= 1
    finally:
        host.close()


def test_joint_limit_trips_and_refuses_driving_further(robot: SerialRobot) -> None:
    robot.enable()
    # joint 0 from 0 rad (power-on) towards its upper limit at 3 rad/s
    t_end = time.monotonic() + 1.5
    while time.monotonic() < t_end and robot.enabled:
        robot.command((3.0, 0.0, 0.0))
        time.sleep(0.01)
    assert wait_for(lambda: standing(robot), 0.5) is not None
    s = latest(robot)
    assert s.flags & StatusFlags.LIMIT_HIT and s.telemetry.fault_code == FaultCode.JOINT_LIMIT
    theta = float(s.encoders[0])
    print(f"\njoint limit: joint 0 stopped at {theta:.4f} rad (soft limit {SOFT_HI})")
    assert SOFT_HI - 0.2 < theta < ENDSTOP  # never reached the endstop, nor the hard stop
    robot.enable()
    rejected = robot.status()["commands_rejected"]
    robot.command((0.5, 0.0, 0.0))  # further in: refused if beyond the soft limit
    if theta >= SOFT_HI:
        assert wait_for(lambda: robot.status()["commands_rejected"] > rejected, 0.2) is not None
    robot.command((-0.5, 0.0, 0.0))  # away from it: accepted
    assert wait_for(lambda: latest(robot).velocities[0] < -0.4, 0.3) is not None


# --- homing ---------------------------------------------------------------------------


def test_homing_to_the_endstops_finds_the_true_angle(tmp_path: Path) -> None:
    """The joints power on at 1.2, 1.3 and 1.4 rad while the firmware assumes 0: the
    HOME button (held from 0.2 s to 6 s) seeks the endstops at 1.70 rad, re-zeroes, and
    backs off to 1.55 rad; the telemetry then reads the true angles."""
    true0 = (1.2, 1.3, 1.4)
    h = Harness(tmp_path / "firmware", "--offset", ",".join(map(str, true0)), "--home", "200:6000")
    r = SerialRobot(str(h.link))
    try:
        r.connect()
        assert np.allclose(latest(r).encoders, 0.0)
        homing = wait_for(lambda: bool(latest(r).flags & StatusFlags.MOVING), 1.0)
        assert homing is not None and not latest(r).enabled
        assert wait_for(lambda: standing(r) and latest(r).encoders[0] > 1.0, 5.0) is not None
        s = latest(r)
        assert s.telemetry.fault_code == 0 and not s.enabled
        np.testing.assert_allclose(s.encoders, BACKOFF, atol=0.002)
        r.close()
        report = h.stop()
        print(f"\nhoming: telemetry {s.encoders.tolist()} rad, true {report.angles()} rad")
        # one control tick (2 ms) at the homing speed (0.4 mrad) plus a step (0.4 mrad)
        np.testing.assert_allclose(report.angles(), s.encoders, atol=0.0004 + 1 / STEPS_PER_RAD)
        assert report.steps_while_disabled() == [0, 0, 0]
    finally:
        r.close()
        h.stop()


# --- timing on the MCU, from simavr's cycle counts ------------------------------------


def test_mcu_timing_with_all_three_joints_at_full_speed(
    harness: Harness, robot: SerialRobot
) -> None:
    """All three joints at the drive limit (3 rad/s: 7639 steps/s each), then 20 DISABLE /
    ENABLE pairs for the turnaround; the harness times the step interrupt and the main
    loop from their probe pins and the turnaround on the UART."""
    robot.enable()
    moving: list[TelemetrySample] = []
    recorder = threading.Thread(target=lambda: moving.extend(collect(robot, 0.3)))
    recorder.start()
    drive(robot, (3.0, 3.0, -3.0), 0.3)
    recorder.join()
    assert wait_for(lambda: standing(robot), 0.5) is not None
    # the telemetry period on the device's clock while all three step at full speed
    periods = np.array(
        [
            (b.telemetry.device_time_us - a.telemetry.device_time_us) * 1e-3
            for a, b in itertools.pairwise(moving)
            if b.telemetry.seq == (a.telemetry.seq + 1) & 0xFFFF
        ]
    )
    assert len(periods) > 10
    for _ in range(20):
        robot.disable()
        robot.enable()
    s = latest(robot)
    assert s.enabled and s.telemetry.fault_code == 0, s
    robot.close()
    report = harness.stop()
    isr = report.timing_us("step interrupt")
    loop = report.timing_us("main loop pass")
    turn = report.timing_us("turnaround")
    tick = report.timing_us("control tick")
    print(
        f"\nstep interrupt every 50 us: median {isr['median']:.0f} us, "
        f"worst {isr['worst']:.2f} us; control tick (every 2 ms): median {tick['median']:.0f} us, "
        f"worst {tick['worst']:.0f} us; main loop pass: 99.9% {loop['p999']:.0f} us, "
        f"worst {loop['worst']:.0f} us; turnaround ({turn['count']:.0f}): median "
        f"{turn['median']:.0f} us, worst {turn['worst']:.0f} us; worst lag behind real time "
        f"{report.worst_lag_ms():.1f} ms"
    )
    print(f"steps decoded {report.angles()} rad, telemetry {s.encoders.tolist()} rad")
    print(
        f"telemetry period while moving ({len(periods)} pairs): min {periods.min():.3f} ms, "
        f"max {periods.max():.3f} ms"
    )
    # every 4 ms slot has its frame (a lost slot would show 8 ms: the firmware resyncs),
    # built up to a main-loop pass late
    assert abs(float(periods.mean()) - 4.0) < 0.25 and periods.max() < 8.0
    np.testing.assert_allclose(report.angles(), s.encoders, atol=0.5 / STEPS_PER_RAD)
    assert isr["worst"] < 25.0  # half the 50 us period, probe to probe
    assert tick["worst"] < 1500.0  # of its 2 ms period, interrupts included
    # measured 1.6-2.7 ms (a tick, a telemetry frame and the commands that came in a burst);
    # the 256-byte receive ring holds 2.56 ms of bytes at the full line rate, the host
    # sends 23 bytes every 10 ms
    assert loop["worst"] < 4000.0
    # a reply waits behind the frame being sent and the job being run: measured 0.4-2.6 ms
    assert turn["count"] >= 40 and turn["worst"] < 4000.0


# --- the same core, natively ---------------------------------------------------------


def test_the_core_natively_on_a_pty(tmp_path: Path) -> None:
    """``build/fw-pty``: the core on the host HAL's simulated board and the host's clock,
    a quick partner for the driver without simavr."""
    link = tmp_path / "native"
    proc = subprocess.Popen(
        [str(NATIVE), "--link", str(link)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    r = SerialRobot(str(link))
    try:
        assert proc.stdout is not None and proc.stdout.readline().startswith("pty: ")
        assert proc.stdout.readline().strip() == f"link: {link}"
        assert r.connect().firmware_version == FIRMWARE_VERSION
        n0 = r.status()["telemetry_received"]
        time.sleep(0.5)
        assert 0.5 / PERIOD * 0.5 < r.status()["telemetry_received"] - n0 < 0.5 / PERIOD * 1.3
        r.enable()
        drive(r, (0.5, -0.5, 0.0), 0.25)
        s = latest(r)
        np.testing.assert_allclose(s.velocities, [0.5, -0.5, 0.0], atol=0.05)
        assert s.encoders[0] > 0.05 and s.encoders[1] < -0.05
        trip = wait_for(lambda: bool(latest(r).flags & StatusFlags.WATCHDOG_TRIPPED), 0.3)
        assert trip is not None and latest(r).telemetry.fault_code == FaultCode.WATCHDOG
    finally:
        r.close()
        proc.terminate()
        proc.wait(timeout=5)


# --- one recorded script, both device sides ----------------------------------------------

STATE_FLAGS = (
    StatusFlags.ENABLED
    | StatusFlags.WATCHDOG_TRIPPED
    | StatusFlags.LIMIT_HIT
    | StatusFlags.FAULT
    | StatusFlags.NO_SESSION
)
"""The flags whose sequence must agree. MOVING and STOPPING last as long as each side's
deceleration (a ramp on the firmware, a lagging servo on the emulator): left out."""


class ScriptRecorder(RawHost):
    """A RawHost that keeps every reply and every change of the telemetry's state."""

    def __init__(self, path: str) -> None:
        super().__init__(path)
        self.replies: list[tuple[str, int, int]] = []  # (kind, acked type, reason)
        self.states: list[tuple[int, int]] = []  # (flags & STATE_FLAGS, fault code)

    def pump(self, duration: float) -> None:
        """Read and record for ``duration`` s."""
        t_end = time.monotonic() + duration
        while time.monotonic() < t_end:
            for msg in self.decoder.feed(self.port.read(max(1, self.port.in_waiting))):
                self._record(msg)

    def _record(self, msg: Message) -> None:
        if isinstance(msg, HelloAck):
            self.replies.append(("HELLO_ACK", 0, 0))
        elif isinstance(msg, Ack):
            self.replies.append(("ACK", msg.acked_type, 0))
        elif isinstance(msg, Nack):
            self.replies.append(("NACK", msg.acked_type, msg.reason))
        elif isinstance(msg, Telemetry):
            state = (msg.flags & STATE_FLAGS, msg.fault_code)
            if not self.states or self.states[-1] != state:
                self.states.append(state)

    def command(self, q0: float, q1: float, q2: float) -> None:
        """A VELOCITY_COMMAND stamped now; a non-finite one crafted past ``encode``."""
        stamp = int(time.monotonic() * 1e6) & 0xFFFFFFFF
        if all(math.isfinite(v) for v in (q0, q1, q2)):
            self.send(lambda s: VelocityCommand(stamp, (q0, q1, q2), seq=s))
            return
        payload = struct.pack("<BHI3f", MsgType.VELOCITY_COMMAND, self.seq, stamp, q0, q1, q2)
        self.seq += 1
        self.port.write(frame_payload(payload))


def run_script(path: str) -> ScriptRecorder:
    """Refusals before the handshake and before ENABLE, motion, STOP and an ENABLE
    refused while decelerating, heartbeats, a non-finite command, the watchdog, DISABLE."""
    host = ScriptRecorder(path)
    try:
        host.pump(0.05)
        host.command(0.1, 0.0, 0.0)  # no session
        host.send(lambda s: Enable(seq=s))  # no session
        host.pump(0.05)
        host.send(lambda s: Hello(seq=s))
        host.pump(0.05)
        host.command(0.1, 0.0, 0.0)  # not enabled
        host.send(lambda s: Enable(seq=s))
        host.pump(0.05)
        for _ in range(20):
            host.command(1.0, 0.0, 0.0)
            host.pump(0.01)
        host.send(lambda s: Stop(seq=s))
        host.send(lambda s: Enable(seq=s))  # still decelerating
        host.pump(0.4)
        host.send(lambda s: Enable(seq=s))
        for _ in range(30):  # every 10 ms: a loaded host may stall for tens of ms
            host.send(lambda s: Heartbeat(seq=s))
            host.pump(0.01)
        host.command(1.0, math.nan, 0.0)  # faults
        host.pump(0.3)
        host.send(lambda s: Enable(seq=s))
        host.command(0.2, 0.0, 0.0)
        host.pump(0.4)  # the watchdog trips
        host.send(lambda s: Enable(seq=s))
        host.pump(0.05)
        host.send(lambda s: Disable(seq=s))
        host.pump(0.1)
        return host
    finally:
        host.close()


def test_a_recorded_script_gives_the_same_replies_flags_and_faults_on_both(
    harness: Harness,
) -> None:
    firmware = run_script(str(harness.link))
    server = serve_pty(default_emulator)
    try:
        emulator = run_script(server.slave_path)
    finally:
        server.close()
    print(f"\nreplies: {firmware.replies}\nstates: {firmware.states}")
    assert firmware.replies == emulator.replies
    assert firmware.states == emulator.states
    nacks = [reason for kind, _, reason in firmware.replies if kind == "NACK"]
    assert nacks == [
        NackReason.NO_SESSION,
        NackReason.NO_SESSION,
        NackReason.NOT_ENABLED,
        NackReason.STILL_MOVING,
        NackReason.NON_FINITE,
    ]
    faults = [fault for _, fault in firmware.states]
    assert FaultCode.STOP_REQUESTED in faults and FaultCode.WATCHDOG in faults
    assert FaultCode.NON_FINITE_COMMAND in faults
