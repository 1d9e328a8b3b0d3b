"""The firmware emulator's parameters (:class:`FirmwareConfig`) and its state
(:class:`FirmwareState`): the power-on state, the drives' enable and fault, the latched
flags, the command being applied, the counters and the status they make. The protocol's
handling and the safety rules are :mod:`csm_console.controller.sim.firmware_rules`, the
emulator's loop :class:`~csm_console.controller.sim.firmware.FirmwareEmulator`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from csm_console.controller.hardware.protocol import (
    FaultCode,
    FrameDecoder,
    StatusFlags,
)
from csm_console.controller.math.validation import require_numbers
from csm_console.controller.sim.device import EmulatedDevice
from csm_console.controller.sim.links import Stream
from csm_console.controller.sim.robot import SimRobot

__all__ = ["FirmwareConfig", "FirmwareState"]


@dataclass(frozen=True)
class FirmwareConfig:
    """Firmware parameters.

    Attributes:
        telemetry_hz: TELEMETRY rate, Hz.
        watchdog_s: longest gap between valid commands/heartbeats while enabled, s.
        command_timeout_s: a velocity command is applied for at most this long, s.
        max_command_age_s: refuse commands whose host time stamp is this much older
            than the freshest one seen (after removing the clock offset), s.
        clock_drift_allowance: how fast the estimated host→firmware delay may grow
            (relative clock drift tolerated), s/s.
        limit_margin_rad: soft limits this far inside the joint limits, rad.
        standstill_rad_s: joints slower than this count as stopped, rad/s.
        tick_s: control tick, s (the emulator sleeps at most this long).
        firmware_version: reported in HELLO_ACK (≤ 16 UTF-8 bytes).
        endstop_rad: the true joint angle at which each joint's endstop triggers, rad
            (the firmware's ``FW_ENDSTOP_ANGLE_RAD``: between the soft and the hard
            limit).
        homing_speed_rad_s: homing's seek and back-off speed, rad/s.
        homing_backoff_rad: how far below its endstop a homed joint waits, rad.
        homing_max_travel_rad: homing fails when a joint travels this far without
            finding its endstop, rad.
        homing_timeout_s: homing fails when it takes longer, s.
    """

    telemetry_hz: float = 250.0
    watchdog_s: float = 0.100
    command_timeout_s: float = 0.100
    max_command_age_s: float = 0.100
    clock_drift_allowance: float = 1e-3
    limit_margin_rad: float = 0.10
    standstill_rad_s: float = 0.01
    tick_s: float = 0.001
    firmware_version: str = "csm-emu 0.1.0"
    endstop_rad: float = 1.70
    homing_speed_rad_s: float = 0.2
    homing_backoff_rad: float = 0.15
    homing_max_travel_rad: float = 3.5
    homing_timeout_s: float = 30.0

    def __post_init__(self) -> None:
        require_numbers(
            self,
            positive=(
                "telemetry_hz",
                "watchdog_s",
                "command_timeout_s",
                "max_command_age_s",
                "standstill_rad_s",
                "tick_s",
                "homing_speed_rad_s",
                "homing_backoff_rad",
                "homing_max_travel_rad",
                "homing_timeout_s",
            ),
            non_negative=("clock_drift_allowance", "limit_margin_rad"),
        )
        if len(self.firmware_version.encode("utf-8")) > 16:
            raise ValueError("FirmwareConfig.firmware_version must be at most 16 bytes")
        if self.watchdog_s * 1000 > 0xFFFF or self.telemetry_hz > 0xFFFF:
            raise ValueError("FirmwareConfig: watchdog_s or telemetry_hz out of range")


class FirmwareState(EmulatedDevice):
    """The firmware's state on a :class:`SimRobot`, guarded by ``lock``. Its arguments
    are :class:`~csm_console.controller.sim.firmware.FirmwareEmulator`'s."""

    def __init__(
        self,
        robot: SimRobot,
        stream: Stream | None = None,
        *,
        config: FirmwareConfig | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        super().__init__(robot, stream, clock)
        self.config = config or FirmwareConfig()
        self._period = 1.0 / self.config.telemetry_hz
        self.trips: list[tuple[float, FaultCode]] = []
        """(firmware time, fault) of every category-1 stop, across restarts."""
        self._boot(self.robot.t, first=True)

    def _boot(self, t: float, *, first: bool) -> None:
        """Power-on state: disabled, no session, counters and sequence numbers at 0."""
        self._t_boot = t
        self._down_until = -math.inf
        self._decoder = FrameDecoder()
        self._tx_seq = 0
        self._session = False
        self._enabled = False
        self._fault = FaultCode.NONE if first else FaultCode.RESET
        self._latched = StatusFlags(0) if first else StatusFlags.FAULT
        self._stopping = False
        # drives off at power-on, whatever the robot was doing (a previous firmware may
        # have left it moving): command zero unconditionally
        self._command: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.robot.command(self._command, max(t, self.robot.t))
        self._t_command = -math.inf
        self._t_alive = -math.inf
        self._last_cmd_seq: int | None = None
        self._last_cmd_host_us = 0
        self._delay_us: float | None = None  # best (smallest) host→firmware stamp offset
        self._t_delay = t
        self._next_telemetry = t
        # homing (csm_console.controller.sim.firmware_homing)
        self._homing: str | None = None  # None, "seek" or "backoff"
        self._homed = False
        self._zero = [0.0, 0.0, 0.0]  # added to the encoders by homing, rad
        self._home_endstop = (0.0, 0.0, 0.0)  # the host's encoder angles at the endstops
        self._home_start = (0.0, 0.0, 0.0)  # true angles where the seek started, rad
        self._home_t0 = t
        self._found: set[int] = set()
        self.rejected_commands = 0
        self.late_commands = 0
        self.accepted_commands = 0
        self.telemetry_sent = 0
        self.tx_dropped = 0

    @property
    def enabled(self) -> bool:
        with self.lock:
            return self._enabled

    @property
    def fault(self) -> FaultCode:
        with self.lock:
            return self._fault

    @property
    def applied_command(self) -> tuple[float, float, float]:
        """The joint velocities being applied now, rad/s."""
        with self.lock:
            return self._command

    def flags(self) -> StatusFlags:
        """The TELEMETRY flags now."""
        with self.lock:
            f = StatusFlags(self._latched)
            if self._enabled:
                f |= StatusFlags.ENABLED
            if self._moving():
                f |= StatusFlags.MOVING
            if self._stopping:
                f |= StatusFlags.STOPPING
            if not self._session:
                f |= StatusFlags.NO_SESSION
            if self._homing is not None:
                f |= StatusFlags.HOMING
            if self._homed:
                f |= StatusFlags.HOMED
            return f | StatusFlags.CAN_HOME

    def _apply(self, q_dot: tuple[float, float, float], t: float) -> None:
        """Command the robot's joints from ``t`` (rad/s), if the command changed."""
        if q_dot != self._command:
            self._command = q_dot
            self.robot.command(q_dot, t)

    def _moving(self) -> bool:
        return bool(np.max(np.abs(self.robot.omega)) > self.config.standstill_rad_s)

    def status(self) -> dict[str, object]:
        """Counters and state, for tests and the CLI."""
        with self.lock:
            return {
                "session": self._session,
                "enabled": self._enabled,
                "fault": self._fault.name,
                "flags": int(self.flags()),
                "command": self._command,
                "accepted_commands": self.accepted_commands,
                "rejected_commands": self.rejected_commands,
                "late_commands": self.late_commands,
                "rx_crc_errors": self._decoder.crc_errors,
                "rx_framing_errors": self._decoder.framing_errors,
                "telemetry_sent": self.telemetry_sent,
                "tx_dropped": self.tx_dropped,
                "attached": self._link is not None,
            }
