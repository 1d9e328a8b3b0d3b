"""The project's joint firmware over a serial link (docs/serial-protocol.md), two kinds
with one driver (:class:`~csm_console.controller.hardware.serial_robot.SerialRobot`):

* ``[robot] kind = "serial"``, the default: on an emulator rig the Python firmware
  emulator (:class:`~csm_console.controller.sim.firmware.FirmwareEmulator`) plays the
  firmware on a pty;
* ``[robot] kind = "avr"``: the firmware in C (``firmware/``, docs/firmware.md) on an
  ATmega2560; on an emulator rig its ELF runs in the simavr harness, whose step output
  moves the simulated world's robot
  (:class:`~csm_console.controller.sim.simavr.SimavrFirmware`, docs/rig-avr.toml).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Literal

from pydantic import Field

from csm_console.app.devices.registry import (
    Drive,
    EmulatedDevice,
    PortedDevice,
    Positive,
    RobotDriver,
    RobotEmulator,
    RobotSection,
    StatusModel,
    register_robot,
)
from csm_console.controller.hardware.serial_robot import DEFAULT_ENDSTOP_ANGLES_RAD, SerialRobot
from csm_console.controller.sim.firmware import FirmwareConfig, FirmwareEmulator
from csm_console.controller.sim.robot import SimRobot
from csm_console.controller.sim.simavr import SimavrFirmware

__all__ = [
    "AvrRobotSection",
    "FirmwareEmulatorStatus",
    "FirmwareSection",
    "SerialRobotSection",
    "SerialRobotStatus",
    "SimavrStatus",
]


class FirmwareSection(RobotSection):
    """What both firmware kinds' ``[robot]`` tables have: homing's endstop angles."""

    endstop_angles_rad: tuple[float, float, float] = Field(
        DEFAULT_ENDSTOP_ANGLES_RAD,
        description="homing: the encoder angle each joint is set to where its endstop "
        "triggers (the endstop's angle plus the encoder's offset), rad",
    )
    watchdog_bridge_s: float = Field(
        0.5,
        ge=0.0,
        le=2.0,
        description="the driver feeds the firmware's watchdog while the control loop is "
        "at most this late (a loaded host; its command still expires); 0: never, s",
    )

    def check(self) -> None:
        lo, hi = self.joint_limits_rad
        if not all(lo <= a <= hi for a in self.endstop_angles_rad):
            raise ValueError(
                f"[robot] endstop_angles_rad {list(self.endstop_angles_rad)} must lie within "
                f"joint_limits_rad {list(self.joint_limits_rad)}"
            )


class SerialRobotSection(FirmwareSection):
    """The ``[robot]`` table of the serial firmware."""

    kind: Literal["serial"] = Field(
        "serial",
        description="serial (the default): the project's firmware (docs/serial-protocol.md)",
    )
    watchdog_s: Positive = Field(0.1, le=1.0, description="emulator: command watchdog")


class AvrRobotSection(FirmwareSection):
    """The ``[robot]`` table of the firmware in C on an ATmega2560 (docs/firmware.md)."""

    kind: Literal["avr"] = Field(
        description="avr: the firmware in C (firmware/); on an emulator rig, in simavr"
    )
    firmware_build: str | None = Field(
        None,
        description="emulator: the directory of csm-firmware.elf and simavr-harness "
        "(make -C firmware all harness); default: the source tree's firmware/build",
    )


class SerialRobotStatus(StatusModel):
    """The serial link's and the firmware's state and counters
    (:meth:`~csm_console.controller.hardware.serial_robot.SerialRobot.status`)."""

    url: str
    connected: bool = Field(description="port open and handshake done")
    port_open: bool
    enabled: bool = Field(description="the firmware's ENABLED flag in the newest telemetry")
    homing: bool = Field(description="the firmware homes the joints (its HOMING flag)")
    homed: bool = Field(description="the joints' zero was set by homing (its HOMED flag)")
    endstop_angles_rad: list[float] = Field(description="what Home sends, rad")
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
    bridge_heartbeats: int = Field(
        description="heartbeats the driver sent while the control loop ran late"
    )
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


class SimavrStatus(StatusModel):
    """The simavr harness that runs the firmware
    (:meth:`~csm_console.controller.sim.simavr.SimavrFirmware.status`)."""

    harness: str
    running: bool = Field(description="the harness process runs")
    port: str = Field(description="the path the serial driver opens (a link to its pty)")
    samples: int = Field(description="joint angles received from the step output")
    simulated_s: float = Field(description="the harness's simulated time, s")
    behind_s: float = Field(
        description="real time the simulated MCU's clock fell behind (a loaded host), s"
    )
    lag_s: float = Field(description="how far the robot's state lags the loop's clock, s")


def _open(section: FirmwareSection, url: str) -> Drive:
    return SerialRobot(
        url,
        baudrate=section.baudrate,
        link_timeout_s=section.link_timeout_s,
        watchdog_bridge_s=section.watchdog_bridge_s,
        endstop_angles_rad=section.endstop_angles_rad,
    )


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


def _simavr(section: AvrRobotSection, robot: SimRobot, clock: Callable[[], float]) -> PortedDevice:
    build = Path(section.firmware_build) if section.firmware_build else None
    return SimavrFirmware(robot, clock, build)


register_robot(
    RobotDriver(
        kind="avr",
        section=AvrRobotSection,
        status=SerialRobotStatus,
        open=_open,
        emulator=RobotEmulator(start=_simavr, status=SimavrStatus, rig_id="avr"),
    )
)
