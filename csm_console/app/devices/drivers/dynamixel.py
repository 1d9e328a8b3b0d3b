"""Three Dynamixel X-series servos in velocity mode (docs/hardware-dynamixel.md):
``[robot] kind = "dynamixel"``
(:class:`~csm_console.controller.hardware.dynamixel_robot.DynamixelRobot`, imported when
one is built: it needs pyserial); on an emulator rig the emulated servos
(:class:`~csm_console.controller.sim.dynamixel_bus.DynamixelBus`) answer the official SDK
on a pty."""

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
    Section,
    StatusModel,
    register_robot,
)
from csm_console.controller.hardware.dynamixel_table import JointConfig
from csm_console.controller.sim.dynamixel_bus import BusConfig, DynamixelBus
from csm_console.controller.sim.robot import SimRobot

__all__ = [
    "DynamixelBusStatus",
    "DynamixelJointSection",
    "DynamixelRobotSection",
    "DynamixelRobotStatus",
]


class DynamixelJointSection(Section):
    """One arm's Dynamixel servo (csm_console.controller.hardware.dynamixel_table.JointConfig)."""

    id: int = Field(ge=0, le=252, description="Dynamixel ID")
    sign: Literal[1, -1] = Field(1, description="+1 if the servo's CCW rotation raises θ")
    gear_ratio: Positive = Field(1.0, description="horn revolutions per arm revolution")
    zero_ticks: int = Field(2048, description="Present Position at θ = 0 (arm horizontal)")
    max_speed_rad_s: Positive | None = Field(
        None, le=20.0, description="Velocity Limit; default [robot] max_joint_speed_rad_s"
    )
    limits_rad: tuple[float, float] | None = Field(
        None, description="Min/Max Position Limit; default [robot] joint_limits_rad"
    )


class DynamixelRobotSection(RobotSection):
    """The ``[robot]`` table of three Dynamixel servos."""

    kind: Literal["dynamixel"] = Field(
        description="dynamixel: three X-series servos in velocity mode "
        "(docs/hardware-dynamixel.md)",
    )
    joints: list[DynamixelJointSection] = Field(
        default_factory=list, max_length=3, description="dynamixel: the three servos (IDs 1-3)"
    )
    bus_period_s: Positive = Field(0.01, le=0.1, description="dynamixel: longest bus cycle")
    bus_watchdog_s: Positive = Field(
        0.1, le=2.54, description="dynamixel: Bus Watchdog, a multiple of 20 ms"
    )
    return_delay_us: float = Field(
        0.0, ge=0, le=508, allow_inf_nan=False, description="dynamixel: Return Delay Time"
    )

    def check(self) -> None:
        servo_ids = [j.id for j in self.joints]
        if servo_ids and (len(servo_ids) != 3 or len(set(servo_ids)) != 3):
            raise ValueError(
                f"[[robot.joints]] must be three servos with distinct IDs; {servo_ids}"
            )
        units = self.bus_watchdog_s / 0.02
        if abs(units - round(units)) > 1e-9:
            raise ValueError("[robot] bus_watchdog_s must be a multiple of 0.02 s")

    def joint_configs(self) -> tuple[JointConfig, ...]:
        """The servos (default IDs 1, 2, 3, direct drive, zero at 2048 ticks)."""
        given = self.joints or [DynamixelJointSection(id=i) for i in (1, 2, 3)]
        return tuple(
            JointConfig(
                id=j.id,
                sign=j.sign,
                gear_ratio=j.gear_ratio,
                zero_ticks=j.zero_ticks,
                max_speed_rad_s=j.max_speed_rad_s or self.max_joint_speed_rad_s,
                limits_rad=j.limits_rad or self.joint_limits_rad,
            )
            for j in given
        )


class DynamixelJointStatus(StatusModel):
    """One servo as the newest sync read left it (null before the first)."""

    joint: int
    id: int
    model: int | None
    torque: bool | None
    hardware_error: int | None
    hardware_error_text: str | None
    bus_watchdog: int | None
    theta_rad: float | None
    omega_rad_s: float | None


class BusTimeStatus(StatusModel):
    """The recent bus cycles' durations (sync write + sync read), ms."""

    last: float | None
    mean: float | None
    max: float | None


class DynamixelRobotStatus(StatusModel):
    """The bus's counters and each servo's state
    (:meth:`~csm_console.controller.hardware.dynamixel_robot.DynamixelRobot.status`)."""

    url: str
    baudrate: int
    connected: bool = Field(description="a successful sync read within link_timeout_s")
    link_error: str | None = Field(description="why the link is down (null: up)")
    link_losses: int
    reconnects: int
    enabled: bool
    fault: str | None
    joints: list[DynamixelJointStatus]
    reads: int
    read_failures: int
    timeouts: int
    crc_errors: int
    retries: int
    tx_failures: int
    writes: int
    commands_sent: int
    commands_stale: int
    limit_holds: int
    reboots: int
    watchdog_trips: int
    max_cycle_gap_ms: float
    last_error: str | None
    bus_time_ms: BusTimeStatus
    last_read_age_s: float | None


class EmulatedServoStatus(StatusModel):
    """One emulated servo."""

    id: int
    torque: bool
    hardware_error: int
    bus_watchdog: int
    silent: bool
    watchdog_trips: int


class DynamixelBusStatus(StatusModel):
    """The emulated bus's counters
    (:meth:`~csm_console.controller.sim.dynamixel_bus.DynamixelBus.status`)."""

    packets_received: int
    status_sent: int
    rx_crc_errors: int
    rx_framing_errors: int
    corrupted_sent: int
    attached: bool
    servos: list[EmulatedServoStatus]


def _open(section: DynamixelRobotSection, url: str) -> Drive:
    # the driver imports pyserial (termios, fcntl): only when one is built
    from csm_console.controller.hardware.dynamixel_robot import DynamixelRobot

    return DynamixelRobot(
        url,
        section.joint_configs(),
        baudrate=section.baudrate,
        bus_period_s=section.bus_period_s,
        bus_watchdog_s=section.bus_watchdog_s,
        link_timeout_s=section.link_timeout_s,
        return_delay_s=section.return_delay_us * 1e-6,
    )


def _emulate(
    section: DynamixelRobotSection, robot: SimRobot, clock: Callable[[], float]
) -> EmulatedDevice:
    return DynamixelBus(
        robot, section.joint_configs(), config=BusConfig(baudrate=section.baudrate), clock=clock
    )


register_robot(
    RobotDriver(
        kind="dynamixel",
        section=DynamixelRobotSection,
        status=DynamixelRobotStatus,
        open=_open,
        emulator=RobotEmulator(
            start=_emulate, status=DynamixelBusStatus, rig_id="dynamixel-emulator"
        ),
    )
)
