"""The host side of the serial-protocol tests, shared by the emulator's
(tests/controller/hardware/test_serial_robot.py, test_serial_homing.py) and the
firmware's (tests/firmware/): a bare protocol client, driving and reading a SerialRobot
for a while, and the homing script both devices must answer alike."""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import serial

from csm_console.controller.hardware.protocol import (
    Ack,
    Enable,
    FrameDecoder,
    Heartbeat,
    Hello,
    Home,
    Message,
    MsgType,
    Nack,
    StatusFlags,
    Stop,
    Telemetry,
    VelocityCommand,
    encode,
    frame_payload,
)
from csm_console.controller.hardware.serial_robot import SerialRobot, TelemetrySample

__all__ = ["HomingScript", "RawHost", "collect", "drive", "run_homing_script"]


class RawHost:
    """A bare protocol client on a pty, without SerialRobot's safety (what a device must
    refuse on its own)."""

    def __init__(self, path: str) -> None:
        self.port = serial.serial_for_url(path, baudrate=1_000_000, timeout=0.01, write_timeout=0.1)
        self.decoder = FrameDecoder()
        self.seq = 0

    def send(self, make: Callable[[int], Message]) -> int:
        seq, self.seq = self.seq, self.seq + 1
        self.port.write(encode(make(seq)))
        return seq

    def receive(
        self, want: type, timeout: float = 1.0, pred: Callable[[Message], bool] = lambda m: True
    ) -> Message:
        """The first message of type ``want`` that ``pred`` accepts, within ``timeout`` s
        (a loaded host slows a simulated device: the wait ends at once on success)."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            for msg in self.decoder.feed(self.port.read(max(1, self.port.in_waiting))):
                if isinstance(msg, want) and pred(msg):
                    return msg
        raise AssertionError(f"no {want.__name__} within {timeout} s")

    def telemetry(self, pred: Callable[[Telemetry], bool] = lambda t: True) -> Telemetry:
        t = self.receive(Telemetry, pred=lambda m: isinstance(m, Telemetry) and pred(m))
        assert isinstance(t, Telemetry)
        return t

    def close(self) -> None:
        self.port.close()


def drive(robot: SerialRobot, q_dot: tuple[float, float, float], duration: float) -> float:
    """Send ``q_dot`` at 100 Hz for ``duration`` s; returns the time of the last send."""
    t_end = time.monotonic() + duration
    t_last = time.monotonic()
    while time.monotonic() < t_end:
        robot.command(q_dot)
        t_last = time.monotonic()
        time.sleep(0.01)
    return t_last


def collect(robot: SerialRobot, duration: float) -> list[TelemetrySample]:
    """Every telemetry sample received during ``duration`` s."""
    out: list[TelemetrySample] = []
    t_end = time.monotonic() + duration
    last = robot.latest_telemetry()
    seq = last.seq if last is not None else 0
    while time.monotonic() < t_end:
        s = robot.wait_telemetry(seq, timeout=0.05)
        if s is not None:
            out.append(s)
            seq = s.seq
    return out


# the flags whose timing differs by design between the emulator and the firmware (its
# servo lags, the firmware's ramp does not)
_TIMED = StatusFlags.MOVING | StatusFlags.STOPPING


@dataclass
class HomingScript:
    """What a device answered to :func:`run_homing_script`.

    Attributes:
        replies: every ACK and NACK, as (kind, acked type, NACK reason or 0).
        states: each new (flags without MOVING and STOPPING, fault code) the telemetry
            showed, in order.
        homed_encoders: the encoder angles once homed, rad.
        final_encoders: the encoder angles at the end, at rest, rad.
        homing_s: from HOME's ACK to the telemetry's HOMED, s.
    """

    replies: list[tuple[str, int, int]] = field(default_factory=list)
    states: list[tuple[int, int]] = field(default_factory=list)
    homed_encoders: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    final_encoders: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    homing_s: float = math.nan


class _Recorder(RawHost):
    def __init__(self, path: str) -> None:
        super().__init__(path)
        self.out = HomingScript()
        self.last: Telemetry | None = None

    def pump(self, seconds: float) -> None:
        t_end = time.monotonic() + seconds
        while True:
            for msg in self.decoder.feed(self.port.read(max(1, self.port.in_waiting))):
                if isinstance(msg, Ack):
                    self.out.replies.append(("ACK", msg.acked_type, 0))
                elif isinstance(msg, Nack):
                    self.out.replies.append(("NACK", msg.acked_type, msg.reason))
                elif isinstance(msg, Telemetry):
                    self.last = msg
                    state = (msg.flags & ~_TIMED, msg.fault_code)
                    if not self.out.states or self.out.states[-1] != state:
                        self.out.states.append(state)
            if time.monotonic() >= t_end:
                return

    def heartbeats(self, seconds: float) -> None:
        """A heartbeat every 10 ms for ``seconds``."""
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            self.send(lambda s: Heartbeat(seq=s))
            self.pump(0.01)

    def raw_home(self, a0: float, a1: float, a2: float) -> None:
        """HOME with any floats (``encode`` refuses non-finite ones)."""
        self.port.write(frame_payload(struct.pack("<BH3f", MsgType.HOME, self.seq, a0, a1, a2)))
        self.seq += 1


def run_homing_script(
    path: str, endstop_angles: tuple[float, float, float], timeout_s: float = 30.0
) -> HomingScript:
    """HOME refused before ENABLE, with a NaN and with an angle outside the joint range;
    accepted; while it runs a velocity command, a second HOME and ENABLE refused, the
    watchdog fed by heartbeats; homed; a velocity command applied again; STOP."""
    host = _Recorder(path)
    try:
        host.pump(0.05)
        host.send(lambda s: Hello(seq=s))
        host.pump(0.05)
        host.send(lambda s: Home(endstop_angles, seq=s))  # not enabled
        host.pump(0.05)
        host.send(lambda s: Enable(seq=s))
        host.heartbeats(0.05)  # the watchdog: 100 ms without a heartbeat trips it
        host.raw_home(1.7, math.nan, 1.7)
        host.heartbeats(0.05)
        host.send(lambda s: Home((1.7, 1.7, 1.76), seq=s))  # beyond the joint range
        host.heartbeats(0.05)
        host.send(lambda s: Home(endstop_angles, seq=s))
        t_home = time.monotonic()
        host.heartbeats(0.2)
        stamp = int(time.monotonic() * 1e6) & 0xFFFFFFFF
        host.send(lambda s: VelocityCommand(stamp, (0.1, 0.0, 0.0), seq=s))  # homing
        host.send(lambda s: Home(endstop_angles, seq=s))  # homing already
        host.send(lambda s: Enable(seq=s))  # homing: the joints move
        while time.monotonic() - t_home < timeout_s:
            host.heartbeats(0.05)
            last = host.last
            if last is not None and last.flags & StatusFlags.HOMED:
                host.out.homing_s = time.monotonic() - t_home
                host.heartbeats(0.1)
                break
        assert host.last is not None
        host.out.homed_encoders = host.last.encoders
        for _ in range(5):
            stamp = int(time.monotonic() * 1e6) & 0xFFFFFFFF
            host.send(lambda s, stamp=stamp: VelocityCommand(stamp, (-0.1, 0.0, 0.0), seq=s))
            host.pump(0.01)
        host.send(lambda s: Stop(seq=s))
        host.pump(0.2)
        host.out.final_encoders = host.last.encoders
        return host.out
    finally:
        host.close()
