"""The markers' measurement noise, identified from frames held at rest (docs/math.md §5).

The pre-plan holds the robot still for a few extra frames at a spread of its poses
(:class:`csm_console.controller.control.preplan.PreplanRunner`); the target ring, where it is in
view and still, is in those frames too. Each held pose gives, per camera and marker, the spread
of the detected centroid about its mean over the hold; the noise is their robust pool,
and its growth with the marker's apparent size is fitted across the poses. The target
filter takes the ring's noise as its measurement noise
(:meth:`csm_console.controller.math.target_filter.TargetVelocityFilter.set_measurement_noise`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.stats import chi2

from csm_console.controller.arrays import FloatArray

__all__ = ["MarkerNoise", "NoiseModel", "identify_noise", "pooled_noise"]

MIN_HOLD_FRAMES = 3  # a hold shorter than this gives no usable spread
NOISE_FLOOR_PX = 1e-3  # a noise-free render still has its centroid's rounding


def pooled_noise(uv: ArrayLike) -> tuple[float, FloatArray]:
    """The centroid's noise of one camera and marker from held frames.

    Args:
        uv: the centroid in each held frame, shape (poses, frames, 2), px (NaN where not
            seen; a pose needs ≥ :data:`MIN_HOLD_FRAMES` frames seen).
    Returns:
        (σ, px: the median over the poses of each pose's variance about its own mean,
        u and v pooled with their degrees of freedom (eq. W1), as a standard deviation,
        scaled to the mean by the χ² median's ratio (eq. W2); the per-pose σ, shape
        (poses,), NaN where unusable). σ is NaN when no pose is usable.
    """
    a = np.asarray(uv, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 2:
        raise ValueError(f"held centroids must have shape (poses, frames, 2); got {a.shape}")
    per_pose = np.full(a.shape[0], math.nan)
    dof = np.zeros(a.shape[0])
    for p, frames in enumerate(a):
        seen = frames[np.all(np.isfinite(frames), axis=1)]
        if len(seen) < MIN_HOLD_FRAMES:
            continue
        dev = seen - seen.mean(axis=0)
        dof[p] = 2 * (len(seen) - 1)
        per_pose[p] = float(np.sqrt(np.sum(dev * dev) / dof[p]))  # (W1)
    ok = np.isfinite(per_pose)
    if not ok.any():
        return math.nan, per_pose
    # the median is robust to a pose where the other marker crossed this one; a median
    # of χ²_k/k variances sits below their mean by the χ²'s median-to-mean ratio (W2)
    k = float(np.median(dof[ok]))
    median_ratio = float(chi2.median(k)) / k
    sigma = math.sqrt(float(np.median(per_pose[ok] ** 2)) / median_ratio)
    return max(sigma, NOISE_FLOOR_PX), per_pose


@dataclass(frozen=True)
class MarkerNoise:
    """One camera's identified noise of one marker.

    Attributes:
        sigma_px: the centroid's noise, 1σ per image axis, px.
        area_px: the marker's median apparent area over the held poses, px².
        size_exponent: β of σ ∝ area^β fitted over the poses (NaN with fewer than three
            poses or no spread of sizes): how the noise grows with the marker's size.
        poses: how many held poses it comes from.
    """

    sigma_px: float
    area_px: float
    size_exponent: float
    poses: int

    def at_area(self, area_px: float) -> float:
        """The noise at another apparent area (px²), through the fitted size law (its
        own σ where none was fitted), px."""
        if not (math.isfinite(self.size_exponent) and area_px > 0 and self.area_px > 0):
            return self.sigma_px
        return float(self.sigma_px * (area_px / self.area_px) ** self.size_exponent)

    def to_dict(self) -> dict[str, Any]:
        return {
            "sigma_px": self.sigma_px,
            "area_px": self.area_px,
            "size_exponent": None if math.isnan(self.size_exponent) else self.size_exponent,
            "poses": self.poses,
        }

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> MarkerNoise:
        beta = doc.get("size_exponent")
        return cls(
            sigma_px=float(doc["sigma_px"]),
            area_px=float(doc["area_px"]),
            size_exponent=math.nan if beta is None else float(beta),
            poses=int(doc["poses"]),
        )


@dataclass(frozen=True)
class NoiseModel:
    """The markers' noise per camera, as the pre-plan identified it.

    Attributes:
        disc: the end-effector disc's noise, one per camera.
        ring: the target ring's, one per camera, or None for a camera where the ring
            was not in view and still during the holds.
        frames: frames held per pose.
    """

    disc: tuple[MarkerNoise, ...]
    ring: tuple[MarkerNoise | None, ...]
    frames: int

    def ring_sigma_px(self) -> FloatArray | None:
        """The target filter's measurement noise, 1σ per coordinate [u¹ v¹ u² v² …],
        shape (2N,), px; None unless the ring was identified in every camera."""
        if any(r is None for r in self.ring):
            return None
        return np.repeat([r.sigma_px for r in self.ring if r is not None], 2)

    def to_dict(self) -> dict[str, Any]:
        return {
            "disc": [d.to_dict() for d in self.disc],
            "ring": [None if r is None else r.to_dict() for r in self.ring],
            "frames": self.frames,
        }

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> NoiseModel:
        return cls(
            disc=tuple(MarkerNoise.from_dict(d) for d in doc["disc"]),
            ring=tuple(None if r is None else MarkerNoise.from_dict(r) for r in doc["ring"]),
            frames=int(doc["frames"]),
        )


def _size_exponent(per_pose: FloatArray, areas: FloatArray) -> float:
    """β of log σ_p = c + β log area_p, least squares over the usable poses (eq. W3)."""
    ok = np.isfinite(per_pose) & (per_pose > 0) & np.isfinite(areas) & (areas > 0)
    if ok.sum() < 3:
        return math.nan
    x, y = np.log(areas[ok]), np.log(per_pose[ok])
    if float(np.ptp(x)) < 0.1:  # under ~10 % spread of sizes: no law to see
        return math.nan
    return float(np.polyfit(x, y, 1)[0])  # (W3)


def _marker(uv: FloatArray, area: FloatArray) -> MarkerNoise | None:
    sigma, per_pose = pooled_noise(uv)
    if not math.isfinite(sigma):
        return None
    usable = np.isfinite(per_pose)
    areas = np.full(len(per_pose), math.nan)
    areas[usable] = np.nanmedian(area[usable], axis=1)
    return MarkerNoise(
        sigma_px=sigma,
        area_px=float(np.nanmedian(areas[usable])),
        size_exponent=_size_exponent(per_pose, areas),
        poses=int(usable.sum()),
    )


def identify_noise(
    disc_uv: ArrayLike, disc_area: ArrayLike, ring_uv: ArrayLike, ring_area: ArrayLike
) -> NoiseModel | None:
    """The noise model of held frames.

    Args:
        disc_uv: the disc's centroid, shape (cameras, poses, frames, 2), px (NaN: not seen).
        disc_area: its area, shape (cameras, poses, frames), px² (NaN: not seen).
        ring_uv, ring_area: the same for the target ring.
    Returns:
        The model, or None when the disc gave no usable pose in some camera.
    """
    d_uv, d_area = np.asarray(disc_uv, float), np.asarray(disc_area, float)
    r_uv, r_area = np.asarray(ring_uv, float), np.asarray(ring_area, float)
    if d_uv.ndim != 4 or d_uv.shape != r_uv.shape or d_area.shape != d_uv.shape[:3]:
        raise ValueError(
            "held frames must be (cameras, poses, frames, 2) centroids with "
            f"(cameras, poses, frames) areas; got {d_uv.shape}, {d_area.shape}"
        )
    if r_area.shape != d_area.shape:
        raise ValueError(f"ring areas must have shape {d_area.shape}; got {r_area.shape}")
    disc = [_marker(d_uv[c], d_area[c]) for c in range(d_uv.shape[0])]
    if any(d is None for d in disc):
        return None
    ring = tuple(_marker(r_uv[c], r_area[c]) for c in range(r_uv.shape[0]))
    return NoiseModel(
        disc=tuple(d for d in disc if d is not None), ring=ring, frames=int(d_uv.shape[2])
    )
