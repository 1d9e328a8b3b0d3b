"""Firmware emulator: the robot's joint controller, speaking the serial protocol
(docs/serial-protocol.md) over a pty, a TCP socket or any byte stream, and driving a
:class:`~csm_console.controller.sim.robot.SimRobot` in real time.

It enforces what the real firmware must enforce on its own, whatever the host does:

* nothing moves until ENABLE (after a HELLO); commands while disabled are NACKed;
* a command watchdog: no valid VELOCITY_COMMAND or HEARTBEAT for ``watchdog_s`` →
  category-1 stop (command zero; the joint dynamics decelerate within their
  acceleration limit), drives disabled, latched until ENABLE;
* a command is applied for at most ``command_timeout_s`` (heartbeats alone hold still);
* stale or reordered commands (host time stamp, sequence number) are refused;
* non-finite joint velocities are refused and fault the drives;
* joint-limit margins: a joint that would stop inside its margin trips a latched stop,
  and a command that drives a joint further into its margin is refused.

The emulator's parameters and state are :mod:`csm_console.controller.sim.firmware_state`,
the protocol's handling and the safety rules :mod:`csm_console.controller.sim.firmware_rules`;
this module holds its loop (one tick: messages, safety, telemetry) and lifecycle. Its byte
links are in :mod:`csm_console.controller.sim.links`; ``csm-console emulate-firmware
--pty`` (:mod:`csm_console.controller.sim.firmware_servers`) runs one on a pseudo-terminal, so the
console's real pyserial path can be exercised without hardware.
"""

from __future__ import annotations

import time

from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray
from csm_console.controller.sim.firmware_rules import FirmwareRules
from csm_console.controller.sim.firmware_state import FirmwareConfig
from csm_console.controller.sim.robot import SimRobot

__all__ = ["FirmwareConfig", "FirmwareEmulator", "default_emulator"]


class FirmwareEmulator(FirmwareRules):
    """The joint firmware of the Delta robot, emulated on a :class:`SimRobot`.

    Args:
        robot: the simulated robot (its true dynamics). The emulator owns its time
            from :meth:`start` on: only the emulator thread advances it.
        stream: the link to the host (attach one later with :meth:`attach`).
        config: firmware parameters.
        clock: seconds, monotonic; default: ``robot.t`` at :meth:`start` plus the
            ``time.monotonic()`` elapsed since.

    Attributes:
        lock: held while the robot is advanced or read; take it to read ``robot``.
    """

    thread_name = "firmware-emulator"

    # -- what the console's simulated cameras use (other threads) -----------------------

    def true_positions_at(self, times: ArrayLike) -> FloatArray:
        """True platform positions at recorded times (within the last second), shape
        (n, 3), mm, base frame."""
        with self.lock:
            return self.robot.positions_at(times)

    # -- lifecycle ---------------------------------------------------------------------

    def _link_attached(self) -> None:
        with self.lock:
            self._decoder.reset()

    def _started(self) -> None:
        self._boot(self.now(), first=True)

    def restart(self, downtime_s: float = 0.0) -> None:
        """Simulate a firmware reset: the drives drop out (the robot decelerates where it
        is), the session, enable and counters are cleared, fault RESET is latched, and
        the firmware is silent (ignores input, sends nothing) for ``downtime_s``."""
        with self.lock:
            t = self.now()
            self.robot.advance_to(t)
            self._boot(t, first=False)
            self._down_until = t + downtime_s
            self._next_telemetry = t + downtime_s

    # -- the firmware loop -------------------------------------------------------------

    def _run(self) -> None:
        cfg = self.config
        while not self._halt.is_set():
            link = self._link
            data = b""
            if link is None:
                time.sleep(cfg.tick_s)
            else:
                got = link.read(cfg.tick_s)
                if got is not None:
                    data = got
                else:  # the peer went away
                    with self._write_lock:
                        if self._link is link:
                            self._link = None
                            self._link_gone.set()
                    link.close()
            out = self._tick(data)
            if out:
                self._send(out)

    def _send(self, frames: list[bytes]) -> None:
        with self._write_lock:
            link = self._link
            if link is None:
                self.tx_dropped += len(frames)
                return
            if not link.write(b"".join(frames)):
                self.tx_dropped += len(frames)

    def _tick(self, data: bytes) -> list[bytes]:
        """One control tick at the current time: messages, safety, telemetry."""
        out: list[bytes] = []
        with self.lock:
            t = self.now()
            self.robot.advance_to(t)
            if t < self._down_until:
                return out  # rebooting: deaf and mute
            for msg in self._decoder.feed(data):
                reply = self._handle(msg, t)
                if reply is not None:
                    out.append(reply)
            self._supervise(t)
            if t >= self._next_telemetry:
                out.append(self._telemetry(t))
                self._next_telemetry += self._period
                if self._next_telemetry < t:  # overrun: resync rather than burst
                    self._next_telemetry = t + self._period
        return out


def default_emulator(seed: int = 0, config: FirmwareConfig | None = None) -> FirmwareEmulator:
    """The console's default simulated robot (``RigConfig()``, robot drawn with
    ``seed``, at home) behind an unattached, unstarted emulator."""
    from csm_console.controller.sim.rig import RigConfig, SimRig

    rig = RigConfig()
    robot = SimRobot(SimRig.draw_robot(rig, seed), rig.dynamics, rig.home())
    return FirmwareEmulator(robot, config=config)
