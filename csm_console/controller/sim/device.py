"""What both emulators are built on: a thread that advances a :class:`SimRobot` in real
time and talks to the host over one byte link at a time.

:class:`EmulatedDevice` holds the link (:meth:`~EmulatedDevice.attach`, :meth:`detach`,
:meth:`wait_link_gone`: what :mod:`csm_console.controller.sim.servers` serves), the device's clock
(:meth:`~EmulatedDevice.now`, s, never behind the robot) and the thread's lifecycle
(:meth:`start`, :meth:`stop`, :meth:`close`). The firmware emulator
(:mod:`csm_console.controller.sim.firmware`) and the Dynamixel bus emulator
(:mod:`csm_console.controller.sim.dynamixel_bus`) add what they speak over it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Self

from csm_console.controller.sim.links import Link, Stream, as_link
from csm_console.controller.sim.robot import SimRobot

__all__ = ["EmulatedDevice"]


class EmulatedDevice:
    """A simulated robot behind one byte link, run by a thread of its own.

    Args:
        robot: the simulated robot; from :meth:`start` on only the device's thread
            advances it.
        stream: the link to the host (or :meth:`attach` one later).
        clock: seconds, monotonic; default: ``robot.t`` at :meth:`start` plus the
            ``time.monotonic()`` elapsed since.

    Attributes:
        lock: held while the robot is advanced or read; take it to read ``robot``.

    A subclass names its thread (``thread_name``), runs its loop in :meth:`_run` until
    ``_halt`` is set, and may reset what it decodes when a new link is attached
    (:meth:`_link_attached`) or set up its state when the thread starts
    (:meth:`_started`).
    """

    thread_name = "emulated-device"

    def __init__(
        self,
        robot: SimRobot,
        stream: Stream | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.robot = robot
        self.lock = threading.RLock()
        self._clock = clock
        self._origin: tuple[float, float] | None = None  # (monotonic, robot.t) at start
        self._link: Link | None = as_link(stream) if stream is not None else None
        self._link_gone = threading.Event()
        self._write_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._halt = threading.Event()

    # -- the clock ----------------------------------------------------------------------

    def now(self) -> float:
        """The device's clock, s (never behind the robot)."""
        if self._clock is not None:
            return max(self._clock(), self.robot.t)
        if self._origin is None:
            return self.robot.t
        m0, t0 = self._origin
        return t0 + time.monotonic() - m0

    def true_time(self) -> float:
        """Time the robot has been simulated up to, s (on the device's clock)."""
        with self.lock:
            return self.robot.t

    # -- the link -----------------------------------------------------------------------

    def attach(self, stream: Stream) -> None:
        """Talk over ``stream`` from now on (the previous link, if any, is closed)."""
        link = as_link(stream)
        with self._write_lock:
            old, self._link = self._link, link
            self._link_gone.clear()
        if old is not None:
            old.close()
        self._link_attached()

    def _link_attached(self) -> None:
        """Called after :meth:`attach` (e.g. to drop a half-decoded frame)."""

    def detach(self) -> None:
        """Close the link (the robot keeps being simulated: a watchdog will trip)."""
        with self._write_lock:
            old, self._link = self._link, None
            self._link_gone.set()
        if old is not None:
            old.close()

    def wait_link_gone(self, timeout: float | None = None) -> bool:
        """Block until the current link ends (peer closed it or :meth:`detach`)."""
        return self._link_gone.wait(timeout)

    # -- the thread ---------------------------------------------------------------------

    def start(self) -> Self:
        """Start the device's thread (returns self)."""
        if self._thread is not None:
            return self
        with self.lock:
            self._origin = (time.monotonic(), self.robot.t)
            self._started()
        self._halt.clear()
        self._thread = threading.Thread(target=self._run, name=self.thread_name, daemon=True)
        self._thread.start()
        return self

    def _started(self) -> None:
        """Called by :meth:`start` with ``lock`` held, once the clock runs."""

    def _run(self) -> None:
        """The device's thread: loop until ``_halt`` is set."""
        raise NotImplementedError

    def stop(self) -> None:
        """Stop the device's thread (the link stays attached)."""
        self._halt.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._thread = None

    def close(self) -> None:
        """Stop the thread and close the link."""
        self.stop()
        self.detach()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
