"""What both robot drivers share
(:class:`~csm_console.controller.hardware.serial_robot.SerialRobot` and
:class:`~csm_console.controller.hardware.dynamixel_robot.DynamixelRobot`): the link's
lifecycle — one background thread owns the port, started by ``connect()`` and stopped by
``close()``, the driver a context manager — and the telemetry bookkeeping: the newest
reading kept under the driver's state lock, the reconnection and command counters, the
check of a joint velocity command, and :class:`LinkDownError`."""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from typing import Any, Generic, Self, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray

__all__ = ["LinkDownError", "RobotLink"]


S = TypeVar("S")


class LinkDownError(ConnectionError):
    """The link to the robot's drives is down: the port failed, the handshake failed, or
    it is closed while the driver's thread reopens it."""


class RobotLink(ABC, Generic[S]):
    """A robot's drives behind one link, read by a thread of the driver's own.

    Args:
        url: the port (a device path or a pyserial URL).
        lock: guards the driver's state (``_latest`` and the counters).

    Attributes:
        reconnects: times the link came back after it was lost.
        commands_sent: joint velocity commands that went out.

    A subclass runs its thread in :meth:`_run` until ``_halt`` is set and stores each
    reading it decodes in ``_latest`` (under ``_lock``).
    """

    thread_name = "robot-link"

    def __init__(self, url: str, lock: Any) -> None:
        self.url = url
        self._lock = lock
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None
        self._latest: S | None = None
        self.reconnects = 0
        self.commands_sent = 0

    @abstractmethod
    def connect(self) -> object:
        """Open the link and start the driver's thread."""

    @abstractmethod
    def close(self) -> None:
        """Stop the driver's thread and release the link."""

    @abstractmethod
    def _run(self) -> None:
        """The driver's thread, until ``_halt`` is set."""

    def _refuse_second_connect(self) -> None:
        if self._thread is not None:
            raise RuntimeError(f"{type(self).__name__}.connect() called twice")

    def _start_thread(self) -> None:
        self._halt.clear()
        self._thread = threading.Thread(target=self._run, name=self.thread_name, daemon=True)
        self._thread.start()

    def _stop_thread(self) -> None:
        """Halt the driver's thread and wait for it (up to 2 s; not when called from it)."""
        self._halt.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def latest_telemetry(self) -> S | None:
        """The newest reading received (None before the first)."""
        with self._lock:
            return self._latest

    @staticmethod
    def _joint_velocities(q_dot: ArrayLike) -> FloatArray:
        """``q_dot`` as joint velocities, shape (3,), rad/s.

        Raises:
            ValueError: not 3 finite numbers.
        """
        q = np.asarray(q_dot, dtype=np.float64)
        if q.shape != (3,) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint velocity command must be 3 finite numbers; got {q_dot!r}")
        return q
