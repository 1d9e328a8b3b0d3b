"""The marker detector's settings and what it reports
(:mod:`csm_console.controller.vision.detector`).

:class:`DetectorConfig` holds the thresholds, search window and accepted shapes of the
two markers, validated at construction; a :class:`MarkerDetection` is one marker in one
frame (its sub-pixel image position in px, or LOST), a :class:`FrameDetections` both
markers of one camera's frame. Pure data: the detector, the tracking, the console and
the recordings share these without importing the detection itself.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.arrays import FloatArray

__all__ = [
    "LOST",
    "DetectorConfig",
    "FrameDetections",
    "FrameDetector",
    "MarkerDetection",
    "MarkerStatus",
]


def _check_range(value: tuple[float, float], name: str, upper: float = math.inf) -> None:
    try:
        lo, hi = (float(t) for t in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a (min, max) pair of numbers; got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi <= upper):
        bound = "" if math.isinf(upper) else f" ≤ {upper}"
        raise ValueError(f"{name} must satisfy 0 < min < max{bound}; got {value!r}")


@dataclass(frozen=True)
class DetectorConfig:
    """Marker detector settings.

    Attributes:
        threshold: the ring's binarisation threshold, grey levels (pixels above it are
            marker); default halfway between the expected background (40) and ring
            (150) levels; ``None`` = Otsu's threshold, per searched region, but at least
            ``background + min_contrast``.
        background: expected background grey level, subtracted before the centroid.
        disc_threshold: the disc's binarisation threshold, between the ring's level
            (150) and the disc's (250): the bright disc is found even over the ring.
        disc_floor: grey level subtracted before the disc's centroid where the ring
            (or a blur tail) is next to it (the ring level plus a few noise σ), so that
            ring pixels weigh nothing; with only background around it, the level
            around it is subtracted instead (an unbiased coverage centroid).
        window_half_px: half-size of the search window around a hint, px. A blob is
            only accepted if it lies in the window (or the image) with a margin of
            dilate_px + tail_px + 1 px, so the window must exceed the marker's radius
            by that: with the defaults, a ring found in the window is at most ~23 px
            from the hint, a disc ~30 px.
        disc_radius_px: accepted disc radius range (min, max), px.
        ring_outer_radius_px: accepted ring outer radius range (min, max), px.
        ring_inner_ratio: accepted ratio hole radius / outer radius (min, max).
        max_aspect: largest accepted ratio of a blob's principal axes (1 = circle): a
            disc seen 60° off its normal reads ~2 at the disc threshold, a merge or a
            blur streak more.
        ring_consistency_px: largest accepted distance between the centroids of a
            ring's outer circle and of its hole, px (a blob merged with the ring, or
            stuck to it, pulls them apart).
        min_contrast: with Otsu, the lowest accepted threshold above ``background``,
            grey levels (Otsu splits the read noise of a frame without markers).
        dilate_px: dilation of a marker's region before the centroid, px, so that it
            takes in the anti-aliased edge pixels.
        tail_px, tail_fraction: before that dilation the region grows, up to tail_px
            from the thresholded blob, through pixels brighter than background +
            tail_fraction·(threshold − background): the faint tails of motion blur.
        full_frame_recovery: with a hint, a marker not found in its window is searched
            in the full frame (the match nearest the hint wins). False: it is LOST, and
            recovery is the caller's (it drops the hint): a marker that left the
            window is then never read off a look-alike elsewhere in the frame (a
            highlight, a second ring, a printed "o"; docs/vision.md). Default on (the
            behaviour the reference trials pin).
        adaptive: detect with :class:`csm_console.controller.vision.adaptive.AdaptiveDetector`
            (local levels in the search window, a relaxed search for blurred markers, a
            gate on the distance from the hint; docs/vision.md) instead of the fixed
            thresholds alone; built by
            :func:`csm_console.controller.vision.adaptive.make_detector`. Default off
            (the reference trials pin the fixed detector).

    The radius of a blob is that of the circle with its contour's area, corrected by
    half a pixel for the contour running through the boundary pixels' centres.
    The default ranges cover Ø 8 mm and Ø 24 mm markers 1.3–1.9 m from a camera of
    1200–1800 px focal length, motion blur included (a small blurred disc's blob at
    the disc threshold measures ~0.75 px less than its true radius).
    """

    threshold: float | None = 95.0
    background: float = 40.0
    disc_threshold: float = 200.0
    disc_floor: float = 156.0
    window_half_px: int = 40
    disc_radius_px: tuple[float, float] = (1.5, 7.0)
    ring_outer_radius_px: tuple[float, float] = (6.0, 20.0)
    ring_inner_ratio: tuple[float, float] = (0.4, 0.8)
    max_aspect: float = 2.5
    ring_consistency_px: float = 0.15
    min_contrast: float = 40.0
    dilate_px: int = 1
    tail_px: int = 3
    tail_fraction: float = 0.2
    full_frame_recovery: bool = True
    adaptive: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.background) and 0.0 <= self.background < 255.0):
            raise ValueError(f"background must be in [0, 255); got {self.background}")
        if self.threshold is not None:
            if not (math.isfinite(self.threshold) and 0.0 <= self.threshold < 255.0):
                raise ValueError(f"threshold must be in [0, 255) or None; got {self.threshold}")
            if self.threshold <= self.background:
                raise ValueError(
                    f"threshold ({self.threshold}) must be above background ({self.background})"
                )
        if not (self.background < self.disc_floor < self.disc_threshold < 255.0):
            raise ValueError(
                "need background < disc_floor < disc_threshold < 255; got "
                f"{self.background}, {self.disc_floor}, {self.disc_threshold}"
            )
        if not (math.isfinite(self.min_contrast) and self.min_contrast > 0.0):
            raise ValueError(f"min_contrast must be positive; got {self.min_contrast}")
        for name in ("window_half_px", "dilate_px", "tail_px"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{name} must be an int; got {value!r}")
        if self.window_half_px < 1:
            raise ValueError(f"window_half_px must be ≥ 1; got {self.window_half_px}")
        if self.dilate_px < 0 or self.tail_px < 0:
            raise ValueError(
                f"dilate_px and tail_px must be ≥ 0; got {self.dilate_px}, {self.tail_px}"
            )
        for name in ("full_frame_recovery", "adaptive"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool; got {getattr(self, name)!r}")
        if not (math.isfinite(self.tail_fraction) and 0.0 < self.tail_fraction < 1.0):
            raise ValueError(f"tail_fraction must be in (0, 1); got {self.tail_fraction}")
        _check_range(self.disc_radius_px, "disc_radius_px")
        _check_range(self.ring_outer_radius_px, "ring_outer_radius_px")
        _check_range(self.ring_inner_ratio, "ring_inner_ratio", upper=1.0)
        if not (math.isfinite(self.max_aspect) and self.max_aspect >= 1.0):
            raise ValueError(f"max_aspect must be ≥ 1; got {self.max_aspect}")
        if not (math.isfinite(self.ring_consistency_px) and self.ring_consistency_px > 0.0):
            raise ValueError(
                f"ring_consistency_px must be positive; got {self.ring_consistency_px}"
            )

    @property
    def marker_level(self) -> float:
        """The lowest grey level that counts as a marker: the fixed threshold, or the
        background plus the minimum contrast (the floor under Otsu's threshold)."""
        return self.threshold if self.threshold is not None else self.background + self.min_contrast


class MarkerStatus(enum.Enum):
    """How a marker was found in a frame."""

    FOUND_WINDOW = "found_window"
    """In the search window around the hint."""
    FOUND_FULL_FRAME = "found_full_frame"
    """By the full-frame search (no hint, or not found in the window)."""
    LOST = "lost"
    """Not found (out of view, merged with the other marker, clipped, ambiguous)."""


@dataclass(frozen=True, eq=False)
class MarkerDetection:
    """One marker in one frame (compared by identity: it holds an array).

    Attributes:
        status: how it was found, or LOST.
        uv: its sub-pixel image position, shape (2,), px; None when LOST.
        area_px: its thresholded area (pixels above the threshold; for the ring the
            annulus only), px²; 0 when LOST.
        occluded: the disc covered part of the ring, or sat against its hole's edge,
            and the ring's centre comes from its outer edge alone or from circles
            fitted to its visible edges (less precise than a clean centroid).
    """

    status: MarkerStatus
    uv: FloatArray | None
    area_px: float = 0.0
    occluded: bool = False

    def __post_init__(self) -> None:
        if (self.status is MarkerStatus.LOST) != (self.uv is None):
            raise ValueError("uv must be None exactly when the status is LOST")
        if self.uv is not None:
            uv = np.array(self.uv, dtype=np.float64)
            if uv.shape != (2,) or not (math.isfinite(uv[0]) and math.isfinite(uv[1])):
                raise ValueError(f"uv must be a finite (2,) array; got {self.uv!r}")
            uv.setflags(write=False)
            object.__setattr__(self, "uv", uv)

    @property
    def found(self) -> bool:
        """True unless LOST."""
        return self.status is not MarkerStatus.LOST


LOST = MarkerDetection(MarkerStatus.LOST, None, 0.0)


@dataclass(frozen=True)
class FrameDetections:
    """Both markers in one frame of one camera."""

    disc: MarkerDetection
    ring: MarkerDetection


class FrameDetector(Protocol):
    """What the tracking loop needs of a detector: both markers in one grey frame
    (``image`` (H, W) uint8; each hint shape (2,), px, or None)."""

    def detect(
        self,
        image: NDArray[np.uint8],
        disc_hint: ArrayLike | None = None,
        ring_hint: ArrayLike | None = None,
    ) -> FrameDetections: ...
