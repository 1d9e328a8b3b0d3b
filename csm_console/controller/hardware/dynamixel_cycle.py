"""The Dynamixel driver's bus thread: every ``bus_period_s`` — and at once after each
command — one SYNC WRITE of Goal Velocity (the command, held at a joint's limit, zero when
stale or disabled, its rounding carried into the next cycles) and one SYNC READ of the
servos' state (:class:`DynamixelCycle`); a dropped link closed and reopened with a
backoff, the servos configured again with the torque off.
"""

from __future__ import annotations

import logging
import time

import numpy as np
from dynamixel_sdk import COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS

from csm_console.controller.hardware.dynamixel_servos import DxlSample, DynamixelServos
from csm_console.controller.hardware.dynamixel_table import (
    ADDR,
    READ_BLOCK_SIZE,
    VELOCITY_UNIT_RAD_S,
    decode_read_block,
    le_bytes,
)
from csm_console.controller.hardware.robot_link import LinkDownError

__all__ = ["DynamixelCycle"]

log = logging.getLogger(__name__)


class DynamixelCycle(DynamixelServos):
    """The bus thread of :class:`~csm_console.controller.hardware.dynamixel_robot.DynamixelRobot`:
    its cycles, the goal velocities it writes, and the reconnection after a link loss."""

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
