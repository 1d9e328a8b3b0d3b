"""Interfaces between the control loop and a rig (simulated or real hardware).

The control loop consumes :class:`Observation` objects and emits joint-velocity commands;
a rig (``controller.sim.rig.SimRig`` or a hardware driver) implements :class:`Rig`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Observation", "Rig"]


@dataclass(frozen=True)
class Observation:
    """What the controller gets in one cycle: nothing else reaches it from the rig.

    Attributes:
        t: time the encoders were latched (the cycle's start), s.
        frames: one 8-bit monochrome image per camera, each shape (height, width).
        frame_times: mid-exposure time of each frame, s.
        encoders: joint angles θ_i1 as read by the encoders, shape (3,), rad.
    """

    t: float
    frames: tuple[NDArray[np.uint8], ...]
    frame_times: tuple[float, ...]
    encoders: NDArray[np.float64]


class Rig(Protocol):
    """A robot with cameras, driven by the control loop."""

    @property
    def t(self) -> float:
        """The rig's clock, s."""
        ...

    def advance_to(self, t: float) -> None:
        """Let the rig run until time ``t`` (s): integrate (simulator) or wait (hardware)."""
        ...

    def capture(self, t: float) -> Observation:
        """Frames exposed from ``t`` and the encoders latched at ``t``."""
        ...

    def command(self, q_dot: ArrayLike, t_effective: float) -> None:
        """Joint velocities (shape (3,), rad/s) to apply from ``t_effective`` (s)."""
        ...
