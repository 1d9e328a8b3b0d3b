"""The hardware rig's encoder reading as of the control cycle's time."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from csm_console.controller.control.clocks import RealClock
from csm_console.controller.control.rig import DriveLimits
from csm_console.controller.hardware.serial_rig import HardwareRig


@dataclass
class _Reading:
    host_time_s: float
    encoders: np.ndarray
    velocities: np.ndarray


class _Drive:
    """A drive whose newest reading the test sets."""

    connected = True

    def __init__(self) -> None:
        self.reading: _Reading | None = None

    def latest_telemetry(self) -> _Reading | None:
        return self.reading

    def command(self, q_dot: object) -> bool:
        return True

    def enable(self) -> None: ...

    def stop(self) -> None: ...

    def status(self) -> dict[str, object]:
        return {}

    def close(self) -> None: ...


def test_a_reading_is_carried_to_the_cycle_time_by_its_velocity() -> None:
    drive = _Drive()
    clock = RealClock()
    rig = HardwareRig(drive, [], clock, 0.048, (640, 480), DriveLimits())
    read_at = time.monotonic()
    drive.reading = _Reading(read_at, np.array([0.1, 0.2, 0.3]), np.array([2.0, -1.0, 0.0]))
    t_read = rig.loop_time(read_at)
    # a cycle 20 ms after the read: 2 rad/s has moved the first joint on by 40 mrad
    obs = rig.capture(t_read + 0.020)
    np.testing.assert_allclose(obs.encoders, [0.14, 0.18, 0.3], atol=1e-9)
    assert obs.t == t_read + 0.020
    # a reading newer than the cycle's start is carried back
    np.testing.assert_allclose(rig.encoders(t_read - 0.005), [0.09, 0.205, 0.3], atol=1e-9)


def test_no_reading_or_a_stale_one_is_nan() -> None:
    drive = _Drive()
    rig = HardwareRig(drive, [], RealClock(), 0.048, (640, 480), DriveLimits())
    assert np.all(np.isnan(rig.encoders(rig.t)))
    drive.reading = _Reading(time.monotonic() - 0.2, np.zeros(3), np.zeros(3))
    assert np.all(np.isnan(rig.encoders(rig.t)))  # older than two periods
