"""The project's joint firmware over a serial link (docs/serial-protocol.md):
``[robot] kind = "serial"``, the default kind
(:class:`~csm_console.controller.hardware.serial_robot.SerialRobot`); on an emulator rig
the firmware emulator (:class:`~csm_console.controller.sim.firmware.FirmwareEmulator`)
plays the firmware on a pty."""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

from pydantic import Field

from csm_console.app.devices.registry import (
    Drive,
    EmulatedDevice,
    Positive,
    RobotDriver,
    RobotEmulator,
    RobotSection,
    StatusModel,
    register_robot,
)
from csm_console.controller.hardware.serial_robot import SerialRobot
from csm_console.controller.sim.firmware import FirmwareConfig, FirmwareEmulator
from csm_console.controller.sim.robot import SimRobot

__all__ = ["FirmwareEmulatorStatus", "SerialRobotSection", "SerialRobotStatus"]


class SerialRobotSection(RobotSection):
    """The ``[robot]`` table of the serial firmware."""

    kind: Literal["serial"] = Field(
        "serial",
        description="serial (the default): the project's firmware (docs/serial-protocol.md)",
    )
    watchdog_s: Positive = Field(0.1, le=1.0, description="emulator: command watchdog")


class SerialRobotStatus(StatusModel):
    """The serial link's and the firmware's state and counters
    (:meth:`~csm_console.controller.hardware.serial_robot.SerialRobot.status`)."""

    url: str
    connected: bool = Field(description="port open and handshake done")
    port_open: bool
    enabled: bool = Field(description="the firmware's ENABLED flag in the newest telemetry")
    flags: list[str] = Field(description="the newest telemetry's status flags")
    fault: str | None
    fault_code: int
    fault_text: str
    last_link_fault: str | None
    crc_errors: int
    framing_errors: int
    bad_messages: int
    dropped_frames: int
    late_frames: int
    reconnects: int
    firmware_resets: int
    commands_sent: int
    commands_dropped: int
    commands_rejected: int
    last_nack: str | None
    telemetry_received: int
    last_telemetry_age_s: float | None
    firmware_version: str | None
    protocol_version: int | None
    firmware_rejected_commands: int
    firmware_late_commands: int
    firmware_rx_errors: int


class FirmwareEmulatorStatus(StatusModel):
    """The firmware emulator's state and counters
    (:meth:`~csm_console.controller.sim.firmware.FirmwareEmulator.status`)."""

    session: bool
    enabled: bool
    fault: str
    flags: int
    command: tuple[float, float, float] = Field(description="joint velocities applied, rad/s")
    accepted_commands: int
    rejected_commands: int
    late_commands: int
    rx_crc_errors: int
    rx_framing_errors: int
    telemetry_sent: int
    tx_dropped: int
    attached: bool


def _open(section: SerialRobotSection, url: str) -> Drive:
    return SerialRobot(url, baudrate=section.baudrate, link_timeout_s=section.link_timeout_s)


def _emulate(
    section: SerialRobotSection, robot: SimRobot, clock: Callable[[], float]
) -> EmulatedDevice:
    config = FirmwareConfig(watchdog_s=section.watchdog_s)
    return FirmwareEmulator(robot, config=config, clock=clock)


register_robot(
    RobotDriver(
        kind="serial",
        section=SerialRobotSection,
        status=SerialRobotStatus,
        open=_open,
        emulator=RobotEmulator(start=_emulate, status=FirmwareEmulatorStatus, rig_id="emulator"),
        default=True,
    )
)
