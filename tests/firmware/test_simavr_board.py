"""The AVR rig's device (csm_console/controller/sim/simavr.py): the firmware's ELF in the
simavr harness moves the simulated world's robot with its step output — powered on at the
firmware's assumed angle, the world's encoders and the firmware's count agree, a velocity
command through SerialRobot moves the robot's true joints by what the steps say, and the
robot's history is on the loop's clock."""

from __future__ import annotations

import time

import numpy as np
import pytest

from csm_console.controller.hardware.serial_robot import SerialRobot
from csm_console.controller.sim.rig import RigConfig, SimRig
from csm_console.controller.sim.robot import SimRobot
from csm_console.controller.sim.simavr import SimavrFirmware
from tests.controller.hardware.conftest import wait_for
from tests.controller.hardware.serial_host import drive
from tests.firmware.test_firmware_protocol import STEPS_PER_RAD


def _robot() -> SimRobot:
    config = RigConfig()
    return SimRobot(SimRig.draw_robot(config, 0), config.dynamics, config.home())


def test_the_step_output_moves_the_worlds_robot() -> None:
    robot = _robot()
    origin = time.monotonic()
    board = SimavrFirmware(robot, clock=lambda: time.monotonic() - origin).start()
    offsets = np.asarray(robot.true_robot.encoder_offsets)
    try:
        with board.lock:  # powered on where the firmware assumes: its encoders read 0
            np.testing.assert_allclose(robot.theta, -offsets, atol=1e-9)
        host = SerialRobot(board.port)
        host.connect()
        try:
            host.enable()
            drive(host, (0.5, 0.0, -0.3), 0.4)
            assert wait_for(lambda: not host.latest_telemetry().flags & 0x2, 1.0) is not None  # type: ignore[union-attr]
            time.sleep(0.05)
            enc = host.latest_telemetry().encoders  # type: ignore[union-attr]
        finally:
            host.close()
        time.sleep(0.05)
        with board.lock:
            theta, t = robot.theta, robot.t
        status = board.status()
        print(f"\nencoders {enc}, true {theta}, status {status}")
        assert enc[0] > 0.1 and enc[2] < -0.05 and abs(enc[1]) < 1e-6
        # the firmware's count and the world's true angle: the encoder offsets, a step
        np.testing.assert_allclose(enc - theta, offsets, atol=1.5 / STEPS_PER_RAD)
        # the robot's history is on the loop's clock, within the harness's pace (1 ms)
        assert abs(t - (time.monotonic() - origin)) < 0.05 + status["behind_s"]  # type: ignore[operator]
        assert status["running"] and status["samples"] > 400  # type: ignore[operator]
    finally:
        board.close()
    assert "harness: joint 0" in board.report  # its figures, on stopping
    assert not board.status()["running"]


def test_a_board_whose_harness_is_not_built_says_how_to_build_it(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="make -C firmware all harness"):
        SimavrFirmware(_robot(), clock=time.monotonic, build_dir=tmp_path)
