"""Homing by the host (HOME, capability CAN_HOME) on the firmware in C, run in simavr:
the same script as the emulator's (tests/controller/hardware/test_serial_homing.py)
gives the same replies and the same telemetry states from both, the zero the firmware
sets matches the true angle the harness decodes from the step pins, and SerialRobot
homes it. Skipped without the AVR toolchain, except under CI=true (conftest.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from csm_console.controller.hardware.serial_robot import SerialRobot
from csm_console.controller.sim.firmware_servers import serve_pty
from tests.controller.hardware.conftest import wait_for
from tests.controller.hardware.serial_host import run_homing_script
from tests.controller.hardware.test_serial_homing import (
    BACKOFF,
    ENDSTOP_TRUE,
    ENDSTOPS,
    EXPECTED_REPLIES,
    near_the_endstops,
)
from tests.firmware.test_firmware_protocol import STEPS_PER_RAD, Harness

TRUE0 = (1.3, 1.3, 1.3)  # the joints' true angles at power-on, rad (the emulator's too)


def test_the_homing_script_gives_the_same_replies_and_states_on_both(tmp_path: Path) -> None:
    h = Harness(tmp_path / "firmware", "--offset", ",".join(map(str, TRUE0)))
    try:
        firmware = run_homing_script(str(h.link), ENDSTOPS)
    finally:
        report = h.stop()
    server = serve_pty(near_the_endstops(TRUE0[0]))
    try:
        emulator = run_homing_script(server.slave_path, ENDSTOPS)
    finally:
        server.close()
    print(f"\nfirmware: homed in {firmware.homing_s:.2f} s, {firmware.homed_encoders} rad")
    print(f"emulator: homed in {emulator.homing_s:.2f} s, {emulator.homed_encoders} rad")
    print(f"states: {firmware.states}")
    assert firmware.replies == emulator.replies == EXPECTED_REPLIES
    assert firmware.states == emulator.states
    for j in range(3):  # the ramp stops within 0.7 mrad of the back-off angle
        assert ENDSTOPS[j] - BACKOFF - 0.002 < firmware.homed_encoders[j] <= ENDSTOPS[j] - BACKOFF
    # the firmware's zero: its encoder reads the true angle (decoded from the step pins)
    # plus the host's endstop angle less the endstop's true one, within a tick at the
    # homing speed (2 ms × 0.2 rad/s) and a step
    offset = np.array(firmware.final_encoders) - np.array(report.angles())
    print(f"zero error {offset - (np.array(ENDSTOPS) - ENDSTOP_TRUE)} rad")
    np.testing.assert_allclose(
        offset, np.array(ENDSTOPS) - ENDSTOP_TRUE, atol=0.4e-3 + 1 / STEPS_PER_RAD
    )
    assert report.steps_while_disabled() == [0, 0, 0]


def test_serial_robot_homes_the_firmware(tmp_path: Path) -> None:
    h = Harness(tmp_path / "firmware", "--offset", ",".join(map(str, TRUE0)))
    robot = SerialRobot(str(h.link), endstop_angles_rad=ENDSTOPS)
    try:
        robot.connect()
        robot.enable()
        robot.home()
        assert robot.homing and robot.enabled
        done = wait_for(lambda: robot.heartbeat() and not robot.homing, 20.0, step=0.02)
        st = robot.status()
        assert done is not None and st["homed"] and st["enabled"] and st["fault"] is None, st
        enc = robot.latest_telemetry().encoders  # type: ignore[union-attr]
        np.testing.assert_allclose(enc, np.array(ENDSTOPS) - BACKOFF, atol=0.002)
    finally:
        robot.close()
        h.stop()
