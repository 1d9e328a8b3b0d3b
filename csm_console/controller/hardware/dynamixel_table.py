"""ROBOTIS Dynamixel X-series servos (Protocol 2.0) in velocity mode: the control-table
subset the console uses, its units, and the joint mapping (encoder ticks ↔ the model's θ).

Addresses and units are those of the X-series control table (e.g. XM430-W350; the same
for XM/XH/XW 430 and 540): 4096 ticks per revolution of the output horn, 0.229 rev/min
per velocity unit, 20 ms per Bus Watchdog unit. Pure definitions and functions: the
driver (:mod:`csm_console.controller.hardware.dynamixel_robot`) and the bus emulator
(:mod:`csm_console.controller.sim.dynamixel_bus`) both use them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntFlag

from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.math.validation import require_numbers

__all__ = [
    "ADDR",
    "BAUD_RATE_CODES",
    "BUS_WATCHDOG_UNIT_S",
    "READ_BLOCK",
    "READ_BLOCK_SIZE",
    "TICKS_PER_REV",
    "VELOCITY_MODE",
    "VELOCITY_UNIT_RAD_S",
    "HardwareError",
    "JointConfig",
    "ReadBlock",
    "configuration_steps",
    "decode_read_block",
    "hardware_error_text",
    "le_bytes",
    "to_signed",
    "to_unsigned",
]

TICKS_PER_REV = 4096
"""Present Position counts per revolution of the horn (0.088°/tick)."""

VELOCITY_UNIT_RAD_S = 0.229 * 2.0 * math.pi / 60.0
"""One unit of Goal/Present Velocity and Velocity Limit: 0.229 rev/min ≈ 0.02398 rad/s."""

BUS_WATCHDOG_UNIT_S = 0.020
"""One unit of Bus Watchdog (98): 20 ms (1…127 activates it, −1 = tripped, 0 clears)."""


class ADDR:
    """Control-table addresses (bytes) and their sizes, X series, Protocol 2.0.

    EEPROM area (0…63): written only while Torque Enable is 0. RAM area: from 64.
    """

    MODEL_NUMBER = 0  # 2 B, read-only (1020 = XM430-W350)
    FIRMWARE_VERSION = 6  # 1 B, read-only
    ID = 7  # 1 B
    BAUD_RATE = 8  # 1 B: 1 = 57600, 3 = 1 M, 4 = 2 M, 5 = 3 M, 6 = 4 Mbit/s
    RETURN_DELAY_TIME = 9  # 1 B, unit 2 µs (factory 250 = 500 µs)
    OPERATING_MODE = 11  # 1 B: 1 = velocity control
    VELOCITY_LIMIT = 44  # 4 B, velocity units
    MAX_POSITION_LIMIT = 48  # 4 B, ticks (used in position control mode only)
    MIN_POSITION_LIMIT = 52  # 4 B, ticks (used in position control mode only)
    TORQUE_ENABLE = 64  # 1 B
    STATUS_RETURN_LEVEL = 68  # 1 B: 2 = a status packet for every instruction
    HARDWARE_ERROR_STATUS = 70  # 1 B, read-only, see HardwareError
    BUS_WATCHDOG = 98  # 1 B, signed, 20 ms units
    GOAL_VELOCITY = 104  # 4 B, signed, velocity units
    MOVING = 122  # 1 B, read-only
    PRESENT_VELOCITY = 128  # 4 B, signed, velocity units, read-only
    PRESENT_POSITION = 132  # 4 B, signed, ticks (multi-turn in velocity mode), read-only
    PRESENT_INPUT_VOLTAGE = 144  # 2 B, 0.1 V, read-only
    PRESENT_TEMPERATURE = 146  # 1 B, °C, read-only
    INDIRECT_ADDRESS_1 = 168  # 2 B each: Indirect Address n at 168 + 2(n − 1)
    INDIRECT_DATA_1 = 224  # 1 B each: Indirect Data n at 224 + (n − 1)


VELOCITY_MODE = 1
"""Operating Mode (11) value of velocity control."""

BAUD_RATE_CODES = {57_600: 1, 115_200: 2, 1_000_000: 3, 2_000_000: 4, 3_000_000: 5, 4_000_000: 6}
"""Baud Rate (8) register value of each line rate, bit/s."""

READ_BLOCK: tuple[tuple[int, int], ...] = (
    (ADDR.HARDWARE_ERROR_STATUS, 1),
    (ADDR.TORQUE_ENABLE, 1),
    (ADDR.BUS_WATCHDOG, 1),
    (ADDR.PRESENT_VELOCITY, 4),
    (ADDR.PRESENT_POSITION, 4),
)
"""(address, size) of what one sync read fetches per servo, mapped through the indirect
addresses into one contiguous block at Indirect Data 1."""

READ_BLOCK_SIZE = sum(size for _, size in READ_BLOCK)
"""Bytes per servo of the per-cycle sync read (11)."""


class HardwareError(IntFlag):
    """Hardware Error Status (70) bits. Any of them turns the torque off; only a REBOOT
    clears them. A status packet's error byte carries 0x80 (alert) meanwhile."""

    INPUT_VOLTAGE = 0x01
    OVERHEATING = 0x04
    MOTOR_ENCODER = 0x08
    ELECTRICAL_SHOCK = 0x10
    OVERLOAD = 0x20


_ERROR_TEXT = {
    HardwareError.INPUT_VOLTAGE: "input voltage out of range",
    HardwareError.OVERHEATING: "overheating",
    HardwareError.MOTOR_ENCODER: "motor encoder malfunction",
    HardwareError.ELECTRICAL_SHOCK: "electrical shock or insufficient power",
    HardwareError.OVERLOAD: "overload",
}


def hardware_error_text(bits: int) -> str:
    """The errors of a Hardware Error Status value, e.g. ``"overload, overheating"``
    (``""`` for 0; unknown bits are named by value)."""
    names = [text for flag, text in _ERROR_TEXT.items() if bits & flag]
    unknown = bits & ~sum(_ERROR_TEXT) & 0xFF
    if unknown:
        names.append(f"unknown error bits 0x{unknown:02x}")
    return ", ".join(names)


def to_signed(value: int, size: int) -> int:
    """A ``size``-byte two's-complement register value as a Python int."""
    bits = 8 * size
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >= 1 << (bits - 1) else value


def to_unsigned(value: int, size: int) -> int:
    """A Python int as a ``size``-byte two's-complement register value."""
    return value & ((1 << (8 * size)) - 1)


def le_bytes(value: int, size: int) -> list[int]:
    """A register value as the ``size`` little-endian bytes of a write (two's complement
    for a negative ``value``)."""
    return list(to_unsigned(value, size).to_bytes(size, "little"))


@dataclass(frozen=True)
class ReadBlock:
    """One servo's part of the per-cycle sync read (registers, raw units).

    Attributes:
        hardware_error: Hardware Error Status bits (:class:`HardwareError`).
        torque_enabled: Torque Enable.
        bus_watchdog: Bus Watchdog, 20 ms units (−1: tripped).
        velocity: Present Velocity, velocity units (signed).
        position: Present Position, ticks (signed, multi-turn).
    """

    hardware_error: int
    torque_enabled: bool
    bus_watchdog: int
    velocity: int
    position: int


def decode_read_block(data: bytes) -> ReadBlock:
    """Decode the :data:`READ_BLOCK` bytes of one servo (little-endian registers)."""
    if len(data) != READ_BLOCK_SIZE:
        raise ValueError(f"a read block has {READ_BLOCK_SIZE} bytes; got {len(data)}")
    return ReadBlock(
        hardware_error=data[0],
        torque_enabled=bool(data[1]),
        bus_watchdog=to_signed(data[2], 1),
        velocity=to_signed(int.from_bytes(data[3:7], "little"), 4),
        position=to_signed(int.from_bytes(data[7:11], "little"), 4),
    )


@dataclass(frozen=True)
class JointConfig:
    """One arm's servo and how its encoder maps onto the model's joint angle θ_i1.

    θ = sign · (ticks − zero_ticks) · 2π / (4096 · gear_ratio)

    Attributes:
        id: Dynamixel ID on the bus (0…252).
        sign: +1 or −1: whether the servo's positive (CCW) rotation raises θ.
        gear_ratio: horn revolutions per revolution of the arm (1 for a direct drive).
        zero_ticks: Present Position at θ = 0 (arm horizontal), ticks.
        max_speed_rad_s: joint speed limit, rad/s; written to Velocity Limit (44) and
            saturates every command.
        limits_rad: (min, max) joint angle, rad; written to Min/Max Position Limit
            (52/48). The servo uses those only in position mode: in velocity mode the
            driver refuses commands that drive a joint further past them.
    """

    id: int
    sign: int = 1
    gear_ratio: float = 1.0
    zero_ticks: int = 2048
    max_speed_rad_s: float = DriveLimits.max_joint_speed
    limits_rad: tuple[float, float] = DriveLimits.joint_limits

    def __post_init__(self) -> None:
        require_numbers(self, positive=("gear_ratio", "max_speed_rad_s"))
        if not 0 <= self.id <= 252:
            raise ValueError(f"JointConfig.id must be 0…252; got {self.id}")
        if self.sign not in (1, -1):
            raise ValueError(f"JointConfig.sign must be +1 or -1; got {self.sign}")
        lo, hi = self.limits_rad
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"JointConfig.limits_rad must be (min, max); got {self.limits_rad}")
        if self.velocity_limit_units() > 1023:  # the X series' range of Velocity Limit
            raise ValueError(
                f"JointConfig.max_speed_rad_s {self.max_speed_rad_s} × gear ratio "
                f"{self.gear_ratio} exceeds the servo's velocity range (1023 units)"
            )

    @property
    def rad_per_tick(self) -> float:
        """Joint angle per encoder tick, rad."""
        return 2.0 * math.pi / (TICKS_PER_REV * self.gear_ratio)

    def theta(self, ticks: int) -> float:
        """Joint angle θ (rad) of a Present Position (ticks)."""
        return self.sign * (ticks - self.zero_ticks) * self.rad_per_tick

    def ticks(self, theta: float) -> int:
        """Present Position (ticks, rounded) of a joint angle θ (rad)."""
        return self.zero_ticks + round(self.sign * theta / self.rad_per_tick)

    def omega(self, units: int) -> float:
        """Joint velocity (rad/s) of a Present Velocity (velocity units)."""
        return self.sign * units * VELOCITY_UNIT_RAD_S / self.gear_ratio

    def velocity_units(self, q_dot: float) -> int:
        """Goal Velocity (units, rounded, within ±Velocity Limit) of a joint velocity
        q̇ (rad/s)."""
        units = round(self.sign * q_dot * self.gear_ratio / VELOCITY_UNIT_RAD_S)
        lim = self.velocity_limit_units()
        return max(-lim, min(lim, units))

    def velocity_limit_units(self) -> int:
        """Velocity Limit (44) of ``max_speed_rad_s``, units (rounded down)."""
        return math.floor(self.max_speed_rad_s * self.gear_ratio / VELOCITY_UNIT_RAD_S)

    def position_limit_ticks(self) -> tuple[int, int]:
        """(Min, Max) Position Limit of ``limits_rad``, ticks."""
        a, b = (self.ticks(v) for v in self.limits_rad)
        return min(a, b), max(a, b)


def configuration_steps(
    joint: JointConfig, return_delay_s: float, watchdog_units: int
) -> list[tuple[str, int, list[int]]]:
    """The writes that configure one servo for the driver, in order: (register name,
    address, bytes).

    Torque off first (the EEPROM registers, addresses below Torque Enable, are writable
    only then), then Return Delay Time (``return_delay_s``, s, in 2 µs units), velocity
    mode, the joint's velocity and position limits (clipped to one turn of ticks), the
    indirect addresses of :data:`READ_BLOCK`, Goal Velocity 0, and the Bus Watchdog
    (``watchdog_units`` × 20 ms), cleared first so that a tripped one is reset.
    """
    lo, hi = joint.position_limit_ticks()
    lo, hi = max(0, lo), min(TICKS_PER_REV - 1, hi)  # the registers' range
    indirect: list[int] = []
    for addr, size in READ_BLOCK:
        for b in range(size):
            indirect += le_bytes(addr + b, 2)
    return [
        ("Torque Enable", ADDR.TORQUE_ENABLE, [0]),
        ("Return Delay Time", ADDR.RETURN_DELAY_TIME, [round(return_delay_s / 2e-6)]),
        ("Operating Mode", ADDR.OPERATING_MODE, [VELOCITY_MODE]),
        ("Velocity Limit", ADDR.VELOCITY_LIMIT, le_bytes(joint.velocity_limit_units(), 4)),
        ("Max Position Limit", ADDR.MAX_POSITION_LIMIT, le_bytes(hi, 4)),
        ("Min Position Limit", ADDR.MIN_POSITION_LIMIT, le_bytes(lo, 4)),
        ("Indirect Address 1…11", ADDR.INDIRECT_ADDRESS_1, indirect),
        ("Bus Watchdog (clear)", ADDR.BUS_WATCHDOG, [0]),
        ("Goal Velocity", ADDR.GOAL_VELOCITY, le_bytes(0, 4)),
        ("Bus Watchdog", ADDR.BUS_WATCHDOG, [watchdog_units]),
    ]
