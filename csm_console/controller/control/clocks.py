"""Drivers of time for the control loop: virtual (benchmarks, as fast as the CPU
allows) and real (the console, hardware)."""

from __future__ import annotations

import time
from typing import Protocol

__all__ = ["Clock", "PacedClock", "RealClock", "VirtualClock"]


class Clock(Protocol):
    def now(self) -> float: ...

    def sleep_until(self, t: float) -> None: ...


class VirtualClock:
    """Time that jumps: ``sleep_until`` returns at once (benchmarks)."""

    def __init__(self, t0: float = 0.0) -> None:
        self._t = t0

    def now(self) -> float:
        return self._t

    def sleep_until(self, t: float) -> None:
        self._t = max(self._t, t)


class RealClock:
    """Monotonic wall time from construction (the console)."""

    def __init__(self) -> None:
        self._origin = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._origin

    def sleep_until(self, t: float) -> None:
        delay = t - self.now()
        if delay > 0:
            time.sleep(delay)


class PacedClock(RealClock):
    """Real time; or, while :meth:`pace` has set a rate above 1, virtual time that moves
    only by ``sleep_until`` (every cycle on time, as under :class:`VirtualClock`), paced
    to at most ``rate`` times real time. Only for a simulated world, whose time is the
    loop's: a real robot moves in real time.

    Back at rate 1, real time resumes from the virtual time reached (continuous and
    monotonic). Read and paced by the loop's thread only.
    """

    def __init__(self) -> None:
        super().__init__()
        self.rate = 1.0
        self._t = 0.0  # the virtual time, s (while rate > 1)
        self._anchor = (0.0, 0.0)  # (virtual s, monotonic s) the pacing counts from

    def now(self) -> float:
        return self._t if self.rate > 1.0 else super().now()

    def pace(self, rate: float) -> None:
        """Run at ``rate`` times real time from now (1: real time again).

        Raises:
            ValueError: a rate below 1 or not finite.
        """
        if not 1.0 <= rate < float("inf"):
            raise ValueError(f"the rate must be finite and at least 1; got {rate}")
        t = self.now()
        if rate == 1.0:
            self._origin = time.monotonic() - t
        else:
            self._t = t
            self._anchor = (t, time.monotonic())
        self.rate = rate

    def sleep_until(self, t: float) -> None:
        if self.rate == 1.0:
            super().sleep_until(t)
            return
        if t <= self._t:
            return
        t_a, wall_a = self._anchor
        delay = wall_a + (t - t_a) / self.rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:  # slower than the rate: pace from here, never in a burst to catch up
            self._anchor = (t, time.monotonic())
        self._t = t
