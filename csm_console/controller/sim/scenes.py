"""Target motion of the simulated rig's scenes (docs/math.md §7–8): a static stand, a conveyor
with speed ripple, and the six freehand paths with speed wander, tremor, a stop and a
3 s hold. Ground truth: positions in mm, base frame, as functions of time in s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray

__all__ = [
    "FREEHAND_PATHS",
    "ConveyorScene",
    "FreehandScene",
    "Scene",
    "StaticScene",
    "freehand_path",
]


FREEHAND_PATHS = ("circle", "square", "figure_eight", "lemniscate", "zig_zag", "decreasing_spiral")


class Scene:
    """Base class: a target that moves for ``moving_s`` and is then still until
    ``duration_s``."""

    name: str = "scene"
    duration_s: float = 0.0
    moving_s: float = 0.0

    def target_at(self, t: ArrayLike) -> FloatArray:
        """Target centre at times t (shape (n,), s) -> shape (n, 3), mm, base frame."""
        raise NotImplementedError

    def is_moving(self, t: float) -> bool:
        return t < self.moving_s


@dataclass
class StaticScene(Scene):
    """A target on a stand at ``position`` (shape (3,), mm)."""

    position: tuple[float, float, float] = (0.0, 0.0, -400.0)
    duration_s: float = 6.0
    name: str = "static"
    moving_s: float = 0.0

    def target_at(self, t: ArrayLike) -> FloatArray:
        n = np.atleast_1d(np.asarray(t, dtype=np.float64)).shape[0]
        return np.tile(np.asarray(self.position, dtype=np.float64), (n, 1))


@dataclass
class ConveyorScene(Scene):
    """A target riding a belt at height z along x from ``x_start`` to ``x_end`` at the
    nominal speed with sinusoidal ripple (±5 % at 1.5 Hz by default).

    Attributes:
        speed: nominal belt speed, mm/s.
        ripple: relative amplitude of the speed ripple.
        ripple_hz: ripple frequency, Hz.
        phase: ripple phase, rad (seeded per trial).
        y, z: belt mid-width and height, mm.
    """

    speed: float = 70.0
    ripple: float = 0.05
    ripple_hz: float = 1.5
    phase: float = 0.0
    x_start: float = -120.0
    x_end: float = 120.0
    y: float = 0.0
    z: float = -420.0
    name: str = "conveyor"
    duration_s: float = field(init=False)
    moving_s: float = field(init=False)

    def __post_init__(self) -> None:
        if not (self.speed > 0 and 0 <= self.ripple < 1 and self.x_end > self.x_start):
            raise ValueError("conveyor needs speed > 0, 0 ≤ ripple < 1 and x_end > x_start")
        self.duration_s = (self.x_end - self.x_start) / self.speed
        self.moving_s = self.duration_s

    def _x(self, t: FloatArray) -> FloatArray:
        w = 2.0 * math.pi * self.ripple_hz
        # x(t) = ∫ v (1 + a sin(w t + φ)) dt
        travelled = self.speed * (
            t + self.ripple / w * (math.cos(self.phase) - np.cos(w * t + self.phase))
        )
        out: FloatArray = self.x_start + travelled
        return out

    def target_at(self, t: ArrayLike) -> FloatArray:
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        x = self._x(np.minimum(tt, self.duration_s))
        return np.stack([x, np.full_like(x, self.y), np.full_like(x, self.z)], axis=-1)


def freehand_path(name: str, n: int = 2000) -> FloatArray:
    """A closed or open planar path, shape (n, 2), mm, centred on the origin."""
    s = np.linspace(0.0, 1.0, n)
    w = 2.0 * math.pi * s
    if name == "circle":
        pts = np.stack([80.0 * np.cos(w), 80.0 * np.sin(w)], axis=-1)
    elif name == "square":
        corners = np.array([[-75, -75], [75, -75], [75, 75], [-75, 75], [-75, -75.0]])
        seg = np.minimum((s * 4).astype(int), 3)
        f = (s * 4 - seg)[:, None]
        pts = corners[seg] * (1 - f) + corners[seg + 1] * f
    elif name == "figure_eight":
        # a Lissajous 1:2 curve: an upright "8" (the lemniscate below lies on its side)
        pts = np.stack([60.0 * np.sin(2.0 * w), 100.0 * np.sin(w)], axis=-1)
    elif name == "lemniscate":
        d = 1.0 + np.sin(w) ** 2
        pts = np.stack([100.0 * np.cos(w) / d, 100.0 * np.sin(w) * np.cos(w) / d], axis=-1)
    elif name == "zig_zag":
        xs = np.linspace(-90.0, 90.0, 7)
        ys = np.array([-60.0, 60.0] * 4)[:7]
        corners = np.stack([xs, ys], axis=-1)
        seg = np.minimum((s * 6).astype(int), 5)
        f = (s * 6 - seg)[:, None]
        pts = corners[seg] * (1 - f) + corners[seg + 1] * f
    elif name == "decreasing_spiral":
        turns = 3.0
        radius = 95.0 - 80.0 * s
        pts = np.stack([radius * np.cos(turns * w), radius * np.sin(turns * w)], axis=-1)
    else:
        raise ValueError(f"unknown freehand path {name!r}; choose one of {FREEHAND_PATHS}")
    return pts


_CLOSED_PATHS = ("circle", "square", "figure_eight", "lemniscate")


def _smooth_path(pts: FloatArray, closed: bool, sigma_mm: float) -> FloatArray:
    """Resample a polyline to 1 mm steps and smooth it with a Gaussian of ``sigma_mm``
    of arc length: a hand rounds the corners of a drawn square or zig-zag."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.arange(0.0, arc[-1], 1.0)
    dense = np.stack([np.interp(s, arc, pts[:, k]) for k in range(2)], axis=-1)
    half = int(4 * sigma_mm)
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma_mm) ** 2)
    kernel /= kernel.sum()
    padded = (
        np.pad(dense, ((half, half), (0, 0)), mode="wrap")
        if closed
        else np.pad(dense, ((half, half), (0, 0)), mode="edge")
    )
    out: FloatArray = np.stack(
        [np.convolve(padded[:, k], kernel, mode="valid") for k in range(2)], axis=-1
    )
    return out


def _curvature(pts: FloatArray) -> FloatArray:
    """Unsigned curvature along a 1 mm-step polyline, shape (n,), 1/mm."""
    d = np.gradient(pts, axis=0)
    dd = np.gradient(d, axis=0)
    num = np.abs(d[:, 0] * dd[:, 1] - d[:, 1] * dd[:, 0])
    out: FloatArray = num / np.maximum(np.linalg.norm(d, axis=1) ** 3, 1e-12)
    return out


@dataclass
class FreehandScene(Scene):
    """A hand moving the target along a named path in the horizontal plane z = ``z`` at
    about ``speed`` mm/s with ±``wander`` relative speed wander and a ``tremor_mm``
    tremor at ``tremor_hz``, then stopping and holding for ``hold_s``.

    Like a hand, it rounds corners (the path is smoothed over ``corner_mm`` of arc
    length) and slows down in tight curves by the two-thirds power law of human drawing
    movements (speed ∝ curvature^(−1/3)), at full speed on curves wider than
    ``full_speed_radius_mm``. The wander and tremor are seeded by ``seed``.
    """

    path: str = "circle"
    speed: float = 70.0
    wander: float = 0.2
    tremor_mm: float = 1.0
    tremor_hz: float = 6.0
    hold_s: float = 3.0
    center: tuple[float, float] = (0.0, 0.0)
    z: float = -380.0
    seed: int = 0
    corner_mm: float = 8.0
    full_speed_radius_mm: float = 60.0
    name: str = field(init=False)
    duration_s: float = field(init=False)
    moving_s: float = field(init=False)

    def __post_init__(self) -> None:
        self.name = self.path
        pts = _smooth_path(freehand_path(self.path), self.path in _CLOSED_PATHS, self.corner_mm)
        seglen = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        self._arc = np.concatenate([[0.0], np.cumsum(seglen)])
        self._pts = pts
        # two-thirds power law: v ∝ κ^(−1/3), capped at full speed
        kappa0 = 1.0 / self.full_speed_radius_mm
        self._slow = (kappa0 / np.maximum(_curvature(pts), kappa0)) ** (1.0 / 3.0)
        rng = np.random.default_rng(self.seed)
        # Speed wander: a sum of three slow sinusoids, scaled to ±wander.
        self._wander_f = rng.uniform(0.15, 0.6, 3)
        self._wander_phase = rng.uniform(0, 2 * math.pi, 3)
        self._tremor_dir = rng.normal(size=3)
        self._tremor_dir /= np.linalg.norm(self._tremor_dir)
        self._tremor_phase = float(rng.uniform(0, 2 * math.pi))
        # Integrate the arc length over time on a fine grid until the path is done.
        dt = 0.002
        t_grid, s_grid = [0.0], [0.0]
        while s_grid[-1] < self._arc[-1]:
            t = t_grid[-1]
            slow = float(np.interp(s_grid[-1], self._arc, self._slow))
            s_grid.append(s_grid[-1] + self._speed(t) * slow * dt)
            t_grid.append(t + dt)
        self._t_grid = np.asarray(t_grid)
        self._s_grid = np.minimum(np.asarray(s_grid), self._arc[-1])
        self.moving_s = float(self._t_grid[-1])
        self.duration_s = self.moving_s + self.hold_s

    def _speed(self, t: float) -> float:
        wobble = np.sum(np.sin(2 * math.pi * self._wander_f * t + self._wander_phase)) / 3.0
        return self.speed * (1.0 + self.wander * float(wobble))

    def target_at(self, t: ArrayLike) -> FloatArray:
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        s = np.interp(np.minimum(tt, self.moving_s), self._t_grid, self._s_grid)
        xy = np.stack([np.interp(s, self._arc, self._pts[:, k]) for k in range(2)], axis=-1)
        pos = np.column_stack([xy + np.asarray(self.center), np.full(len(tt), self.z)])
        # tremor while the hand moves, fading out over the first 0.3 s of the hold
        fade = np.clip(1.0 - (tt - self.moving_s) / 0.3, 0.0, 1.0)
        tremor = self.tremor_mm * np.sin(2 * math.pi * self.tremor_hz * tt + self._tremor_phase)
        out: FloatArray = pos + (fade * tremor)[:, None] * self._tremor_dir
        return out
