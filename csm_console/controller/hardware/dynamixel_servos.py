"""The Dynamixel driver's servos and their registers: the bus's port (opened, pinged and
configured at connect and after a link loss), the SDK's requests with their retries, the
servos' configuration, Bus Watchdog, torque and reboot, and the driver's state
(:class:`DynamixelServos`); what one sync read delivers (:class:`DxlSample`). The bus
thread's cycle is :mod:`csm_console.controller.hardware.dynamixel_cycle`, the driver's
public side :class:`~csm_console.controller.hardware.dynamixel_robot.DynamixelRobot`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from abc import abstractmethod
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
)

from csm_console.controller.arrays import FloatArray
from csm_console.controller.hardware.dynamixel_port import UrlPortHandler
from csm_console.controller.hardware.dynamixel_table import (
    ADDR,
    BUS_WATCHDOG_UNIT_S,
    READ_BLOCK_SIZE,
    JointConfig,
    ReadBlock,
    configuration_steps,
)
from csm_console.controller.hardware.robot_link import LinkDownError, RobotLink
from csm_console.controller.math.validation import require_numbers

__all__ = ["DriveFaultError", "DxlSample", "DynamixelServos"]

log = logging.getLogger(__name__)


_ERRBIT_ALERT = 0x80


class DriveFaultError(RuntimeError):
    """A servo reports a hardware error (or a tripped bus watchdog): the message names
    the joint and the error. Cleared only by the operator's Reset."""


@dataclass(frozen=True)
class DxlSample:
    """One sync read of the three servos.

    Attributes:
        seq: count of successful reads (1, 2, …).
        host_time_s: ``time.monotonic()`` when the sync read that returned it was sent,
            s: a servo takes its Present Position and Velocity as the instruction
            arrives, and the reply's time on the wire, its Return Delay Time and the
            host's wait for it come after (stamped at the reply, a reading looked a
            transaction and any scheduling delay older than it was).
        encoders: joint angles θ_i1 from Present Position, shape (3,), rad.
        velocities: joint velocities from Present Velocity, shape (3,), rad/s.
        blocks: the raw registers of each servo.
    """

    seq: int
    host_time_s: float
    encoders: FloatArray
    velocities: FloatArray
    blocks: tuple[ReadBlock, ...]


class DynamixelServos(RobotLink[DxlSample]):
    """Three servos on one Dynamixel bus: the port, the registers and the driver's state
    (one bus lock, ``_bus``: the SDK is not thread-safe; one state lock, ``_lock``). Its
    arguments are :class:`~csm_console.controller.hardware.dynamixel_robot.DynamixelRobot`'s.
    """

    thread_name = "dynamixel-bus"

    def __init__(
        self,
        url: str,
        joints: Sequence[JointConfig],
        *,
        baudrate: int = 1_000_000,
        bus_period_s: float = 0.01,
        bus_watchdog_s: float = 0.1,
        command_timeout_s: float = 0.1,
        link_timeout_s: float = 0.1,
        return_delay_s: float = 0.0,
        retries: int = 2,
        reopen_after_s: float = 1.0,
        reconnect_interval_s: float = 0.1,
        reconnect_max_s: float = 2.0,
        port_factory: Callable[[str], UrlPortHandler] | None = None,
    ) -> None:
        if len(joints) != 3 or len({j.id for j in joints}) != 3:
            raise ValueError(f"a Delta robot needs three servos with distinct IDs; got {joints}")
        super().__init__(url, threading.Lock())  # the state below
        self.joints = tuple(joints)
        self.baudrate = baudrate
        self.bus_period_s = bus_period_s
        self.bus_watchdog_s = bus_watchdog_s
        self.command_timeout_s = command_timeout_s
        self.link_timeout_s = link_timeout_s
        self.return_delay_s = return_delay_s
        self.retries = retries
        self.reopen_after_s = reopen_after_s
        self.reconnect_interval_s = reconnect_interval_s
        self.reconnect_max_s = reconnect_max_s
        require_numbers(
            self,
            positive=(
                "bus_period_s",
                "bus_watchdog_s",
                "command_timeout_s",
                "link_timeout_s",
                "reopen_after_s",
                "reconnect_interval_s",
                "reconnect_max_s",
            ),
            non_negative=("return_delay_s", "retries"),
        )
        self._watchdog_units = round(bus_watchdog_s / BUS_WATCHDOG_UNIT_S)
        if not 1 <= self._watchdog_units <= 127 or not math.isclose(
            self._watchdog_units * BUS_WATCHDOG_UNIT_S, bus_watchdog_s, abs_tol=1e-9
        ):
            raise ValueError(
                f"bus_watchdog_s must be a multiple of 20 ms within 0.02…2.54 s; got "
                f"{bus_watchdog_s}"
            )
        if return_delay_s > 508e-6:
            raise ValueError(f"return_delay_s must be at most 508 µs; got {return_delay_s}")
        self._port_factory = port_factory or UrlPortHandler
        self._port: UrlPortHandler | None = None  # None while the link is down
        self._ph: Any = None
        self._sync_write: Any = None
        self._sync_read: Any = None
        self._bus = threading.RLock()  # the SDK is not thread-safe: one user of the port
        self._wake = threading.Event()
        self._command = np.zeros(3)
        self._command_t = -math.inf
        self._enabled = False
        self._last_ok = -math.inf
        self.models: tuple[int, ...] = ()
        self.reads = 0
        self.read_failures = 0
        self.timeouts = 0
        self.crc_errors = 0
        self.retries_used = 0
        self.tx_failures = 0
        self.writes = 0
        self.commands_stale = 0
        self.limit_holds = 0
        self.reboots = 0
        self._wanted = np.zeros(3)  # rad/s: the last command, and what was sent for it
        self._sent = np.zeros(3)
        self._sent_t = 0.0  # monotonic time of the last goal write, s
        self._carry = np.zeros(3)  # rad: ∫(wanted − sent) dt not yet made up
        self._bus_times: deque[float] = deque(maxlen=500)
        self._watchdog_fault: str | None = None
        self.watchdog_trips = 0
        self._last_cycle_t: float | None = None
        self.max_cycle_gap_s = 0.0
        self._last_error: str | None = None
        self._link_error: str | None = None  # why the link is down (None: up)
        self._backoff_s = reconnect_interval_s
        self._next_attempt = -math.inf  # monotonic time of the next reopen, s
        self._opened_at = -math.inf  # monotonic time the port was last (re)opened, s
        self.link_losses = 0

    @abstractmethod
    def _cycle(self) -> None:
        """One bus cycle (``_bus`` held): a sync write of Goal Velocity, a sync read."""

    # -- the port and the registers -----------------------------------------------------

    def _open_bus(self) -> None:
        """Open the port, ping and configure the servos (torque off), build the sync
        groups and run one bus cycle (``_bus`` held). On failure the port is closed
        again and the error raised."""
        port = self._port_factory(self.url)
        port.baudrate = self.baudrate
        if not port.openPort():
            raise ConnectionError(f"cannot open {self.url!r} at {self.baudrate} bit/s")
        self._port, self._ph = port, PacketHandler(2.0)
        try:
            models = []
            for k, j in enumerate(self.joints):
                model, result, _ = self._retry(self._ph.ping, port, j.id)
                if result != COMM_SUCCESS:
                    raise ConnectionError(
                        f"joint {k + 1} (ID {j.id}) does not answer a ping at {self.url!r}: "
                        f"{self._ph.getTxRxResult(result)} (check the ID, the baud rate "
                        f"{self.baudrate} and the wiring)"
                    )
                models.append(int(model))
                self._configure(k, j)
            self.models = tuple(models)
            self._sync_write = GroupSyncWrite(port, self._ph, ADDR.GOAL_VELOCITY, 4)
            self._sync_read = GroupSyncRead(port, self._ph, ADDR.INDIRECT_DATA_1, READ_BLOCK_SIZE)
            for j in self.joints:
                self._sync_read.addParam(j.id)
            self._cycle()
            self._opened_at = time.monotonic()
        except Exception:
            port.closePort()
            self._port = None
            raise

    def _configure(self, k: int, j: JointConfig) -> None:
        """Torque off, then the EEPROM settings, the read block and the watchdog
        (:func:`configuration_steps`); an EEPROM register that already holds its value
        is not written again (it spares the EEPROM's write cycles)."""
        for name, addr, data in configuration_steps(j, self.return_delay_s, self._watchdog_units):
            if addr < ADDR.TORQUE_ENABLE and self._read(k, j, name, addr, len(data)) == data:
                continue
            self._write(k, j, name, addr, data)

    def _retry(self, call: Callable[..., Any], *args: Any) -> Any:
        """An SDK request, again up to ``retries`` times when the status packet is
        missing or corrupt (counted). A repeated WRITE is harmless: it sets the same
        value."""
        for attempt in range(1 + self.retries):
            out = call(*args)
            self._check_port()
            result = out[-2]  # (…, result, error) for every request
            if result not in (COMM_RX_TIMEOUT, COMM_RX_CORRUPT):
                return out
            with self._lock:
                if result == COMM_RX_TIMEOUT:
                    self.timeouts += 1
                else:
                    self.crc_errors += 1
                if attempt < self.retries:
                    self.retries_used += 1
        return out

    def _check_port(self) -> None:
        """Raise :class:`LinkDownError` if the port is closed or has failed (``_bus``
        held): no request on it can succeed any more."""
        port = self._port
        if port is None:
            raise LinkDownError(f"the link to {self.url!r} is down ({self._link_error})")
        if port.error is not None:
            raise LinkDownError(f"the port {self.url!r} failed: {port.error}")

    def _read(self, k: int, j: JointConfig, name: str, addr: int, size: int) -> list[int]:
        data, result, error = self._retry(self._ph.readTxRx, self._port, j.id, addr, size)
        if result != COMM_SUCCESS or error & ~_ERRBIT_ALERT:
            raise ConnectionError(
                f"joint {k + 1} (ID {j.id}): reading {name} failed: "
                f"{self._ph.getTxRxResult(result)} {self._ph.getRxPacketError(error)}"
            )
        return list(data)

    def _write(self, k: int, j: JointConfig, name: str, addr: int, data: list[int]) -> None:
        result, error = self._retry(self._ph.writeTxRx, self._port, j.id, addr, len(data), data)
        if result != COMM_SUCCESS:
            raise ConnectionError(
                f"joint {k + 1} (ID {j.id}): writing {name} failed: "
                f"{self._ph.getTxRxResult(result)}"
            )
        if error & ~_ERRBIT_ALERT:
            raise RuntimeError(
                f"joint {k + 1} (ID {j.id}) refused {name}: {self._ph.getRxPacketError(error)}"
            )

    def _arm_watchdog(self, k: int, j: JointConfig) -> None:
        """Clear servo k's Bus Watchdog (a tripped one reads −1) and set it again
        (``_bus`` held)."""
        self._write(k, j, "Bus Watchdog (clear)", ADDR.BUS_WATCHDOG, [0])
        self._write(k, j, "Bus Watchdog", ADDR.BUS_WATCHDOG, [self._watchdog_units])

    def _sync_write_all(self, name: str, addr: int, data: list[list[int]]) -> None:
        """One SYNC WRITE of ``data[k]`` to servo k (no status packets)."""
        group = GroupSyncWrite(self._port, self._ph, addr, len(data[0]))
        for j, d in zip(self.joints, data, strict=True):
            group.addParam(j.id, d)
        result = group.txPacket()
        self._check_port()
        if result != COMM_SUCCESS:
            with self._lock:
                self.tx_failures += 1
            raise ConnectionError(f"sync write of {name} failed: {self._ph.getTxRxResult(result)}")

    def _torque_all(self, on: bool) -> None:
        with self._bus:
            for k, j in enumerate(self.joints):
                self._write(k, j, "Torque Enable", ADDR.TORQUE_ENABLE, [1 if on else 0])

    def _reboot(self, k: int, j: JointConfig) -> None:
        result, _ = self._ph.reboot(self._port, j.id)
        self.reboots += 1
        deadline = time.monotonic() + 2.0
        while True:
            time.sleep(0.02)
            _, result, _ = self._ph.ping(self._port, j.id)
            self._check_port()
            if result == COMM_SUCCESS:
                break
            if time.monotonic() > deadline:
                raise ConnectionError(f"joint {k + 1} (ID {j.id}) did not come back after reboot")
        self._configure(k, j)
        log.info("dynamixel %s: rebooted joint %d (ID %d)", self.url, k + 1, j.id)
