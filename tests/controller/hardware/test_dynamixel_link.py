"""The Dynamixel driver (official SDK) after a dropped link: ``csm-console
emulate-dynamixel --tcp`` in its own process, killed with SIGKILL under a ``socket://``
link while the robot moves, then started again on the same port."""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest

from csm_console.controller.hardware.dynamixel_robot import DynamixelRobot, LinkDownError
from csm_console.controller.sim.dynamixel_bus import DEFAULT_JOINTS
from tests.controller.hardware.conftest import EmulatorProcess, wait_for


def emulator(port: int = 0) -> EmulatorProcess:
    """``emulate-dynamixel --tcp PORT`` (0: a free port)."""
    return EmulatorProcess("emulate-dynamixel", "--tcp", str(port))


def move(robot: DynamixelRobot, q: float, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        robot.command([q, q, q])
        time.sleep(0.01)


def test_the_driver_reconnects_after_the_emulator_is_killed_and_restarted(
    emulators: list[EmulatorProcess], caplog: pytest.LogCaptureFixture
) -> None:
    emulators.append(first := emulator())
    robot = DynamixelRobot(first.url, DEFAULT_JOINTS, bus_period_s=0.025)
    robot.connect()
    try:
        robot.enable()
        move(robot, 0.3, 0.3)
        assert robot.latest_telemetry().velocities[0] > 0.2  # type: ignore[union-attr]

        first.kill()  # mid-motion: the SDK is in the middle of a transfer
        move(robot, 0.3, 0.1)
        assert wait_for(lambda: robot.status()["link_error"] is not None, 2.0) is not None
        assert not robot.connected and not robot.enabled
        with pytest.raises(LinkDownError, match="down"):
            robot.reset()  # the operator's Reset waits for the link
        with pytest.raises(LinkDownError):
            robot.enable()
        robot.stop()  # nothing to send: the servos' watchdog stopped them

        emulators.append(second := emulator(first.port))
        took = wait_for(lambda: robot.connected, 10.0)
        assert took is not None, robot.status()
        status = robot.status()
        assert status["reconnects"] == 1 and status["link_losses"] == 1, status
        assert status["link_error"] is None
        # configured again with the torque off: nothing moves until Reset and a start
        assert not robot.enabled
        assert not any(j["torque"] for j in status["joints"])
        assert all(j["bus_watchdog"] == 5 for j in status["joints"])
        robot.reset()
        robot.enable()
        move(robot, -0.3, 0.3)
        sample = robot.latest_telemetry()
        assert sample is not None
        np.testing.assert_allclose(sample.velocities, -0.3, atol=0.05)
        print(f"\nlink back {took:.2f} s after the emulator was started again")

        second.kill()  # and at shutdown the link is down again
        assert wait_for(lambda: robot.status()["link_error"] is not None, 2.0) is not None
    finally:
        t0 = time.monotonic()
        with caplog.at_level(
            logging.WARNING, logger="csm_console.controller.hardware.dynamixel_robot"
        ):
            caplog.clear()
            robot.close()  # neither hangs nor raises, nor fails a torque-off
        closed_s = time.monotonic() - t0
    assert closed_s < 1.0
    assert not [r for r in caplog.records if "torque off" in r.getMessage()]


def next_wait(robot: DynamixelRobot) -> float:
    """The wait before the reconnection attempt after the next failed one, s."""
    due = robot._next_attempt
    assert wait_for(lambda: robot._next_attempt != due, 2.0) is not None
    return robot._next_attempt - time.monotonic()


def test_reconnect_attempts_back_off_while_the_link_stays_down(
    emulators: list[EmulatorProcess],
) -> None:
    emulators.append(emu := emulator())
    robot = DynamixelRobot(emu.url, DEFAULT_JOINTS, reconnect_interval_s=0.05, reconnect_max_s=0.4)
    robot.connect()
    try:
        emu.kill()
        assert wait_for(lambda: robot.status()["link_error"] is not None, 2.0) is not None
        waits = []
        for _ in range(5):  # the waits between attempts: 0.05, 0.1, 0.2, 0.4, 0.4 s
            waits.append(next_wait(robot))
        assert robot.reconnects == 0
        assert "reconnecting" in (robot.status()["last_error"] or "")
    finally:
        robot.close()
    assert waits[-1] == pytest.approx(0.4, abs=0.1), waits
    assert waits[0] < 0.2, waits
