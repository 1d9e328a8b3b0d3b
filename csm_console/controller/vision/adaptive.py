"""A marker detector that reads the grey levels where it looks, and gates what it reports
(issue 34, docs/vision.md): the fixed-threshold search of :class:`MarkerDetector` where
the window's levels are the nominal ones, else the same search on the window mapped
onto its own levels, then a relaxed blob search for what blur leaves of a marker;
every report gated.

Per marker with a hint (the disc first, then the ring, the found disc blanked), in the
window of half-size ``window_half_px`` around the hint:

- **levels** (:func:`window_levels`, :func:`flatten`): the background (the window's
  median), the noise σ (from neighbouring pixels' differences), the marker's peak (the
  brightest 3 × 3 mean within ``peak_radius_px`` of the hint, found discs blanked), and
  the tilt of the background around the marker, taken out (a flare's halo, a gradient);
1. **as seen**: :meth:`MarkerDetector.find_marker` with the fixed thresholds. Where the
   levels are nominal (background, peak and tilt near the configured ones: a clean
   frame) its report stands (the fixed detector's, to the bit); elsewhere it is kept
   only in case 2 fails;
2. **local levels** (:func:`normalise`): the flattened window mapped affinely so that
   its background reads as the configured background and its peak as the marker's
   level (``disc_level``, ``ring_level``), and searched as in 1 (exposure, gain, gamma
   and a shadow over the whole marker change the levels, not the shape); blurred first
   where the noise is heavy (contrast under ``smooth_snr`` σ, :func:`smooth`), else
   retried blurred; then retried with its shading divided out (:func:`shade_corrected`:
   a shadow's edge across the marker);
3. **relaxed** (:func:`relaxed_blob`): in the normalised window, the component of pixels
   above a cut (half the disc's contrast, a quarter of the ring's) nearest the hint, of
   the marker's size and with an aspect up to ``relaxed_aspect`` (motion blur streaks a
   disc, fills a ring's hole and splits its band into two lobes), centred by the
   intensity-weighted centroid of the component grown by ``tail_px`` (a centred blur
   kernel leaves that centroid on the marker's centre).

Gates: a window whose peak stands less than max(``min_contrast``, ``min_snr`` · σ) above
its background, or where fewer pixels than the smallest marker's stand above half that
contrast (a hot pixel), holds no marker (noise is never stretched into one); a report
farther than ``gate_px`` from the hint, or not symmetric about its centre
(:func:`symmetric`: a marker cut by a shadow's or an occluder's edge), is rejected at
every stage, so that a look-alike in the window (a highlight, a second ring, a printed
"o") does not pass for an absent marker (it reads LOST). Without a hint, or not found in
the window while the base settings' ``full_frame_recovery`` is on: the full-frame search
of :class:`MarkerDetector` for a unique match (never the match nearest the hint, which
is a look-alike when the marker is not there). :func:`make_detector` builds this
detector or the fixed one from a :class:`DetectorConfig` (its ``adaptive``).

Pixel convention (OpenCV's): ``image[v, u]`` is centred on the image point (u, v).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.vision.detector import MarkerDetector
from csm_console.controller.vision.markers import (
    LOST,
    DetectorConfig,
    FrameDetections,
    FrameDetector,
    MarkerDetection,
    MarkerStatus,
)

__all__ = [
    "AdaptiveConfig",
    "AdaptiveDetector",
    "WindowLevels",
    "flatten",
    "make_detector",
    "normalise",
    "relaxed_blob",
    "shade_corrected",
    "smooth",
    "symmetric",
    "window_levels",
]

UInt8Array = NDArray[np.uint8]

# σ of a normal distribution per median absolute deviation
_MAD_TO_SIGMA = 1.4826
# stage 3's cut, as a fraction of the contrast: the disc's, the ring's
_DISC_CUT, _RING_CUT = 0.5, 0.25
# the largest distance between a blob's centroid and its enclosing circle's centre, px
_SYMMETRY_PX = 1.0
# a window's levels are nominal (stage 1 first) within these of the configured ones:
# its background (grey levels), its peak (a fraction of the contrast), the rise of its
# background's plane across the marker (grey levels)
_NOMINAL_BACKGROUND, _NOMINAL_PEAK, _NOMINAL_TILT = 5.0, 0.12, 4.0
# the shading's structuring element (shade_corrected): wider than the largest disc
# (Ø 14 px) and ring band (12 px), px
_SHADING_PX = 17


@dataclass(frozen=True)
class AdaptiveConfig:
    """The adaptive detector's settings.

    Attributes:
        base: the fixed-threshold detector's settings (its thresholds, shapes, window;
            with ``full_frame_recovery`` a marker not in its window is searched in the
            full frame, a unique match).
        disc_level, ring_level: the markers' grey levels on the fixed thresholds' scale
            (the disc saturating, the ring a white print): a window's levels are mapped
            onto them (stage 2).
        gate_px: a report farther than this from the hint is rejected, px (the hint's
            error: the tracking loop's prediction is good to a few px).
        min_contrast: the least peak − background of a window holding a marker, grey
            levels.
        min_snr: the same, in units of the window's noise σ.
        peak_radius_px: the marker's peak is looked for this far from the hint, px
            (None: the largest radius of that marker plus 2 px).
        smooth_snr: below this contrast, in units of the noise σ, stages 2 and 3 search
            the window blurred by a Gaussian of σ = 1 px (:func:`smooth`).
        relaxed: run stage 3 (the blob search for blurred markers).
        relaxed_aspect: stage 3's largest ratio of a blob's principal axes.
        relaxed_streak_px: stage 3's largest blur length, px: a blob may be this much
            longer than the marker.
    """

    base: DetectorConfig = field(default_factory=DetectorConfig)
    disc_level: float = 250.0
    ring_level: float = 150.0
    gate_px: float = 8.0
    min_contrast: float = 12.0
    min_snr: float = 5.0
    peak_radius_px: float | None = None
    smooth_snr: float = 12.0
    relaxed: bool = True
    relaxed_aspect: float = 6.0
    relaxed_streak_px: float = 16.0

    def __post_init__(self) -> None:
        b = self.base
        if not isinstance(b, DetectorConfig):
            raise ValueError(f"base must be a DetectorConfig; got {type(b).__name__}")
        if not (b.marker_level < self.ring_level < b.disc_threshold < self.disc_level <= 255.0):
            raise ValueError(
                "need the ring's threshold < ring_level < disc_threshold < disc_level ≤ 255; "
                f"got {b.marker_level}, {self.ring_level}, {b.disc_threshold}, {self.disc_level}"
            )
        for name in ("gate_px", "min_contrast", "min_snr", "smooth_snr", "relaxed_streak_px"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be positive; got {value}")
        if self.peak_radius_px is not None and not (
            math.isfinite(self.peak_radius_px) and self.peak_radius_px > 0.0
        ):
            raise ValueError(f"peak_radius_px must be positive or None; got {self.peak_radius_px}")
        if not (math.isfinite(self.relaxed_aspect) and self.relaxed_aspect >= 1.0):
            raise ValueError(f"relaxed_aspect must be ≥ 1; got {self.relaxed_aspect}")
        if not isinstance(self.relaxed, bool):
            raise ValueError(f"relaxed must be a bool; got {self.relaxed!r}")


@dataclass(frozen=True)
class WindowLevels:
    """A search window's grey levels.

    Attributes:
        background: the window's median, grey levels.
        sigma: its noise, 1.4826 / √2 × the median absolute difference of horizontal
            neighbours (at least 1), grey levels.
        peak: the brightest 3 × 3 mean near the hint, grey levels.
        tilt: the slope of its background's plane (:func:`flatten`), grey levels per
            px; 0 before it is fitted.
    """

    background: float
    sigma: float
    peak: float
    tilt: float = 0.0

    @property
    def contrast(self) -> float:
        """peak − background, grey levels."""
        return self.peak - self.background


def window_levels(
    window: UInt8Array,
    hint: tuple[float, float],
    peak_radius_px: float,
    blank: Sequence[tuple[float, float, float]] = (),
) -> WindowLevels:
    """The background, noise and peak of a search window.

    Args:
        window: grey window, shape (h, w), uint8, ``window[v, u]``.
        hint: the marker's predicted position (u, v), window px.
        peak_radius_px: the peak is the brightest 3 × 3 mean within this of ``hint``, px.
        blank: circles (u, v, radius), window px, painted with the background before the
            peak is taken (a found disc in the ring's window).
    """
    background = float(np.median(window))
    # noise from neighbours' differences: a shadow's edge or a second level in the
    # window leaves their median alone (σ of a difference is √2 σ)
    diff = np.abs(np.diff(window.astype(np.int16), axis=1))
    sigma = max(1.0, _MAD_TO_SIGMA * float(np.median(diff)) / math.sqrt(2.0))
    grey = window
    if blank:
        grey = window.copy()
        for u, v, r in blank:
            cv2.circle(grey, (round(u), round(v)), math.ceil(r), round(background), -1)
    peak = _peak(grey.astype(np.float32), hint, peak_radius_px)
    return WindowLevels(background, sigma, background if peak is None else peak)


def _peak(grey: NDArray[np.float32], hint: tuple[float, float], radius_px: float) -> float | None:
    """The brightest 3 × 3 mean of ``grey`` ((h, w), float32) within ``radius_px`` of
    ``hint`` (window px), or None if no pixel is that close."""
    mean3 = cv2.blur(grey, (3, 3), borderType=cv2.BORDER_REPLICATE)
    h, w = grey.shape
    vv, uu = np.ogrid[0:h, 0:w]
    near = (uu - hint[0]) ** 2 + (vv - hint[1]) ** 2 <= radius_px**2
    return float(mean3[near].max()) if np.any(near) else None


def smooth(
    grey: NDArray[np.float32], hint: tuple[float, float], radius_px: float, levels: WindowLevels
) -> tuple[NDArray[np.float32], WindowLevels]:
    """``grey`` ((h, w), float32) blurred by a Gaussian of σ = 1 px (5 × 5), and its
    levels after that (the peak within ``radius_px`` of ``hint`` again, the noise σ
    divided by 2√π, a Gaussian's gain on white noise): heavy noise breaks a marker's
    band and fills its hole at the threshold; the symmetric kernel keeps the centroid."""
    out: NDArray[np.float32] = cv2.GaussianBlur(
        grey, (5, 5), 1.0, borderType=cv2.BORDER_REPLICATE
    ).astype(np.float32, copy=False)
    peak = _peak(out, hint, radius_px)
    sigma = levels.sigma / (2.0 * math.sqrt(math.pi))
    return out, WindowLevels(
        levels.background, sigma, levels.peak if peak is None else peak, levels.tilt
    )


def shade_corrected(
    grey: NDArray[np.float32],
    hint: tuple[float, float],
    radius_px: float,
    levels: WindowLevels,
    size_px: int,
) -> tuple[NDArray[np.float32], WindowLevels]:
    """``grey`` ((h, w), float32) with its shading divided out, and its levels after
    that: a shadow multiplies the light, marker and background alike.

    The shading B is the grey-level opening of ``grey`` (3 × 3 mean) by an ellipse of
    ``size_px``, wider than a marker's disc or band: it takes the marker out and keeps
    a shadow's straight edge where it is. The result is ``levels.background`` ·
    (1 + (grey − B) / max(B, 4, 2σ)): the background at ``levels.background`` on either
    side of the edge, the marker at the same multiple of it; the peak is measured again
    within ``radius_px`` of ``hint`` (window px)."""
    mean3 = cv2.blur(grey, (3, 3), borderType=cv2.BORDER_REPLICATE)
    se = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size_px, size_px))
    shading = cv2.morphologyEx(mean3, cv2.MORPH_OPEN, se, borderType=cv2.BORDER_REPLICATE)
    floor = np.float32(max(4.0, 2.0 * levels.sigma))
    ratio = (grey - shading) / np.maximum(shading, floor)
    out: NDArray[np.float32] = (np.float32(levels.background) * (1.0 + ratio)).astype(np.float32)
    peak = _peak(out, hint, radius_px)
    return out, WindowLevels(
        levels.background, levels.sigma, levels.peak if peak is None else peak, levels.tilt
    )


def flatten(
    window: UInt8Array, hint: tuple[float, float], radius_px: float, levels: WindowLevels
) -> tuple[NDArray[np.float32], WindowLevels]:
    """``window`` less the tilt of its background around the marker (a flare's halo, a
    gradient of light), and its levels after that.

    A plane a + b·u + c·v is fitted by least squares to the background pixels within
    ``radius_px`` of ``hint`` (window px): those between half the contrast below and
    half above ``levels.background``, not within 2 px of a brighter one (the marker's).
    The plane's slope is taken out, its level at the hint kept: the flattened window
    (float32, (h, w)), whose background is that level and whose peak is its brightest
    3 × 3 mean within ``radius_px`` of the hint. With fewer than 30 such pixels the
    window is returned as it is.
    """
    grey = window.astype(np.float32)
    h, w = window.shape
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
    du, dv = uu - np.float32(hint[0]), vv - np.float32(hint[1])
    near = du * du + dv * dv <= radius_px * radius_px
    half = 0.5 * levels.contrast
    bright = (grey > levels.background + half).view(np.uint8)
    marker = cv2.dilate(bright, np.ones((5, 5), np.uint8)) > 0
    use = near & ~marker & (grey > levels.background - half)
    if np.count_nonzero(use) < 30:
        return grey, levels
    A = np.stack([np.ones(np.count_nonzero(use)), du[use], dv[use]], axis=1).astype(np.float64)
    coef, *_ = np.linalg.lstsq(A, grey[use].astype(np.float64), rcond=None)
    flat = grey - (np.float32(coef[1]) * du + np.float32(coef[2]) * dv)
    peak = _peak(flat, hint, radius_px)
    return flat, WindowLevels(
        float(coef[0]),
        levels.sigma,
        levels.peak if peak is None else peak,
        math.hypot(float(coef[1]), float(coef[2])),
    )


def normalise(
    window: NDArray[np.uint8] | NDArray[np.float32],
    levels: WindowLevels,
    background: float,
    level: float,
) -> UInt8Array:
    """``window`` ((h, w), grey levels) mapped affinely so that ``levels.background``
    reads ``background`` and ``levels.peak`` reads ``level`` (grey levels), rounded and
    clipped to uint8. Needs ``levels.contrast > 0``."""
    gain = (level - background) / levels.contrast
    out = (window.astype(np.float32) - np.float32(levels.background)) * np.float32(gain)
    out += np.float32(background)
    np.clip(np.rint(out), 0.0, 255.0, out=out)
    return out.astype(np.uint8)


def relaxed_blob(
    window: UInt8Array,
    hint: tuple[float, float],
    background: float,
    level: float,
    radius_px: tuple[float, float],
    *,
    max_aspect: float,
    streak_px: float,
    tail_px: int,
    ring: bool,
) -> tuple[tuple[float, float], float] | None:
    """Stage 3: a blurred marker in a normalised window: the component above a cut
    (half the contrast for the disc, a quarter for the ring) nearest the hint.

    Args:
        window: the normalised window (background ``background``, the marker's peak
            ``level``), shape (h, w), uint8.
        hint: the marker's predicted position (u, v), window px.
        radius_px: the marker's (outer) radius range (min, max), px.
        max_aspect: the largest ratio of the blob's principal axes.
        streak_px: how much longer than the marker a blob may be (blur), px.
        tail_px: the blob's centroid region: the component grown by this, px.
        ring: the blob is the ring's (its width at least 1.2 × the least radius) rather
            than the disc's (its width at most 2 × the largest radius + 2 px).

    Returns:
        The intensity-weighted centroid (u, v), window px, and the component's area, px²;
        None when no component has the marker's size and shape (or it touches the
        window's edge), or its centroid is more than 1 px from the centre of its
        enclosing circle (not symmetric: cut by a shadow's or an occluder's edge).
    """
    # a blurred ring is two lobes beside a smeared hole: a lower cut joins them
    cut = background + (_RING_CUT if ring else _DISC_CUT) * (level - background)
    binary = (window > cut).view(np.uint8)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(binary, connectivity=8)
    h, w = window.shape
    lo, hi = radius_px
    best: tuple[float, int] | None = None
    for i in range(1, n):
        x, y, bw, bh, area = (int(t) for t in stats[i])
        if x < 1 or y < 1 or x + bw > w - 1 or y + bh > h - 1:
            continue
        if area < math.pi * lo * lo * (0.3 if ring else 1.0):
            continue
        m = cv2.moments((labels[y : y + bh, x : x + bw] == i).view(np.uint8), binaryImage=True)
        mu20, mu02, mu11 = m["mu20"] / m["m00"], m["mu02"] / m["m00"], m["mu11"] / m["m00"]
        half, root = 0.5 * (mu20 + mu02), math.sqrt(0.25 * (mu20 - mu02) ** 2 + mu11 * mu11)
        major = 4.0 * math.sqrt(max(half + root, 0.0)) + 1.0  # full axes, px
        minor = 4.0 * math.sqrt(max(half - root, 0.0)) + 1.0
        if major / minor > max_aspect or major > 2.0 * hi + streak_px:
            continue
        if (ring and minor < 1.2 * lo) or (not ring and minor > 2.0 * hi + 2.0):
            continue
        d2 = (cents[i][0] - hint[0]) ** 2 + (cents[i][1] - hint[1]) ** 2
        if best is None or d2 < best[0]:
            best = (d2, i)
    if best is None:
        return None
    i = best[1]
    own = (labels == i).view(np.uint8)
    k = 2 * tail_px + 1
    region = cv2.dilate(own, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))) > 0
    others = (labels > 0) & (labels != i)
    if np.any(others):
        region &= ~(cv2.dilate(others.view(np.uint8), np.ones((3, 3), np.uint8)) > 0)
    weights = np.where(region, np.maximum(window.astype(np.float32) - background, 0.0), 0.0)
    m = cv2.moments(weights.astype(np.float32))
    if not m["m00"] > 0.0:
        return None
    u, v = m["m10"] / m["m00"], m["m01"] / m["m00"]
    # a centred blur keeps the blob symmetric about its centre: its centroid is its
    # extent's middle; a marker cut by an edge (a shadow's, an occluder's) is not
    pts = cv2.findNonZero(own)
    (cu, cv), _ = cv2.minEnclosingCircle(pts)
    if math.hypot(u - cu, v - cv) > _SYMMETRY_PX:
        return None
    return (u, v), float(stats[i][cv2.CC_STAT_AREA])


def _support(
    grey: NDArray[np.float32], hint: tuple[float, float], radius_px: float, levels: WindowLevels
) -> int:
    """How many pixels of ``grey`` ((h, w)) within ``radius_px`` of ``hint`` (window px)
    stand more than half the contrast above the background."""
    h, w = grey.shape
    vv, uu = np.ogrid[0:h, 0:w]
    near = (uu - hint[0]) ** 2 + (vv - hint[1]) ** 2 <= radius_px**2
    return int(np.count_nonzero(near & (grey > levels.background + 0.5 * levels.contrast)))


def _min_support(base: DetectorConfig, ring: bool) -> float:
    """The fewest pixels a marker puts above half its contrast: the smallest disc's
    area, or half the smallest ring's band, px²."""
    lo = base.ring_outer_radius_px[0] if ring else base.disc_radius_px[0]
    if ring:
        return 0.5 * math.pi * lo * lo * (1.0 - base.ring_inner_ratio[1] ** 2)
    return math.pi * lo * lo


def symmetric(window: UInt8Array, uv: tuple[float, float], cut: float) -> bool:
    """Whether the blob of ``window`` ((h, w), uint8) above ``cut`` (grey levels) whose
    centroid is nearest ``uv`` (window px) is centred on ``uv``: within 1 px of its
    enclosing circle's centre. A marker whole in the window is (a disc, a ring, an
    ellipse, a centred blur streak); one cut by an edge is not."""
    binary = (window > cut).view(np.uint8)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(binary, connectivity=8)
    if n < 2:
        return False
    d2 = (cents[1:, 0] - uv[0]) ** 2 + (cents[1:, 1] - uv[1]) ** 2
    i = 1 + int(np.argmin(d2))
    x, y, w, h = (int(t) for t in stats[i, :4])
    pts = cv2.findNonZero((labels[y : y + h, x : x + w] == i).view(np.uint8))
    (cu, cv), _ = cv2.minEnclosingCircle(pts)
    return math.hypot(cu + x - uv[0], cv + y - uv[1]) <= _SYMMETRY_PX


def _hint(hint: ArrayLike, name: str) -> tuple[float, float]:
    arr = np.asarray(hint, dtype=np.float64)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite (2,) array; got {hint!r}")
    return float(arr[0]), float(arr[1])


def make_detector(config: DetectorConfig | None = None) -> FrameDetector:
    """The detector ``config`` asks for: :class:`AdaptiveDetector` on its settings when
    ``config.adaptive``, else :class:`MarkerDetector` (the fixed thresholds)."""
    cfg = config if config is not None else DetectorConfig()
    if cfg.adaptive:
        return AdaptiveDetector(AdaptiveConfig(base=cfg))
    return MarkerDetector(cfg)


class AdaptiveDetector:
    """Finds the disc and the ring in uint8 grey images by local levels, with a gate
    (no state between frames; the caller passes hints, as to :class:`MarkerDetector`)."""

    def __init__(self, config: AdaptiveConfig | None = None) -> None:
        self.config = config if config is not None else AdaptiveConfig()
        self._window = MarkerDetector(replace(self.config.base, full_frame_recovery=False))

    def detect(
        self,
        image: NDArray[np.uint8],
        disc_hint: ArrayLike | None = None,
        ring_hint: ArrayLike | None = None,
    ) -> FrameDetections:
        """Find both markers in one image (as :meth:`MarkerDetector.detect`).

        Args:
            image: grey image, shape (height, width), uint8, ``image[v, u]``.
            disc_hint, ring_hint: each marker's predicted position, shape (2,), px, or
                None (then the full-frame search, a unique match).

        Returns:
            Both detections; a marker not found, or found farther than ``gate_px`` from
            its hint, is LOST.

        Raises:
            ValueError: for a non-uint8 or non-2D image, or a malformed hint.
        """
        disc = self._recovered("disc", image, disc_hint, ())
        ring = self._recovered("ring", image, ring_hint, (disc,) if disc.found else ())
        return FrameDetections(disc=disc, ring=ring)

    def _recovered(
        self,
        kind: str,
        image: UInt8Array,
        hint: ArrayLike | None,
        discs: Sequence[MarkerDetection],
    ) -> MarkerDetection:
        """One marker in its window; if not found there (or without a hint) and the
        base settings' ``full_frame_recovery`` is on, the full-frame search for a
        unique match (never the match nearest a stale hint: a look-alike)."""
        found = LOST if hint is None else self._one(kind, image, hint, discs)
        if found.found or (hint is not None and not self.config.base.full_frame_recovery):
            return found
        full = self._window.find_marker(kind, image, None, discs)
        if not full.found:
            return LOST
        return MarkerDetection(
            MarkerStatus.FOUND_FULL_FRAME, full.uv, full.area_px, occluded=full.occluded
        )

    def _one(
        self,
        kind: str,
        image: UInt8Array,
        hint: ArrayLike,
        discs: Sequence[MarkerDetection],
    ) -> MarkerDetection:
        """One marker: the stages in the window around ``hint`` (image px)."""
        cfg, base = self.config, self.config.base
        h = _hint(hint, f"{kind}_hint")
        H, W = image.shape
        half = base.window_half_px
        u0, v0 = max(0, round(h[0]) - half), max(0, round(h[1]) - half)
        u1, v1 = min(W, round(h[0]) + half + 1), min(H, round(h[1]) + half + 1)
        if u1 - u0 < 8 or v1 - v0 < 8:
            return LOST
        crop = image[v0:v1, u0:u1]
        local = (h[0] - u0, h[1] - v0)
        shifted = [
            MarkerDetection(d.status, d.uv - (u0, v0), d.area_px, occluded=d.occluded)
            for d in discs
            if d.uv is not None
        ]
        ring = kind == "ring"
        radii = base.ring_outer_radius_px if ring else base.disc_radius_px
        level = cfg.ring_level if ring else cfg.disc_level
        cut = base.marker_level if ring else base.disc_threshold
        blank = [
            (float(d.uv[0]), float(d.uv[1]), math.sqrt(d.area_px / math.pi) + 2.0)
            for d in shifted
            if d.uv is not None
        ]
        peak_r = cfg.peak_radius_px if cfg.peak_radius_px is not None else radii[1] + 2.0
        levels = window_levels(crop, local, peak_r, blank)
        if levels.contrast < max(cfg.min_contrast, cfg.min_snr * levels.sigma):
            return LOST  # nothing stands out of the noise here
        # the levels' stages see the window without the found disc (painted with the
        # background): the ring's peak, tilt and shading are the ring's own
        masked = crop
        if blank:
            masked = crop.copy()
            for u, v, r in blank:
                cv2.circle(masked, (round(u), round(v)), math.ceil(r), round(levels.background), -1)
        flat, levels = flatten(masked, local, radii[1] + 8.0, levels)
        if levels.contrast < max(cfg.min_contrast, cfg.min_snr * levels.sigma):
            return LOST
        if _support(flat, local, peak_r, levels) < _min_support(base, ring):
            return LOST  # a hot pixel, not a marker: too few pixels stand out
        # 1. as seen, first where the window's levels are the nominal ones (a clean
        # frame: the fixed detector's report); after 2 where they are not
        nominal = (
            abs(levels.background - base.background) <= _NOMINAL_BACKGROUND
            and abs(levels.peak - level) <= _NOMINAL_PEAK * (level - base.background)
            and levels.tilt * (radii[1] + 8.0) <= _NOMINAL_TILT
        )
        as_seen = self._checked(
            self._window.find_marker(kind, image, h, discs), crop, cut, h, (u0, v0)
        )
        if nominal and as_seen.found:
            return as_seen
        # 2. local levels: the window as it is (blurred under heavy noise), blurred,
        # then with its shading divided out (a shadow's edge across the marker)
        smoothed = levels.contrast < cfg.smooth_snr * levels.sigma
        if smoothed:
            flat, levels = smooth(flat, local, peak_r, levels)
        norm = normalise(flat, levels, base.background, level)
        for k in range(3):
            if k == 1 and smoothed:
                continue
            if k == 0:
                view = norm
            else:
                grey, lv = (
                    smooth(flat, local, peak_r, levels)
                    if k == 1
                    else shade_corrected(flat, local, peak_r, levels, _SHADING_PX)
                )
                view = normalise(grey, lv, base.background, level)
            found = self._window.find_marker(kind, view, local, shifted)
            found = self._checked(found, view, cut, h, (u0, v0), local=True)
            if found.found:
                return found
        if as_seen.found or not cfg.relaxed:
            return as_seen
        # 3. relaxed
        if blank:
            for u, v, r in blank:
                cv2.circle(norm, (round(u), round(v)), math.ceil(r), round(base.background), -1)
        blob = relaxed_blob(
            norm,
            local,
            base.background,
            level,
            radii,
            max_aspect=cfg.relaxed_aspect,
            streak_px=cfg.relaxed_streak_px,
            tail_px=base.tail_px,
            ring=ring,
        )
        if blob is None:
            return LOST
        (u, v), area = blob
        uv = np.array([u + u0, v + v0])
        if math.hypot(uv[0] - h[0], uv[1] - h[1]) > cfg.gate_px:
            return LOST
        return MarkerDetection(MarkerStatus.FOUND_WINDOW, uv, area)

    def _checked(
        self,
        det: MarkerDetection,
        window: UInt8Array,
        cut: float,
        hint: tuple[float, float],
        origin: tuple[int, int],
        *,
        local: bool = False,
    ) -> MarkerDetection:
        """``det`` in image px (found in ``window``, whose pixel [0, 0] is the image
        pixel ``origin``, if ``local``; else in the image), or LOST if farther than
        ``gate_px`` from ``hint`` (image px) or, unless flagged occluded, not symmetric
        in ``window`` at the grey level ``cut`` (:func:`symmetric`: cut by a shadow's
        or an occluder's edge)."""
        if det.uv is None:
            return det
        uv = det.uv + origin if local else det.uv
        if math.hypot(uv[0] - hint[0], uv[1] - hint[1]) > self.config.gate_px:
            return LOST
        if not det.occluded and not symmetric(
            window, (float(uv[0] - origin[0]), float(uv[1] - origin[1])), cut
        ):
            return LOST
        if not local:
            return det
        return MarkerDetection(det.status, uv, det.area_px, occluded=det.occluded)
