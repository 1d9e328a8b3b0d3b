"""Driver for three Dynamixel X-series servos in velocity mode (Protocol 2.0) through the
official ROBOTIS SDK (``dynamixel_sdk``: PortHandler, PacketHandler, GroupSyncRead,
GroupSyncWrite).

:class:`DynamixelRobot` configures the servos at :meth:`~DynamixelRobot.connect` (torque
off, velocity mode, velocity and position limits, Return Delay Time, Bus Watchdog, the
indirect addresses of the per-cycle read block) and then runs a bus thread: every
``bus_period_s`` — and at once after each :meth:`~DynamixelRobot.command` — one
SYNC WRITE of Goal Velocity and one SYNC READ of Hardware Error Status, Torque Enable,
Bus Watchdog, Present Velocity and Present Position (11 bytes a servo through the
indirect data block).

Safety, on the servos themselves and in the driver:

* Bus Watchdog (default 100 ms): a servo whose host goes silent stops by itself;
* a command older than ``command_timeout_s`` is never applied (zero is sent instead);
* in velocity mode the servos ignore their position limits, so the driver sends zero
  for a joint that would move further past its limit;
* hardware error bits (overload, overheating, voltage, encoder, electrical shock) turn a
  servo's torque off; :meth:`~DynamixelRobot.fault` names the joint and the error, and
  only :meth:`~DynamixelRobot.reset` (the operator's Reset) reboots a faulted servo;
* :meth:`~DynamixelRobot.stop` sends zero and turns the torque off.

A dropped link comes back by itself, as the serial driver's does: when the port fails
(a ``socket://`` peer that died, a pty whose other side closed, an unplugged adapter:
:attr:`UrlPortHandler.error`) or the servos stay silent for ``reopen_after_s``, the bus
thread closes the port and reopens it with a backoff (``reconnect_interval_s`` doubling
up to ``reconnect_max_s``), pings and configures the servos again — torque off — and
resumes its cycles. It never turns the torque on by itself: after a link loss only the
operator's Reset and start do. Meanwhile :meth:`~DynamixelRobot.enable` and
:meth:`~DynamixelRobot.reset` raise :class:`LinkDownError`, :meth:`~DynamixelRobot.stop`
sends nothing (the servos' Bus Watchdog has stopped them) and
:meth:`~DynamixelRobot.close` neither hangs nor raises.

The SDK's port on pyserial URLs is :mod:`csm_console.controller.hardware.dynamixel_port`
(:class:`UrlPortHandler`, re-exported here); the registers, units and the servos'
configuration are :mod:`csm_console.controller.hardware.dynamixel_table`. See
docs/hardware-dynamixel.md.

Length: about 800 lines, nearly all of them :class:`DynamixelRobot`, whose
configuration, bus thread, reconnection, enable/stop/reset and safety rules share one
bus lock, one state lock and its counters; split apart they would have to expose that
state to each other.
"""

from __future__ import annotations

import logging
import math
import threading
import time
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
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.hardware.dynamixel_port import UrlPortHandler
from csm_console.controller.hardware.dynamixel_table import (
    ADDR,
    BUS_WATCHDOG_UNIT_S,
    READ_BLOCK_SIZE,
    VELOCITY_UNIT_RAD_S,
    JointConfig,
    ReadBlock,
    configuration_steps,
    decode_read_block,
    hardware_error_text,
    le_bytes,
)
from csm_console.controller.math.validation import require_numbers

__all__ = ["DriveFaultError", "DxlSample", "DynamixelRobot", "LinkDownError", "UrlPortHandler"]

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

_ERRBIT_ALERT = 0x80


class DriveFaultError(RuntimeError):
    """A servo reports a hardware error (or a tripped bus watchdog): the message names
    the joint and the error. Cleared only by the operator's Reset."""


class LinkDownError(ConnectionError):
    """The bus's port failed, or is closed while the bus thread reopens it."""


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


class DynamixelRobot:
    """Three servos (one per Delta arm, in arm order) on one Dynamixel bus.

    Args:
        url: the bus adapter (``/dev/ttyUSB0``), a pty path or ``socket://host:port``.
        joints: the three servos' IDs, encoder mappings and limits.
        baudrate: line rate, bit/s (the servos' Baud Rate register must match).
        bus_period_s: longest time between two bus cycles, s (a command also starts one).
        bus_watchdog_s: the servos' Bus Watchdog, s (a multiple of 20 ms, ≤ 2.54 s).
        command_timeout_s: a command older than this is replaced by zero, s.
        link_timeout_s: no successful read for this long = link down, s.
        return_delay_s: Return Delay Time written to the servos, s (0…508 µs).
        retries: extra attempts of a request whose status packet is missing or corrupt
            (a sync read: within the same cycle).
        reopen_after_s: no successful read for this long = reopen the port and
            configure the servos again, s (a half-open TCP link, servos that lost power).
        reconnect_interval_s: first wait between two attempts to reopen the port, s
            (doubled after each failed attempt).
        reconnect_max_s: longest wait between two attempts, s.
        port_factory: builds the port handler from ``url`` (tests); default
            :class:`UrlPortHandler`.
    """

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
        self.url = url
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
        self._lock = threading.Lock()  # state below
        self._wake = threading.Event()
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None
        self._command = np.zeros(3)
        self._command_t = -math.inf
        self._enabled = False
        self._latest: DxlSample | None = None
        self._last_ok = -math.inf
        self.models: tuple[int, ...] = ()
        self.reads = 0
        self.read_failures = 0
        self.timeouts = 0
        self.crc_errors = 0
        self.retries_used = 0
        self.tx_failures = 0
        self.writes = 0
        self.commands_sent = 0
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
        self.reconnects = 0

    # -- lifecycle ----------------------------------------------------------------------

    def connect(self) -> None:
        """Open the port, ping and configure the three servos (torque off), start the bus
        thread.

        Raises:
            serial.SerialException: the port cannot be opened.
            ConnectionError: a servo does not answer (wrong ID, baud rate, wiring).
            RuntimeError: a servo refuses a setting (the message names joint and register).
        """
        if self._thread is not None:
            raise RuntimeError("DynamixelRobot.connect() called twice")
        with self._bus:
            self._open_bus()
        self._halt.clear()
        self._thread = threading.Thread(target=self._run, name="dynamixel-bus", daemon=True)
        self._thread.start()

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

    def close(self) -> None:
        """Stop the bus thread, send zero, turn the torque off and close the port. With
        the link down there is nothing to send (the servos' Bus Watchdog has stopped
        them): it neither waits for the link nor raises."""
        self._halt.set()
        self._wake.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=2.0)
        with self._bus:
            if self._port is None:
                return
            try:
                self._torque_all(False)
            except (ConnectionError, RuntimeError) as exc:
                log.warning("dynamixel %s: torque off at close failed: %s", self.url, exc)
            self._port.closePort()
            self._port = None

    def __enter__(self) -> DynamixelRobot:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- commands -----------------------------------------------------------------------

    def command(self, q_dot: ArrayLike) -> bool:
        """Joint velocities (shape (3,), rad/s, finite) for the next bus cycle (started
        now). False if the drives are not enabled (nothing moves).

        Raises:
            ValueError: not 3 finite numbers.
        """
        q = np.asarray(q_dot, dtype=np.float64)
        if q.shape != (3,) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint velocity command must be 3 finite numbers; got {q_dot!r}")
        with self._lock:
            self._command = q.copy()
            self._command_t = time.monotonic()
            enabled = self._enabled
        self._wake.set()
        return enabled

    def enable(self) -> None:
        """Torque on, at zero velocity (clears a tripped bus watchdog first).

        Raises:
            DriveFaultError: a servo has a hardware error (press Reset first).
            ConnectionError: a servo does not answer (:class:`LinkDownError`: the link is
                down, the bus thread is reopening it).
        """
        fault = self.fault()
        if fault is not None and "watchdog" not in fault:
            raise DriveFaultError(fault)
        with self._lock:
            self._command = np.zeros(3)
            self._command_t = time.monotonic()
        # few packets, and no status packets to wait for but the verifying read: the bus
        # thread waits meanwhile
        with self._bus:
            self._check_port()
            sample = self.latest_telemetry()
            for k, j in enumerate(self.joints):
                if sample is None or sample.blocks[k].bus_watchdog != self._watchdog_units:
                    self._arm_watchdog(k, j)
            self._sync_write_all("Goal Velocity", ADDR.GOAL_VELOCITY, [le_bytes(0, 4)] * 3)
            self._sync_write_all("Torque Enable", ADDR.TORQUE_ENABLE, [[1]] * 3)
            with self._lock:
                self._enabled = True
            sample = self._read_back()
            off = [
                f"joint {k + 1} (ID {j.id})"
                for k, j in enumerate(self.joints)
                if sample is None or not sample.blocks[k].torque_enabled
            ]
            if off:
                with self._lock:
                    self._enabled = False
                self._torque_all(False)
                raise ConnectionError(f"{', '.join(off)}: the torque did not turn on")

    def _read_back(self) -> DxlSample | None:
        """Bus cycles until one's sync read succeeds (at most ``1 + retries``, ``_bus``
        held): the sample it read, or None. What verifies a write: a failed read would
        leave the sample from before it."""
        before = self.reads
        for _ in range(1 + self.retries):
            self._cycle()
            if self.reads > before:
                return self.latest_telemetry()
        return None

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

    def stop(self) -> None:
        """Zero velocity, then torque off (the end of a category-1 stop's ramp). With
        the link down nothing is sent: the servos' Bus Watchdog has stopped them, and
        the reconnection configures them with the torque off.

        Raises:
            ConnectionError: the link failed during the stop.
        """
        with self._lock:
            self._enabled = False
            self._command = np.zeros(3)
        with self._bus:
            if self._port is None:
                return
            self._cycle()
            self._torque_all(False)
            self._cycle()

    disable = stop

    def _torque_all(self, on: bool) -> None:
        with self._bus:
            for k, j in enumerate(self.joints):
                self._write(k, j, "Torque Enable", ADDR.TORQUE_ENABLE, [1 if on else 0])

    def reset(self) -> None:
        """The operator's Reset: reboot every servo with a hardware error (the only way to
        clear one), configure it again, and clear tripped bus watchdogs. The torque stays
        off until :meth:`enable`.

        Raises:
            ConnectionError: a rebooted servo did not come back within 2 s
                (:class:`LinkDownError`: the link is down; Reset waits for it).
        """
        with self._bus:
            self._check_port()
        sample = self.latest_telemetry()
        with self._lock:
            self._enabled = False
            self._command = np.zeros(3)
            self._watchdog_fault = None
        with self._bus:
            # torque off first: a reboot takes longer than the watchdog of the others
            for k, j in enumerate(self.joints):
                block = sample.blocks[k] if sample is not None else None
                if block is None or not block.hardware_error:
                    self._write(k, j, "Torque Enable", ADDR.TORQUE_ENABLE, [0])
            for k, j in enumerate(self.joints):
                block = sample.blocks[k] if sample is not None else None
                if block is None or block.hardware_error:
                    self._reboot(k, j)
                elif block.bus_watchdog == -1:
                    self._arm_watchdog(k, j)
            self._cycle()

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

    # -- state --------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        """A successful sync read within ``link_timeout_s``."""
        with self._lock:
            return time.monotonic() - self._last_ok <= self.link_timeout_s

    @property
    def enabled(self) -> bool:
        """Every servo's torque is on (newest read) and the driver enabled it."""
        sample = self.latest_telemetry()
        with self._lock:
            enabled = self._enabled
        return (
            enabled
            and self.connected
            and sample is not None
            and all(b.torque_enabled for b in sample.blocks)
        )

    def latest_telemetry(self) -> DxlSample | None:
        """The newest successful sync read (None before the first)."""
        with self._lock:
            return self._latest

    def fault(self) -> str | None:
        """A servo's hardware error, or a bus watchdog that tripped while the joints were
        commanded to move (latched until :meth:`reset`), naming the joint; None if all is
        well. A trip at rest is no fault: the servo held still anyway; the bus thread
        clears it at once if the drives are enabled, else the next :meth:`enable` does
        (counted in ``watchdog_trips``). A lost link shows as
        stale encoders instead."""
        sample = self.latest_telemetry()
        if sample is None:
            return None
        problems = []
        for k, (j, b) in enumerate(zip(self.joints, sample.blocks, strict=True)):
            if b.hardware_error:
                problems.append(
                    f"joint {k + 1} (ID {j.id}) hardware error: "
                    f"{hardware_error_text(b.hardware_error)} — its torque is off; Reset "
                    "reboots it"
                )
        with self._lock:
            if self._watchdog_fault is not None:
                problems.append(self._watchdog_fault)
        return "; ".join(problems) or None

    def status(self) -> dict[str, Any]:
        """Bus counters and each servo's state (a fresh JSON-serialisable dict)."""
        sample = self.latest_telemetry()
        fault = self.fault()
        with self._lock:
            times = list(self._bus_times)
            now = time.monotonic()
            joints = []
            for k, j in enumerate(self.joints):
                b = sample.blocks[k] if sample is not None else None
                joints.append(
                    {
                        "joint": k + 1,
                        "id": j.id,
                        "model": self.models[k] if k < len(self.models) else None,
                        "torque": b.torque_enabled if b else None,
                        "hardware_error": b.hardware_error if b else None,
                        "hardware_error_text": hardware_error_text(b.hardware_error) if b else None,
                        "bus_watchdog": b.bus_watchdog if b else None,
                        "theta_rad": float(sample.encoders[k]) if sample else None,
                        "omega_rad_s": float(sample.velocities[k]) if sample else None,
                    }
                )
            return {
                "url": self.url,
                "baudrate": self.baudrate,
                "connected": now - self._last_ok <= self.link_timeout_s,
                "link_error": self._link_error,
                "link_losses": self.link_losses,
                "reconnects": self.reconnects,
                "enabled": self._enabled,
                "fault": fault,
                "joints": joints,
                "reads": self.reads,
                "read_failures": self.read_failures,
                "timeouts": self.timeouts,
                "crc_errors": self.crc_errors,
                "retries": self.retries_used,
                "tx_failures": self.tx_failures,
                "writes": self.writes,
                "commands_sent": self.commands_sent,
                "commands_stale": self.commands_stale,
                "limit_holds": self.limit_holds,
                "reboots": self.reboots,
                "watchdog_trips": self.watchdog_trips,
                "max_cycle_gap_ms": self.max_cycle_gap_s * 1e3,
                "last_error": self._last_error,
                "bus_time_ms": {
                    "last": times[-1] * 1e3 if times else None,
                    "mean": float(np.mean(times)) * 1e3 if times else None,
                    "max": max(times) * 1e3 if times else None,
                },
                "last_read_age_s": now - sample.host_time_s if sample else None,
            }

    def bus_times(self) -> list[float]:
        """Durations of the recent bus cycles (sync write + sync read), s."""
        with self._lock:
            return list(self._bus_times)

    # -- the bus thread -----------------------------------------------------------------

    def _run(self) -> None:
        while not self._halt.is_set():
            self._wake.wait(self.bus_period_s)
            self._wake.clear()
            if self._halt.is_set():
                break
            if self._port is None:
                self._reconnect_when_due()
                continue
            try:
                with self._bus:
                    self._cycle()
            except (LinkDownError, OSError) as exc:
                self._link_lost(str(exc))
                continue
            except Exception as exc:  # the bus thread must survive a bad cycle
                log.exception("dynamixel bus cycle failed")
                with self._lock:
                    self._last_error = f"{type(exc).__name__}: {exc}"
            silent_s = time.monotonic() - max(self._last_ok, self._opened_at)
            if silent_s > self.reopen_after_s:
                self._link_lost(f"no answer from the servos for {silent_s:.2f} s")

    # -- a dropped link ------------------------------------------------------------------

    def _link_lost(self, reason: str) -> None:
        """Close the port and disable (the bus thread reopens it, see
        :meth:`_reconnect_when_due`); the torque stays off until the operator's start."""
        with self._bus:
            port, self._port = self._port, None
            if port is not None:
                port.closePort()
            with self._lock:
                self._enabled = False
                self._command = np.zeros(3)
                self._link_error = reason
                self._last_error = reason
                self.link_losses += 1
                self._backoff_s = self.reconnect_interval_s
                self._next_attempt = time.monotonic()  # at once, then with the backoff
            self._carry = np.zeros(3)
            self._sent_t = 0.0
        log.warning("dynamixel %s: link lost (%s); reconnecting", self.url, reason)

    def _reconnect_when_due(self) -> None:
        """One attempt to reopen the port and configure the servos, if its time has come;
        a failed attempt doubles the wait before the next (up to ``reconnect_max_s``)."""
        now = time.monotonic()
        if now < self._next_attempt:
            return
        try:
            with self._bus:
                self._open_bus()
        except (OSError, ConnectionError, RuntimeError) as exc:  # SerialException too
            with self._lock:
                self._next_attempt = time.monotonic() + self._backoff_s
                self._backoff_s = min(2 * self._backoff_s, self.reconnect_max_s)
                self._last_error = f"reconnecting: {exc}"
            log.debug("dynamixel %s: reconnecting failed: %s", self.url, exc)
            return
        with self._lock:
            self._link_error = None
            self.reconnects += 1
        log.info("dynamixel %s: link back, servos configured (torque off)", self.url)

    def _goal_units(self) -> list[int]:
        """Goal Velocity of each servo: the fresh command, zero for a joint that would
        move further past its limit, zero when stale or disabled.

        A velocity unit is 0.024 rad/s, coarser than the slow corrections a controller
        sends near its goal (which would round to nothing): the rounding error's integral
        (rad) is carried into the next cycles, so the mean velocity is the command's.
        """
        now = time.monotonic()
        with self._lock:
            q = self._command.copy()
            fresh = now - self._command_t <= self.command_timeout_s
            enabled = self._enabled
            latest = self._latest
            if enabled and not fresh and np.any(q):
                self.commands_stale += 1
        dt = min(now - self._sent_t, 2 * self.bus_period_s) if self._sent_t else 0.0
        self._sent_t = now
        self._carry = self._carry + (self._wanted - self._sent) * dt
        if not (enabled and fresh):
            q = np.zeros(3)
        units = []
        for k, j in enumerate(self.joints):
            v = float(q[k])
            if latest is not None:
                theta = float(latest.encoders[k])
                lo, hi = j.limits_rad
                if (theta >= hi and v > 0) or (theta <= lo and v < 0):
                    v = 0.0
                    with self._lock:
                        self.limit_holds += 1
            if v == 0.0:  # holding still is exact: no carry
                self._carry[k] = 0.0
                units.append(0)
            else:
                u = j.velocity_units(v + self._carry[k] / self.bus_period_s)
                units.append(u)
            self._wanted[k] = v
            self._sent[k] = j.omega(units[-1])
            # at most one velocity unit's worth of carry
            cap = VELOCITY_UNIT_RAD_S / j.gear_ratio * self.bus_period_s
            self._carry[k] = min(cap, max(-cap, self._carry[k]))
        return units

    def _cycle(self) -> None:
        """One bus cycle (``_bus`` held): a sync write of Goal Velocity, a sync read."""
        t0 = time.perf_counter()
        with self._lock:
            if self._last_cycle_t is not None:
                self.max_cycle_gap_s = max(self.max_cycle_gap_s, t0 - self._last_cycle_t)
            self._last_cycle_t = t0
        sw = self._sync_write
        sw.clearParam()
        for j, u in zip(self.joints, self._goal_units(), strict=True):
            sw.addParam(j.id, le_bytes(u, 4))
        result = sw.txPacket()
        self._check_port()
        with self._lock:
            if result == COMM_SUCCESS:
                self.writes += 1
                self.commands_sent += 1
            else:
                self.tx_failures += 1
                self._last_error = self._ph.getTxRxResult(result)
        for attempt in range(1 + self.retries):
            sent = time.monotonic()  # the sample's time if this attempt succeeds
            result = self._sync_read.txRxPacket()
            self._check_port()
            if result == COMM_SUCCESS:
                break
            with self._lock:
                if result == COMM_RX_TIMEOUT:
                    self.timeouts += 1
                elif result == COMM_RX_CORRUPT:
                    self.crc_errors += 1
                self._last_error = self._ph.getTxRxResult(result)
                if attempt < self.retries:
                    self.retries_used += 1
        t1 = time.perf_counter()
        if result != COMM_SUCCESS:
            with self._lock:
                self.read_failures += 1
            return
        blocks = tuple(
            decode_read_block(
                bytes(
                    self._sync_read.getData(j.id, ADDR.INDIRECT_DATA_1 + n, 1)
                    for n in range(READ_BLOCK_SIZE)
                )
            )
            for j in self.joints
        )
        pairs = list(zip(self.joints, blocks, strict=True))
        now = time.monotonic()  # the read's completion: the bus is alive
        rearm = []
        with self._lock:
            previous = self._latest
            for k, (j, b) in enumerate(pairs):
                was = previous.blocks[k].bus_watchdog if previous is not None else 0
                if b.bus_watchdog == -1 and was != -1:
                    self.watchdog_trips += 1
                    if self._enabled and np.any(self._wanted) and self._watchdog_fault is None:
                        self._watchdog_fault = (
                            f"joint {k + 1} (ID {j.id}) bus watchdog tripped while moving: "
                            f"no packet for {self.bus_watchdog_s * 1000:.0f} ms, the servo "
                            "stopped"
                        )
                # a trip at rest while enabled: the servo held still, but it refuses
                # every Goal Velocity until its watchdog is cleared, so clear it now
                # (a trip while moving stays latched until Reset)
                if b.bus_watchdog == -1 and self._enabled and self._watchdog_fault is None:
                    rearm.append((k, j))
            self.reads += 1
            self._last_ok = now
            self._bus_times.append(t1 - t0)
            self._latest = DxlSample(
                seq=self.reads,
                host_time_s=sent,
                encoders=np.array([j.theta(b.position) for j, b in pairs]),
                velocities=np.array([j.omega(b.velocity) for j, b in pairs]),
                blocks=blocks,
            )
        for k, j in rearm:
            self._arm_watchdog(k, j)
            log.info(
                "dynamixel %s: re-armed joint %d's bus watchdog (tripped at rest)", self.url, k + 1
            )
