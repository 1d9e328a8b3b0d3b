"""The host side of the serial-protocol tests, shared by the emulator's
(tests/controller/hardware/test_serial_robot.py) and the firmware's
(tests/firmware/test_firmware_protocol.py): a bare protocol client, and driving and
reading a SerialRobot for a while."""

from __future__ import annotations

import time
from collections.abc import Callable

import serial

from csm_console.controller.hardware.protocol import FrameDecoder, Message, Telemetry, encode
from csm_console.controller.hardware.serial_robot import SerialRobot, TelemetrySample

__all__ = ["RawHost", "collect", "drive"]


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
