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

The driver is split by concern: the port, the registers and the driver's state are
:mod:`csm_console.controller.hardware.dynamixel_servos`, the bus thread's cycle and the
reconnection :mod:`csm_console.controller.hardware.dynamixel_cycle`, what both robot
drivers share :mod:`csm_console.controller.hardware.robot_link`; this module holds
:class:`DynamixelRobot`'s lifecycle, commands, Reset and status.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.hardware.dynamixel_cycle import DynamixelCycle
from csm_console.controller.hardware.dynamixel_port import UrlPortHandler
from csm_console.controller.hardware.dynamixel_servos import DriveFaultError, DxlSample
from csm_console.controller.hardware.dynamixel_table import (
    ADDR,
    hardware_error_text,
    le_bytes,
)
from csm_console.controller.hardware.robot_link import LinkDownError

__all__ = ["DriveFaultError", "DxlSample", "DynamixelRobot", "LinkDownError", "UrlPortHandler"]

log = logging.getLogger(__name__)


class DynamixelRobot(DynamixelCycle):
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

    # -- lifecycle ----------------------------------------------------------------------

    def connect(self) -> None:
        """Open the port, ping and configure the three servos (torque off), start the bus
        thread.

        Raises:
            serial.SerialException: the port cannot be opened.
            ConnectionError: a servo does not answer (wrong ID, baud rate, wiring).
            RuntimeError: a servo refuses a setting (the message names joint and register).
        """
        self._refuse_second_connect()
        with self._bus:
            self._open_bus()
        self._start_thread()

    def close(self) -> None:
        """Stop the bus thread, send zero, turn the torque off and close the port. With
        the link down there is nothing to send (the servos' Bus Watchdog has stopped
        them): it neither waits for the link nor raises."""
        self._halt.set()
        self._wake.set()  # the bus thread waits for it between cycles
        self._stop_thread()
        with self._bus:
            if self._port is None:
                return
            try:
                self._torque_all(False)
            except (ConnectionError, RuntimeError) as exc:
                log.warning("dynamixel %s: torque off at close failed: %s", self.url, exc)
            self._port.closePort()
            self._port = None

    # -- commands -----------------------------------------------------------------------

    def command(self, q_dot: ArrayLike) -> bool:
        """Joint velocities (shape (3,), rad/s, finite) for the next bus cycle (started
        now). False if the drives are not enabled (nothing moves).

        Raises:
            ValueError: not 3 finite numbers.
        """
        q = self._joint_velocities(q_dot)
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
