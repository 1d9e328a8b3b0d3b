"""A Dynamixel Protocol 2.0 bus emulator: three X-series servos in velocity mode on one
half-duplex bus, driving the joints of a :class:`~csm_console.controller.sim.robot.SimRobot` in real
time, over a pty, a TCP socket or any byte stream.

What it speaks (ROBOTIS e-Manual, "Protocol 2.0"):

* Protocol 2.0 packets (:mod:`csm_console.controller.sim.dynamixel_packets`: header, stuffing,
  CRC-16);
* PING (also broadcast), READ, WRITE, SYNC READ, SYNC WRITE and REBOOT; status packets
  (instruction 0x55) carry the error byte: 1 result fail, 2 instruction, 3 CRC,
  4 data range, 5 data length, 6 data limit, 7 access, plus 0x80 (alert) while a
  hardware error is latched;
* a control-table subset: model number, firmware version, ID, return delay time,
  operating mode, velocity limit, min/max position limit, torque enable, status return
  level, hardware error status, bus watchdog, goal velocity, moving, present velocity and
  position, input voltage, temperature, and the indirect addresses/data;
* EEPROM addresses (< 64) only while the torque is off; read-only addresses refuse writes;
* the Bus Watchdog: a servo with torque on that receives no instruction for its watchdog
  time stops (goal velocity 0), reads −1 in Bus Watchdog and refuses goal writes (data
  range error) until Bus Watchdog is written 0;
* a hardware error bit turns the torque off; only REBOOT clears it;
* bus timing: each instruction and status packet takes its wire time at ``baudrate``
  (10 bits a byte) and each servo waits its Return Delay Time before answering.

Fault injection for tests: :meth:`DynamixelBus.inject_hardware_error` (e.g. overload),
:meth:`DynamixelBus.set_silent` (a servo that stops answering),
:meth:`DynamixelBus.corrupt_next_status` (a corrupted byte in a status packet).

Only velocity control (Operating Mode 1) moves a joint; other modes hold it still.
``csm-console emulate-dynamixel --pty`` serves one on a pseudo-terminal
(:mod:`csm_console.controller.sim.dynamixel_servers`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from csm_console.controller.hardware.dynamixel_table import (
    ADDR,
    BUS_WATCHDOG_UNIT_S,
    VELOCITY_MODE,
    VELOCITY_UNIT_RAD_S,
    JointConfig,
    to_signed,
    to_unsigned,
)
from csm_console.controller.math.validation import require_numbers
from csm_console.controller.sim.device import EmulatedDevice
from csm_console.controller.sim.dynamixel_packets import (
    ALERT,
    BROADCAST_ID,
    Instruction,
    Packet,
    PacketDecoder,
    StatusError,
    status_packet,
)
from csm_console.controller.sim.links import Stream
from csm_console.controller.sim.robot import SimRobot

__all__ = ["DEFAULT_JOINTS", "BusConfig", "DynamixelBus", "default_bus"]

# --- servos ------------------------------------------------------------------------------

_TABLE_SIZE = 662
_READ_ONLY = ((0, 7), (70, 71), (120, 168))  # [start, end) ranges
_N_INDIRECT = 28


@dataclass(frozen=True)
class BusConfig:
    """Bus and servo parameters.

    Attributes:
        baudrate: line rate, bit/s (wire time = 10 bits a byte).
        wire_timing: emulate the wire time and Return Delay Time (else answer at once).
        model_number: Model Number (0) of every servo (1020: XM430-W350).
        firmware_version: Firmware Version (6).
        return_delay_units: Return Delay Time (9) at power-on, 2 µs units (factory 250).
        reboot_s: how long a servo is silent after REBOOT, s.
        tick_s: supervision period (watchdog, dynamics), s.
    """

    baudrate: int = 1_000_000
    wire_timing: bool = True
    model_number: int = 1020
    firmware_version: int = 46
    return_delay_units: int = 250
    reboot_s: float = 0.05
    tick_s: float = 0.002

    def __post_init__(self) -> None:
        require_numbers(self, positive=("baudrate", "tick_s"), non_negative=("reboot_s",))
        if not 0 <= self.return_delay_units <= 254:
            raise ValueError("BusConfig.return_delay_units must be 0…254")


class _Servo:
    """One servo's control table and latched state (the bus holds the lock)."""

    def __init__(self, joint: JointConfig, config: BusConfig) -> None:
        self.joint = joint
        self.config = config
        self.table = bytearray(_TABLE_SIZE)
        self.silent = False
        self.down_until = -math.inf  # rebooting
        self.last_rx = -math.inf
        self.watchdog_trips: list[float] = []
        self.power_on(eeprom=True)

    def power_on(self, *, eeprom: bool) -> None:
        """Power-on (or reboot) state; EEPROM survives a reboot."""
        ram = bytearray(_TABLE_SIZE - 64)
        if eeprom:
            t = self.table
            t[0:2] = self.config.model_number.to_bytes(2, "little")
            t[ADDR.FIRMWARE_VERSION] = self.config.firmware_version
            t[ADDR.ID] = self.joint.id
            t[ADDR.BAUD_RATE] = 3
            t[ADDR.RETURN_DELAY_TIME] = self.config.return_delay_units
            t[ADDR.OPERATING_MODE] = 3  # position mode, as shipped
            self._put(ADDR.VELOCITY_LIMIT, 4, 200)
            self._put(ADDR.MAX_POSITION_LIMIT, 4, 4095)
            self._put(ADDR.MIN_POSITION_LIMIT, 4, 0)
        self.table[64:] = ram
        self.table[ADDR.STATUS_RETURN_LEVEL] = 2
        for n in range(_N_INDIRECT):  # Indirect Address n points at Indirect Data n
            self._put(ADDR.INDIRECT_ADDRESS_1 + 2 * n, 2, ADDR.INDIRECT_DATA_1 + n)
        self._put(ADDR.PRESENT_INPUT_VOLTAGE, 2, 120)
        self.table[ADDR.PRESENT_TEMPERATURE] = 35

    @property
    def id(self) -> int:
        return self.table[ADDR.ID]

    def _get(self, addr: int, size: int) -> int:
        return int.from_bytes(self.table[addr : addr + size], "little")

    def _put(self, addr: int, size: int, value: int) -> None:
        self.table[addr : addr + size] = to_unsigned(value, size).to_bytes(size, "little")

    @property
    def torque(self) -> bool:
        return bool(self.table[ADDR.TORQUE_ENABLE])

    @property
    def hardware_error(self) -> int:
        return self.table[ADDR.HARDWARE_ERROR_STATUS]

    @property
    def watchdog(self) -> int:
        return to_signed(self.table[ADDR.BUS_WATCHDOG], 1)

    def goal_rad_s(self) -> float:
        """The joint velocity the servo drives, rad/s (0 unless torque on in velocity
        mode)."""
        if not self.torque or self.table[ADDR.OPERATING_MODE] != VELOCITY_MODE:
            return 0.0
        return self.joint.omega(to_signed(self._get(ADDR.GOAL_VELOCITY, 4), 4))

    def error_byte(self, code: StatusError) -> int:
        return int(code) | (ALERT if self.hardware_error else 0)

    def refresh(self, theta_reading: float, omega: float) -> None:
        """Present Position/Velocity/Moving from the joint (encoder reading θ, rad; ω,
        rad/s)."""
        j = self.joint
        self._put(ADDR.PRESENT_POSITION, 4, j.ticks(theta_reading))
        units = round(j.sign * omega * j.gear_ratio / VELOCITY_UNIT_RAD_S)
        self._put(ADDR.PRESENT_VELOCITY, 4, units)
        self.table[ADDR.MOVING] = 1 if abs(units) > 1 else 0

    def _resolve(self, addr: int) -> int:
        """Indirect Data n reads/writes the address held by Indirect Address n."""
        n = addr - ADDR.INDIRECT_DATA_1
        if 0 <= n < _N_INDIRECT:
            target = self._get(ADDR.INDIRECT_ADDRESS_1 + 2 * n, 2)
            if target != addr and 0 <= target < _TABLE_SIZE:
                return target
        return addr

    def read(self, addr: int, size: int) -> tuple[StatusError, bytes]:
        if size < 1 or addr < 0 or addr + size > _TABLE_SIZE:
            return StatusError.ACCESS, b""
        return StatusError.NONE, bytes(
            self.table[self._resolve(a)] for a in range(addr, addr + size)
        )

    def write(self, addr: int, data: bytes) -> StatusError:
        """Write ``data`` at ``addr`` with the servo's access rules (all or nothing)."""
        if not data or addr < 0 or addr + len(data) > _TABLE_SIZE:
            return StatusError.ACCESS
        targets = [self._resolve(a) for a in range(addr, addr + len(data))]
        for a in targets:
            if any(lo <= a < hi for lo, hi in _READ_ONLY):
                return StatusError.ACCESS
            if a < 64 and self.torque:
                return StatusError.ACCESS
        new = dict(zip(targets, data, strict=True))
        goal = range(ADDR.GOAL_VELOCITY, ADDR.GOAL_VELOCITY + 4)
        if any(a in goal for a in targets):
            if self.watchdog == -1:
                return StatusError.DATA_RANGE
            raw = bytes(new.get(a, self.table[a]) for a in goal)
            units = to_signed(int.from_bytes(raw, "little"), 4)
            if abs(units) > self._get(ADDR.VELOCITY_LIMIT, 4):
                return StatusError.DATA_LIMIT
        if ADDR.TORQUE_ENABLE in new and new[ADDR.TORQUE_ENABLE] not in (0, 1):
            return StatusError.DATA_RANGE
        if ADDR.TORQUE_ENABLE in new and new[ADDR.TORQUE_ENABLE] and self.hardware_error:
            return StatusError.RESULT_FAIL  # only a reboot re-enables after a shutdown
        if ADDR.BUS_WATCHDOG in new:
            wd = to_signed(new[ADDR.BUS_WATCHDOG], 1)
            if wd < 0 or (self.watchdog == -1 and wd != 0):
                return StatusError.DATA_RANGE
        if ADDR.OPERATING_MODE in new and new[ADDR.OPERATING_MODE] not in (0, 1, 3, 4, 5, 16):
            return StatusError.DATA_RANGE
        for a, v in new.items():
            self.table[a] = v
        return StatusError.NONE

    def trip_watchdog(self, t: float) -> None:
        self._put(ADDR.GOAL_VELOCITY, 4, 0)
        self.table[ADDR.BUS_WATCHDOG] = 0xFF  # −1
        self.watchdog_trips.append(t)

    def fail(self, bits: int) -> None:
        """Latch hardware error bits: the torque goes off."""
        self.table[ADDR.HARDWARE_ERROR_STATUS] |= bits & 0xFF
        self.table[ADDR.TORQUE_ENABLE] = 0


# --- the bus -------------------------------------------------------------------------------


class DynamixelBus(EmulatedDevice):
    """Three emulated servos on one bus, driving ``robot``'s joints 0, 1, 2.

    Args:
        robot: the simulated robot; from :meth:`start` on only the bus thread advances it.
        joints: the three servos' IDs and encoder mappings (as the rig file gives them
            to the driver: the emulated robot is built as the rig file describes it).
        stream: the link to the host (or :meth:`attach` later).
        config: bus and servo parameters.
        clock: seconds, monotonic (default: ``robot.t`` at start + elapsed monotonic).

    Attributes:
        lock: held while the robot is advanced or read.
    """

    thread_name = "dynamixel-bus"

    def __init__(
        self,
        robot: SimRobot,
        joints: Sequence[JointConfig],
        stream: Stream | None = None,
        *,
        config: BusConfig | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        if len(joints) != 3 or len({j.id for j in joints}) != 3:
            raise ValueError("a Delta bus has three servos with distinct IDs")
        super().__init__(robot, stream, clock)
        self.config = config or BusConfig()
        self.servos = [_Servo(j, self.config) for j in joints]
        self._decoder = PacketDecoder()
        self._command = (0.0, 0.0, 0.0)
        self._corrupt = 0
        self.packets_received = 0
        self.status_sent = 0
        self.corrupted_sent = 0

    def _link_attached(self) -> None:
        with self.lock:
            self._decoder.reset()

    # -- fault injection ------------------------------------------------------------------

    def _servo(self, dxl_id: int) -> _Servo:
        for s in self.servos:
            if s.id == dxl_id:
                return s
        raise KeyError(f"no servo with ID {dxl_id}")

    def inject_hardware_error(self, dxl_id: int, bits: int) -> None:
        """Latch Hardware Error Status bits on a servo (its torque goes off)."""
        with self.lock:
            self._servo(dxl_id).fail(bits)
            self._update_command(self.now())

    def set_silent(self, dxl_id: int, silent: bool = True) -> None:
        """A servo that stops answering (and hearing): a cut cable, a dead servo."""
        with self.lock:
            self._servo(dxl_id).silent = silent

    def corrupt_next_status(self, count: int = 1) -> None:
        """Flip one byte of each of the next ``count`` status packets (after its CRC)."""
        with self.lock:
            self._corrupt += count

    def watchdog_trips(self, dxl_id: int) -> list[float]:
        """Times (bus clock, s) the servo's Bus Watchdog tripped."""
        with self.lock:
            return list(self._servo(dxl_id).watchdog_trips)

    def last_packet_time(self, dxl_id: int) -> float:
        """When (bus clock, s) the servo last received an instruction addressed to it."""
        with self.lock:
            return self._servo(dxl_id).last_rx

    def register(self, dxl_id: int, addr: int, size: int) -> int:
        """A register's raw (unsigned) value, for tests."""
        with self.lock:
            return self._servo(dxl_id)._get(addr, size)

    # -- the thread -----------------------------------------------------------------------

    def _run(self) -> None:
        tick = self.config.tick_s
        while not self._halt.is_set():
            with self._write_lock:
                link = self._link
            if link is None:
                time.sleep(tick)
                data: bytes | None = b""
            else:
                data = link.read(tick)
            t_rx = time.monotonic()
            if data is None:  # the peer closed the link
                self.detach()
                data = b""
            replies: list[bytes] = []
            wire_in = 0
            with self.lock:
                t = self.now()
                self.robot.advance_to(t)
                if data:  # what arrived while this thread waited counts as arrived now
                    self._refresh()
                    for packet in self._decoder.feed(data):
                        self.packets_received += 1
                        wire_in += packet.size
                        replies.extend(self._handle(packet, t))
                    self._update_command(t)
                self._supervise(t)
            if replies or wire_in:
                self._send(replies, t_rx, wire_in)

    def _send(self, replies: list[bytes], t_rx: float, wire_in: int) -> None:
        """Write the replies, each after the wire time and its servo's return delay."""
        cfg = self.config
        byte_s = 10.0 / cfg.baudrate
        due = t_rx + wire_in * byte_s
        for reply in replies:
            if cfg.wire_timing:
                due += self._return_delay_s(reply[4]) + len(reply) * byte_s
                _sleep_until(due)
            with self.lock:
                if self._corrupt:
                    self._corrupt -= 1
                    self.corrupted_sent += 1
                    b = bytearray(reply)
                    b[len(b) // 2] ^= 0x5A
                    reply = bytes(b)
            with self._write_lock:
                if self._link is not None:
                    self._link.write(reply)
            self.status_sent += 1

    def _return_delay_s(self, dxl_id: int) -> float:
        with self.lock:
            for s in self.servos:
                if s.id == dxl_id:
                    return s.table[ADDR.RETURN_DELAY_TIME] * 2e-6
        return 0.0

    def _alive(self, t: float) -> list[_Servo]:
        return [s for s in self.servos if not s.silent and t >= s.down_until]

    def _supervise(self, t: float) -> None:
        changed = False
        for s in self.servos:
            wd = s.watchdog
            if s.torque and wd > 0 and t - s.last_rx > wd * BUS_WATCHDOG_UNIT_S:
                s.trip_watchdog(t)
                changed = True
        if changed:
            self._update_command(t)

    def _refresh(self) -> None:
        """Present values of every servo from the robot now (before a packet)."""
        reading = self.robot.encoders_at(self.robot.t)
        omega = self.robot.omega
        for i, s in enumerate(self.servos):
            s.refresh(float(reading[i]), float(omega[i]))

    def _update_command(self, t: float) -> None:
        q = (self.servos[0].goal_rad_s(), self.servos[1].goal_rad_s(), self.servos[2].goal_rad_s())
        if q != self._command:
            self._command = q
            self.robot.command(q, t)

    def _handle(self, p: Packet, t: float) -> list[bytes]:
        alive = self._alive(t)
        by_id = {s.id: s for s in alive}
        inst = p.instruction
        if inst == Instruction.SYNC_READ or inst == Instruction.SYNC_WRITE:
            if p.id != BROADCAST_ID or len(p.params) < 4:
                return []
            addr = p.params[0] | p.params[1] << 8
            size = p.params[2] | p.params[3] << 8
            rest = p.params[4:]
            if inst == Instruction.SYNC_READ:
                out = []
                for dxl_id in rest:
                    s = by_id.get(dxl_id)
                    if s is None:
                        continue
                    s.last_rx = t
                    err, data = s.read(addr, size)
                    out.append(status_packet(s.id, s.error_byte(err), data))
                return out
            step = 1 + size
            for k in range(0, len(rest) - step + 1, step):
                s = by_id.get(rest[k])
                if s is not None:
                    s.last_rx = t
                    s.write(addr, rest[k + 1 : k + step])
            return []
        if p.id == BROADCAST_ID:
            targets = alive
        else:
            s_one = by_id.get(p.id)
            targets = [s_one] if s_one is not None else []
        out = []
        for s in targets:
            s.last_rx = t
            reply = self._handle_one(s, p, t)
            if reply is not None and (p.id != BROADCAST_ID or inst == Instruction.PING):
                out.append(reply)
        return out

    def _handle_one(self, s: _Servo, p: Packet, t: float) -> bytes | None:
        inst, params = p.instruction, p.params
        if inst == Instruction.PING:
            info = bytes(s.table[0:2]) + bytes([s.table[ADDR.FIRMWARE_VERSION]])
            return status_packet(s.id, s.error_byte(StatusError.NONE), info)
        if inst == Instruction.READ:
            if len(params) != 4:
                return status_packet(s.id, s.error_byte(StatusError.DATA_LENGTH))
            addr, size = params[0] | params[1] << 8, params[2] | params[3] << 8
            err, data = s.read(addr, size)
            return status_packet(s.id, s.error_byte(err), data)
        level = s.table[ADDR.STATUS_RETURN_LEVEL]
        if inst == Instruction.WRITE:
            if len(params) < 3:
                err = StatusError.DATA_LENGTH
            else:
                err = s.write(params[0] | params[1] << 8, params[2:])
            return status_packet(s.id, s.error_byte(err)) if level >= 2 else None
        if inst == Instruction.REBOOT:
            reply = status_packet(s.id, s.error_byte(StatusError.NONE))
            s.power_on(eeprom=False)
            s.down_until = t + self.config.reboot_s
            return reply
        return status_packet(s.id, s.error_byte(StatusError.INSTRUCTION))

    def status(self) -> dict[str, object]:
        """Counters and each servo's state (tests, the console's status)."""
        with self.lock:
            return {
                "packets_received": self.packets_received,
                "status_sent": self.status_sent,
                "rx_crc_errors": self._decoder.crc_errors,
                "rx_framing_errors": self._decoder.framing_errors,
                "corrupted_sent": self.corrupted_sent,
                "attached": self._link is not None,
                "servos": [
                    {
                        "id": s.id,
                        "torque": s.torque,
                        "hardware_error": s.hardware_error,
                        "bus_watchdog": s.watchdog,
                        "silent": s.silent,
                        "watchdog_trips": len(s.watchdog_trips),
                    }
                    for s in self.servos
                ],
            }


def _sleep_until(due: float) -> None:
    left = due - time.monotonic()
    if left > 0:
        time.sleep(left)


DEFAULT_JOINTS = (JointConfig(id=1), JointConfig(id=2), JointConfig(id=3))


def default_bus(
    seed: int = 0,
    joints: Sequence[JointConfig] = DEFAULT_JOINTS,
    config: BusConfig | None = None,
) -> DynamixelBus:
    """The console's default simulated robot (``RigConfig()``, robot drawn with ``seed``,
    at home) behind an unattached, unstarted bus."""
    from csm_console.controller.sim.rig import RigConfig, SimRig

    rig = RigConfig()
    robot = SimRobot(SimRig.draw_robot(rig, seed), rig.dynamics, rig.home())
    return DynamixelBus(robot, joints, config=config)
