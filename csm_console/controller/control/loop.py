"""The control loop (paper §5.4, Fig. 5): absolute deadlines, one cycle per period.

A cycle: wait for the frames exposed from the cycle's start, let the controller compute
(:mod:`csm_console.controller.control.controllers`), queue its command for the next cycle's start.
The same code runs under a virtual clock (benchmarks) and a real clock (the console), see
:mod:`csm_console.controller.control.clocks`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from csm_console.controller.control.clocks import Clock
from csm_console.controller.control.cycle import CycleResult
from csm_console.controller.control.rig import Observation, Rig

__all__ = ["Controller", "run_loop"]


class Controller(Protocol):
    """Anything the loop can run: one observation in, one command out."""

    def step(self, obs: Observation) -> CycleResult: ...


def run_loop(
    rig: Rig,
    controller: Controller,
    clock: Clock,
    period_s: float,
    exposure_s: float,
    *,
    should_stop: Callable[[float, CycleResult | None], bool],
    on_cycle: Callable[[Observation, CycleResult], None] | None = None,
) -> int:
    """Run the control loop with absolute deadlines (next += period; resync on overrun).

    Each cycle: wait for the frames exposed from the cycle's start, compute, and queue
    the command to take effect at the next cycle's start (one period of latency).
    Returns the number of cycles run.
    """
    t_k = clock.now()
    cycles = 0
    last: CycleResult | None = None
    while not should_stop(t_k, last):
        clock.sleep_until(t_k + exposure_s)
        rig.advance_to(t_k + exposure_s)
        obs = rig.capture(t_k)
        last = controller.step(obs)
        rig.command(last.q_dot, t_k + period_s)
        if on_cycle is not None:
            on_cycle(obs, last)
        cycles += 1
        t_k += period_s
        if clock.now() > t_k:  # overrun: skip to now rather than run late cycles back to back
            t_k = clock.now()
        clock.sleep_until(t_k)
    return cycles
