"""Faults injected between a rig and the control loop (tests and the fault benchmark).

:class:`FaultyRig` wraps any rig and, per camera, drops frames (the previous frame is
delivered again, with its old time stamp — a duplicate, stale frame), disconnects a
camera (a blank frame whose time stamp stops advancing), or occludes the target ring
(a patch of background over it), and can corrupt the encoder reading with NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.rig import (
    Closeable,
    DriveLimits,
    HasDriveLimits,
    Observation,
    Rig,
)

__all__ = ["Faults", "FaultyRig"]


@dataclass
class Faults:
    """What to break (change it while the loop runs; reads are atomic).

    Attributes:
        drop_rate: probability that a camera's new frame is lost (the last one again).
        cameras_down: cameras that deliver nothing new.
        occluded: cameras in which the target ring is covered.
        nan_encoders: the encoder reading is NaN.
    """

    drop_rate: float = 0.0
    cameras_down: set[int] = field(default_factory=set)
    occluded: set[int] = field(default_factory=set)
    nan_encoders: bool = False


class FaultyRig:
    """``rig`` with ``faults`` applied to what it returns.

    Args:
        rig: the rig to wrap. Its other capabilities (:mod:`csm_console.controller.control.rig`)
        stay with
            it: the wrapper offers its drive limits, camera health (its own) and close.
        ring_uv: where the ring is in each camera now, shape (n_cams, 2), px (the
            occlusion patch is drawn there); for the simulator,
            ``lambda t: sim.true_image_points(sim.target_at(t))[:, 0]``.
        background: grey level of the patch.
        seed: of the drop draws.
    """

    def __init__(
        self,
        rig: Rig,
        ring_uv: object,
        *,
        background: int = 40,
        patch_px: int = 22,
        seed: int = 0,
    ) -> None:
        self.rig = rig
        self.faults = Faults()
        self._ring_uv = ring_uv
        self._background = background
        self._patch = patch_px
        self._rng = np.random.default_rng(seed)
        self._last: list[tuple[NDArray[np.uint8], float] | None] = []

    @property
    def t(self) -> float:
        return self.rig.t

    @property
    def drive_limits(self) -> DriveLimits:
        """The wrapped rig's (:class:`csm_console.controller.control.rig.HasDriveLimits`)."""
        if not isinstance(self.rig, HasDriveLimits):
            raise TypeError(f"{type(self.rig).__name__} states no drive limits")
        return self.rig.drive_limits

    def close(self) -> None:
        if isinstance(self.rig, Closeable):
            self.rig.close()

    def advance_to(self, t: float) -> None:
        self.rig.advance_to(t)

    def command(self, q_dot: ArrayLike, t_effective: float) -> None:
        self.rig.command(q_dot, t_effective)

    def camera_health(self) -> tuple[bool, ...]:
        """Per camera: delivering frames (a disconnected camera is known to be down)."""
        n = len(self._last) if self._last else 2
        return tuple(c not in self.faults.cameras_down for c in range(n))

    def capture(self, t: float) -> Observation:
        obs = self.rig.capture(t)
        f = self.faults
        if not self._last:
            self._last = [None] * len(obs.frames)
        frames, times = list(obs.frames), list(obs.frame_times)
        ring = None
        if f.occluded:
            ring = np.asarray(self._ring_uv(t), dtype=np.float64)  # type: ignore[operator]
        for c in range(len(frames)):
            if ring is not None and c in f.occluded:
                frames[c] = self._cover(frames[c], ring[c])
            previous = self._last[c]
            if c in f.cameras_down:
                blank = np.zeros_like(frames[c])
                frames[c], times[c] = blank, previous[1] if previous else times[c] - 1.0
                continue
            if previous is not None and self._rng.random() < f.drop_rate:
                frames[c], times[c] = previous
                continue
            self._last[c] = (frames[c], times[c])
        encoders = np.full(3, np.nan) if f.nan_encoders else obs.encoders
        return Observation(
            t=obs.t, frames=tuple(frames), frame_times=tuple(times), encoders=encoders
        )

    def _cover(self, frame: NDArray[np.uint8], uv: FloatArray) -> NDArray[np.uint8]:
        out = frame.copy()
        u, v = round(float(uv[0])), round(float(uv[1]))
        h = self._patch
        out[max(0, v - h) : v + h + 1, max(0, u - h) : u + h + 1] = self._background
        return out
