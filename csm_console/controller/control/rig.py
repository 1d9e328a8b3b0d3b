"""Interfaces between the control loop and a rig (simulated or real hardware).

The control loop consumes :class:`Observation` objects and emits joint-velocity commands;
a rig (``csm_console.controller.sim.rig.SimRig``,
``csm_console.controller.sim.emulated_rig.EmulatedRig`` or
``csm_console.controller.hardware.serial_rig.HardwareRig``) implements :class:`Rig`.

What only some rigs can do is a small capability protocol of its own, checked with
``isinstance`` (they are runtime-checkable), never by probing attribute names:

- :class:`HasDriveLimits`: the drives' :class:`DriveLimits` (every rig of this project);
- :class:`CameraHealth`: which cameras deliver frames;
- :class:`Drives`: motor drives that are enabled and disabled;
- :class:`DriveFaults`: drives that latch faults of their own and can be reset;
- :class:`Homing`: joints that home to endstops of their own (the serial firmware's
  rigs: HOME, docs/serial-protocol.md);
- :class:`Closeable`: hardware to release;
- :class:`ReportsStatus`: the hardware's counters (links, cameras);
- :class:`SimulatedWorld`: a simulated world's scene and ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.math.limits import DriveLimits

if TYPE_CHECKING:  # type-only: the interfaces do not depend on the simulator at run time
    from csm_console.controller.sim.rig import Truth
    from csm_console.controller.sim.scenes import Scene

__all__ = [
    "CameraHealth",
    "Closeable",
    "DriveFaults",
    "DriveLimits",
    "Drives",
    "HasDriveLimits",
    "Homing",
    "Observation",
    "ReportsStatus",
    "Rig",
    "SimulatedWorld",
]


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


@runtime_checkable
class HasDriveLimits(Protocol):
    """A rig that states its drives' limits (the law, the safety filter and the
    pre-plan take them from here)."""

    @property
    def drive_limits(self) -> DriveLimits: ...


@runtime_checkable
class CameraHealth(Protocol):
    """A rig that knows which of its cameras deliver frames."""

    def camera_health(self) -> tuple[bool, ...]:
        """Per camera: connected and delivering (neither stale nor frozen)."""
        ...


@runtime_checkable
class Drives(Protocol):
    """Motor drives that the operator enables (a start) and the end of a stop disables."""

    def enable(self) -> None: ...

    def disable(self) -> None: ...


@runtime_checkable
class DriveFaults(Protocol):
    """Drives that latch faults of their own (a servo's hardware error)."""

    def drive_fault(self) -> str | None:
        """The latched fault, naming the joint; None when there is none."""
        ...

    def reset_drives(self) -> None:
        """The operator's Reset on the drives (e.g. reboots a faulted servo)."""
        ...


@runtime_checkable
class Homing(Protocol):
    """A rig whose joints home to endstops of their own: the device moves each joint to
    its endstop and sets its encoder's zero there (the console sends rest meanwhile)."""

    def home(self) -> None:
        """Start homing (returns at once; :meth:`homing` tells when it is done)."""
        ...

    def homing(self) -> bool:
        """Homing runs."""
        ...


@runtime_checkable
class Closeable(Protocol):
    """A rig holding hardware (ports, cameras, threads) to release."""

    def close(self) -> None: ...


@runtime_checkable
class ReportsStatus(Protocol):
    """A rig with counters for the operator (serial link, cameras, emulator)."""

    def status(self) -> dict[str, Any]: ...


@runtime_checkable
class SimulatedWorld(Protocol):
    """What only a simulated world offers: a scene that moves the target, and ground
    truth."""

    target_visible: bool

    def set_scene(self, scene: Scene, t0: float) -> None: ...

    def truth_at(self, t: float) -> Truth: ...

    def true_image_points(self, X: ArrayLike) -> NDArray[np.float64]:
        """Where the points ``X`` (shape (..., 3), mm, base frame) image in every true
        camera, px."""
        ...
