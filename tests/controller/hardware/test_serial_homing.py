"""Homing over the serial protocol (HOME, capability CAN_HOME; docs/serial-protocol.md)
against the firmware emulator on a pty: the refusals and their reasons, the zero set at
each endstop from the host's angles, the watchdog kept by heartbeats, and SerialRobot's
``home()`` (and its refusal on a firmware without the capability). The same script runs
against the firmware in simavr in tests/firmware/test_firmware_homing.py."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
import pytest

from csm_console.controller.hardware.protocol import (
    FaultCode,
    MsgType,
    NackReason,
    StatusFlags,
)
from csm_console.controller.hardware.serial_robot import CommandRejectedError, SerialRobot
from csm_console.controller.math.kinematics import forward_kinematics
from csm_console.controller.sim.firmware import FirmwareEmulator
from csm_console.controller.sim.firmware_servers import PtyServer, serve_pty
from csm_console.controller.sim.rig import RigConfig, SimRig
from csm_console.controller.sim.robot import SimRobot
from tests.controller.hardware.conftest import wait_for
from tests.controller.hardware.serial_host import run_homing_script

ENDSTOP_TRUE = 1.70  # the endstops' true angle (FirmwareConfig.endstop_rad), rad
BACKOFF = 0.15  # a homed joint waits this far below its endstop, rad
# what the host says each joint reads at its endstop: the endstop plus an encoder offset
ENDSTOPS = (1.71, 1.68, 1.70)
HOME_FLAGS = StatusFlags.CAN_HOME | StatusFlags.ENABLED

EXPECTED_REPLIES = [
    ("NACK", MsgType.HOME, NackReason.NOT_ENABLED),
    ("ACK", MsgType.ENABLE, 0),
    ("NACK", MsgType.HOME, NackReason.NON_FINITE),
    ("NACK", MsgType.HOME, NackReason.BAD_VALUE),
    ("ACK", MsgType.HOME, 0),
    ("NACK", MsgType.VELOCITY_COMMAND, NackReason.HOMING),
    ("NACK", MsgType.HOME, NackReason.STILL_MOVING),
    ("NACK", MsgType.ENABLE, NackReason.STILL_MOVING),
    ("ACK", MsgType.STOP, 0),
]
"""What run_homing_script must get, from the emulator and from the firmware."""


def near_the_endstops(theta0: float = 1.3) -> Callable[[], FirmwareEmulator]:
    """An emulator whose robot (seed 0) powered on with every joint at ``theta0`` (true,
    rad): homing then takes a few seconds, not the 13 s from the home pose."""

    def make() -> FirmwareEmulator:
        config = RigConfig()
        true_robot = SimRig.draw_robot(config, 0)
        start = forward_kinematics([theta0] * 3, true_robot.geometry)
        return FirmwareEmulator(SimRobot(true_robot, config.dynamics, start))

    return make


@pytest.fixture
def server() -> Iterator[PtyServer]:
    srv = serve_pty(near_the_endstops())
    yield srv
    srv.close()


def test_the_emulator_answers_the_homing_script(server: PtyServer) -> None:
    out = run_homing_script(server.slave_path, ENDSTOPS)
    print(f"\nemulator: homed in {out.homing_s:.2f} s at {out.homed_encoders} rad; {out.states}")
    assert out.replies == EXPECTED_REPLIES
    flags = [f for f, _ in out.states]
    assert StatusFlags.HOMING | HOME_FLAGS in flags  # HOMING with ENABLED, then HOMED
    homed = flags.index(StatusFlags.HOMED | HOME_FLAGS)
    assert homed > flags.index(StatusFlags.HOMING | HOME_FLAGS)
    assert out.states[-1] == (
        StatusFlags.HOMED | StatusFlags.CAN_HOME | StatusFlags.FAULT,
        FaultCode.STOP_REQUESTED,
    )
    # each joint waits below its endstop (the servo's lag overshoots by ω·τ ≈ 8 mrad)
    for j in range(3):
        assert ENDSTOPS[j] - BACKOFF - 0.015 < out.homed_encoders[j] <= ENDSTOPS[j] - BACKOFF
    # the encoders now read the true angle plus the host's angle less the endstop's
    em = server.emulator
    with em.lock:
        offset = em._encoders() - em.robot.theta
    # found within the emulator's tick (1 ms) at the homing speed, 0.2 mrad, on a loaded
    # host within its scheduling (0.2 rad/s × 10 ms)
    print(f"zero error {offset - (np.array(ENDSTOPS) - ENDSTOP_TRUE)} rad")
    np.testing.assert_allclose(offset, np.array(ENDSTOPS) - ENDSTOP_TRUE, atol=2e-3)


def test_serial_robot_homes_with_heartbeats(server: PtyServer) -> None:
    robot = SerialRobot(server.slave_path, endstop_angles_rad=ENDSTOPS)
    robot.connect()
    try:
        with pytest.raises(CommandRejectedError, match="drives are disabled"):
            robot.home()
        assert not robot.homing and robot.status()["homed"] is False
        robot.enable()
        robot.home()
        assert robot.homing and robot.enabled  # the telemetry after the ACK says so
        with pytest.raises(CommandRejectedError, match="decelerating"):  # STILL_MOVING
            robot.home()
        done = wait_for(lambda: robot.heartbeat() and not robot.homing, 15.0, step=0.02)
        assert done is not None, robot.status()
        st = robot.status()
        assert st["homed"] and st["enabled"] and st["fault"] is None, st
        assert st["endstop_angles_rad"] == list(ENDSTOPS)
        enc = robot.latest_telemetry().encoders  # type: ignore[union-attr]
        np.testing.assert_allclose(enc, np.array(ENDSTOPS) - BACKOFF, atol=0.015)
    finally:
        robot.close()


def test_serial_robot_refuses_to_home_a_firmware_without_the_capability() -> None:
    class WithoutHome(FirmwareEmulator):  # protocol 1 as it was: no CAN_HOME flag
        def flags(self) -> StatusFlags:
            return super().flags() & ~StatusFlags.CAN_HOME

    def make() -> FirmwareEmulator:
        base = near_the_endstops()()
        return WithoutHome(base.robot)

    srv = serve_pty(make)
    robot = SerialRobot(srv.slave_path)
    try:
        robot.connect()
        robot.enable()
        with pytest.raises(RuntimeError, match="no CAN_HOME"):
            robot.home()
        assert srv.emulator.status()["rejected_commands"] == 0  # nothing was sent
    finally:
        robot.close()
        srv.close()


def test_bad_endstop_angles_are_refused_before_anything_is_sent() -> None:
    with pytest.raises(ValueError, match="endstop_angles_rad"):
        SerialRobot("loop://", endstop_angles_rad=(1.7, float("nan"), 1.7))
    with pytest.raises(ValueError, match="endstop_angles_rad"):
        SerialRobot("loop://", endstop_angles_rad=(1.7, 1.7))


def test_a_fault_the_firmware_latched_by_itself_is_reset_without_moving(
    server: PtyServer,
) -> None:
    robot = SerialRobot(server.slave_path)
    robot.connect()
    try:
        robot.enable()
        assert robot.fault() is None
        robot.stop()  # the host's own STOP: no drive fault
        assert robot.fault() is None
        robot.enable()
        em = server.emulator
        with em.lock:
            em._trip(FaultCode.WATCHDOG, em.now())
        assert wait_for(lambda: robot.fault() is not None, 1.0) is not None
        assert "watchdog" in str(robot.fault())
        theta = em.robot.theta
        robot.reset()  # ENABLE, then DISABLE: the latch cleared, nothing moved
        assert robot.fault() is None and not robot.enabled
        assert robot.status()["fault_code"] == FaultCode.NONE
        np.testing.assert_allclose(em.robot.theta, theta, atol=1e-6)
    finally:
        robot.close()
