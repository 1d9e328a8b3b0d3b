"""Marker detection: the end-effector disc and the target ring in grey images (docs/math.md §7).

Controller side: this module sees only images (it never imports the simulator). The
end-effector disc is a bright (saturating) marker, the target ring a white print of a
lower grey level, and the disc occludes the ring where they overlap. Per frame and
camera, :class:`MarkerDetector` finds

- the **disc** above ``disc_threshold`` (between the two markers' levels), so that it
  is found over the ring as well as over the background, and then
- the **ring** above ``threshold``: first as seen; if that fails and a disc is near,
  with the disc blanked out (painted with the background); if that fails too, by the
  occluded-ring fit (:mod:`csm_console.controller.vision.ring_fit`: circles fitted to its visible
  edges, refined by the annulus centroid with its hidden part filled in by the fitted ring;
  flagged ``occluded``). A ring whose hole holds a disc that grazes or covers its
  inner edge but leaves the outer edge whole is centred on that outer edge (also
  flagged ``occluded``): oblique views squeeze the gap around the disc.

Blobs are found with ``cv2.findContours(RETR_CCOMP)`` and told apart by the hierarchy:

- a **ring** is a blob with exactly one hole, outer radius in the ring's range, radius
  ratio hole/outer in the ring's range, and whose outer circle and hole are concentric
  (intensity-weighted, to ~0.05 px for a clean ring; see ``ring_consistency_px``);
- a **disc** is a blob without a hole whose radius is in the disc's range. At
  convergence the disc sits in the ring's hole (disc Ø 8 mm in a Ø 14 mm hole, a
  ~3 px gap): with RETR_CCOMP a blob inside a hole is a top-level blob of its own, so
  both are still found.

A blob that is neither (a merge, a clipped marker, one that does not fit in the search
window, an elongated one beyond ``max_aspect``) is discarded, and a marker not found is
reported LOST rather than guessed.

Sub-pixel position: the intensity-weighted centroid of the background-subtracted grey
values over the marker's own region — its thresholded pixels (for the ring: the
annulus only, without its hole or anything in it), grown through faint motion-blur
tails (``tail_px``), dilated by ``dilate_px`` to take in the anti-aliased edge, less
the pixels of or next to any other blob.

Pixel convention (OpenCV's): ``image[v, u]`` is centred on the image point (u, v).

The detector's settings and results (:class:`DetectorConfig`, :class:`MarkerDetection`,
:class:`FrameDetections`) live in :mod:`csm_console.controller.vision.markers` and are re-exported
here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.vision.markers import (
    LOST,
    DetectorConfig,
    FrameDetections,
    MarkerDetection,
    MarkerStatus,
)
from csm_console.controller.vision.ring_fit import fit_occluded_ring

__all__ = [
    "DetectorConfig",
    "FrameDetections",
    "MarkerDetection",
    "MarkerDetector",
    "MarkerStatus",
]

FloatArray = NDArray[np.float64]
UInt8Array = NDArray[np.uint8]

# Holes smaller than this (px², polygon area) are ignored as noise.
_MIN_HOLE_AREA_PX = 2.0
# a disc this far inside a ring's outer edge leaves it whole (its rim and the ring's
# anti-aliased edge are ~1 px each), px
_OUTER_CLEARANCE_PX = 1.0


def _check_range(value: tuple[float, float], name: str, upper: float = math.inf) -> None:
    try:
        lo, hi = (float(t) for t in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a (min, max) pair of numbers; got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi <= upper):
        bound = "" if math.isinf(upper) else f" ≤ {upper}"
        raise ValueError(f"{name} must satisfy 0 < min < max{bound}; got {value!r}")


# The detector's settings when none are given (frozen: one instance serves all).
_DEFAULT_CONFIG = DetectorConfig()


@dataclass(frozen=True)
class _Candidate:
    kind: str  # "disc" | "ring"
    uv: tuple[float, float]  # px, image coordinates
    area_px: float
    occluded: bool = False  # a ring's centre from its outer edge (the disc in its hole)


def _hint(hint: ArrayLike | None, name: str) -> tuple[float, float] | None:
    if hint is None:
        return None
    arr = np.asarray(hint, dtype=np.float64)
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,); got {arr.shape}")
    u, v = float(arr[0]), float(arr[1])
    if not (math.isfinite(u) and math.isfinite(v)):
        raise ValueError(f"{name} contains NaN or Inf")
    return u, v


def _moment_shape(m: dict[str, float]) -> tuple[float, float, float]:
    """Centroid (u, v) and principal-axis ratio of a contour's polygon moments; the axes
    (2√λ of the normalised second moments) each get the half pixel the contour loses by
    running through the boundary pixels' centres, as the blob's radius does — without
    it a 4 px-wide blob reads as ~30 % more elongated than it is."""
    m00 = m["m00"]
    mu20, mu02, mu11 = m["mu20"] / m00, m["mu02"] / m00, m["mu11"] / m00
    half_trace = 0.5 * (mu20 + mu02)
    root = math.sqrt(0.25 * (mu20 - mu02) ** 2 + mu11 * mu11)
    lam_min = half_trace - root
    major = 2.0 * math.sqrt(max(half_trace + root, 0.0)) + 0.5
    minor = 2.0 * math.sqrt(max(lam_min, 0.0)) + 0.5
    return m["m10"] / m00, m["m01"] / m00, major / minor


class MarkerDetector:
    """Finds the disc and the ring in uint8 grey images (one camera or several: it keeps
    no state between frames; the caller passes hints)."""

    def __init__(self, config: DetectorConfig = _DEFAULT_CONFIG) -> None:
        if not isinstance(config, DetectorConfig):
            raise ValueError(f"config must be a DetectorConfig; got {type(config).__name__}")
        self.config = config
        d, t = config.dilate_px, config.tail_px
        self._kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * d + 1, 2 * d + 1))
        self._kernel_tail = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * t + 1, 2 * t + 1))
        self._kernel3 = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))
        # A blob's patch: its bounding box grown by this, px.
        self._pad = d + t + 1

    def detect(
        self,
        image: NDArray[np.uint8],
        disc_hint: ArrayLike | None = None,
        ring_hint: ArrayLike | None = None,
    ) -> FrameDetections:
        """Find both markers in one image.

        Args:
            image: grey image, shape (height, width), uint8, ``image[v, u]``.
            disc_hint, ring_hint: last or predicted position of each marker, shape (2,),
                px, or None. With a hint the marker is first searched in the window of
                half-size ``window_half_px`` around it (the nearest match wins); if not
                found there, or without a hint, in the full frame, where with a hint
                the match nearest to it wins and without one a unique match is needed.

        Returns:
            Both detections; a marker not found is LOST (never a guess).

        Raises:
            ValueError: for a non-uint8 or non-2D image, or a malformed hint.
        """
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 2:
            raise ValueError(
                "image must be a 2-D uint8 array; got "
                + (
                    f"{image.dtype} array of shape {image.shape}"
                    if isinstance(image, np.ndarray)
                    else type(image).__name__
                )
            )
        if image.shape[0] < 3 or image.shape[1] < 3:
            raise ValueError(f"image is too small: {image.shape}")
        hints = {"disc": _hint(disc_hint, "disc_hint"), "ring": _hint(ring_hint, "ring_hint")}
        disc = self._find("disc", image, hints["disc"], [])
        discs = [disc[1]] if disc[1] is not None else []
        ring = self._find("ring", image, hints["ring"], discs)
        return FrameDetections(disc=disc[0], ring=ring[0])

    def _window(
        self, image: UInt8Array, hint: tuple[float, float]
    ) -> tuple[int, int, int, int] | None:
        H, W = image.shape
        half = self.config.window_half_px
        u, v = round(hint[0]), round(hint[1])
        box = (max(0, u - half), max(0, v - half), min(W, u + half + 1), min(H, v + half + 1))
        return box if box[0] < box[2] and box[1] < box[3] else None

    def _blanked(
        self,
        image: UInt8Array,
        discs: list[_Candidate],
        box: tuple[int, int, int, int] | None = None,
    ) -> tuple[UInt8Array, tuple[int, int]]:
        """A copy of ``image`` (of its ``box`` (u0, v0, u1, v1) only, if given: copying
        the whole frame for a window search costs more than the search) with the discs
        (and their anti-aliased rims) painted over with the background: the bright disc
        occludes the ring, and once blanked it neither merges with the ring nor counts
        as ring. Returns the copy and the image pixel (u, v) of its pixel [0, 0]."""
        u0, v0, u1, v1 = box if box is not None else (0, 0, image.shape[1], image.shape[0])
        out = image[v0:v1, u0:u1].copy()
        for c in discs:
            radius = math.sqrt(c.area_px / math.pi) + 1.5
            cv2.circle(
                out,
                (round(c.uv[0]) - u0, round(c.uv[1]) - v0),  # integer shift: same pixels
                math.ceil(radius),
                int(self.config.background),
                thickness=-1,
            )
        return out, (u0, v0)

    def _find(
        self,
        kind: str,
        image: UInt8Array,
        hint: tuple[float, float] | None,
        discs: list[_Candidate],
    ) -> tuple[MarkerDetection, _Candidate | None]:
        """One marker: in the window around the hint, then in the full frame. For the
        ring, where the disc may cover it: as seen, then with the disc blanked out, then
        by the occluded-ring fit. Returns the detection and its candidate."""
        H, W = image.shape
        cfg = self.config
        box = self._window(image, hint) if hint is not None else None
        near = [
            c
            for c in discs
            if hint is not None
            and math.hypot(c.uv[0] - hint[0], c.uv[1] - hint[1])
            < cfg.ring_outer_radius_px[1] + cfg.disc_radius_px[1]
        ]
        blanked: tuple[UInt8Array, tuple[int, int]] | None = None
        if box is not None:
            assert hint is not None
            for blank in [False] if kind == "disc" or not near else [False, True]:
                view, origin = (image, (0, 0))
                if blank:
                    view, origin = blanked = self._blanked(image, near, box)
                inside = [
                    c
                    for c in self._candidates(view, box, kind, discs, origin)
                    if box[0] - 0.5 <= c.uv[0] < box[2] - 0.5
                    and box[1] - 0.5 <= c.uv[1] < box[3] - 0.5
                ]
                best = _nearest(inside, hint)
                if best is not None:
                    return _detection(MarkerStatus.FOUND_WINDOW, best), best
            if blanked is not None:
                fit = self._occluded_ring(blanked[0], box, hint, near, blanked[1])
                if fit is not None:
                    return _detection(MarkerStatus.FOUND_WINDOW, fit, occluded=True), fit
        for blank in [False] if kind == "disc" or not discs else [False, True]:
            frame = self._blanked(image, discs)[0] if blank else image
            best = _nearest(self._candidates(frame, (0, 0, W, H), kind, discs), hint)
            if best is not None:
                return _detection(MarkerStatus.FOUND_FULL_FRAME, best), best
        return LOST, None

    def _occluded_ring(
        self,
        image: UInt8Array,
        box: tuple[int, int, int, int],
        hint: tuple[float, float],
        discs: list[_Candidate],
        origin: tuple[int, int] = (0, 0),
    ) -> _Candidate | None:
        """The occluded-ring fit
        (:func:`csm_console.controller.vision.ring_fit.fit_occluded_ring`)."""
        fit = fit_occluded_ring(
            image, box, hint, [(c.uv, c.area_px) for c in discs], self.config, origin
        )
        return None if fit is None else _Candidate("ring", fit[0], fit[1])

    def _candidates(
        self,
        image: UInt8Array,
        region: tuple[int, int, int, int],
        want: str,
        discs: Sequence[_Candidate] = (),
        origin: tuple[int, int] = (0, 0),
    ) -> list[_Candidate]:
        """The ``want`` ("disc" or "ring") candidates wholly inside ``region`` =
        (u0, v0, u1, v1), image px; ``image``'s pixel [0, 0] is the image pixel
        ``origin`` (a crop). ``discs``: where the disc was found; a ring is checked for a
        merged disc (concentricity) only when one is within reach."""
        cfg = self.config
        u0, v0, u1, v1 = region
        roi = image[v0 - origin[1] : v1 - origin[1], u0 - origin[0] : u1 - origin[0]]
        if roi.shape[0] < 3 or roi.shape[1] < 3:
            return []
        background = cfg.disc_floor if want == "disc" else cfg.background
        if want == "disc":
            threshold = cfg.disc_threshold
            _, binary = cv2.threshold(roi, threshold, 255, cv2.THRESH_BINARY)
        elif cfg.threshold is None:
            threshold, binary = cv2.threshold(roi, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
            if threshold < cfg.marker_level:
                threshold = cfg.marker_level
                _, binary = cv2.threshold(roi, threshold, 255, cv2.THRESH_BINARY)
        else:
            threshold = cfg.threshold
            _, binary = cv2.threshold(roi, threshold, 255, cv2.THRESH_BINARY)
        # Tail level, background subtracted.
        low = np.float32(cfg.tail_fraction * (float(threshold) - background))
        contours, hierarchy = cv2.findContours(binary, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
        if hierarchy is None:
            return []
        links = hierarchy[0]  # (N, 4): next, previous, first child, parent
        rh, rw = roi.shape
        margin = self._pad  # room for the blob's patch
        disc_lo, disc_hi = cfg.disc_radius_px
        ring_lo, ring_hi = cfg.ring_outer_radius_px
        out: list[_Candidate] = []
        for i, contour in enumerate(contours):
            if links[i][3] != -1:
                continue  # a hole; handled with its blob
            x, y, w, h = cv2.boundingRect(contour)
            if x < margin or y < margin or x + w + margin > rw or y + h + margin > rh:
                continue  # clipped by the region's edge
            m = cv2.moments(contour)
            if m["m00"] <= 0.0:
                continue
            radius = math.sqrt(m["m00"] / math.pi) + 0.5
            if radius < disc_lo or (radius > disc_hi and radius < ring_lo) or radius > ring_hi:
                continue
            holes: list[tuple[int, float]] = []
            child = int(links[i][2])
            while child != -1:
                hole_area = cv2.contourArea(contours[child])
                if hole_area >= _MIN_HOLE_AREA_PX:
                    holes.append((child, hole_area))
                child = int(links[child][0])
            if _moment_shape(m)[2] > cfg.max_aspect:
                continue
            hole = None
            if want == "disc":
                if holes or not disc_lo <= radius <= disc_hi:
                    continue
                kind = "disc"
            elif len(holes) == 1 and ring_lo <= radius <= ring_hi:
                hole_radius = math.sqrt(holes[0][1] / math.pi) - 0.5
                ratio = hole_radius / radius
                if not (cfg.ring_inner_ratio[0] <= ratio <= cfg.ring_inner_ratio[1]):
                    continue
                hole = contours[holes[0][0]]
                kind = "ring"
            else:
                continue
            if hole is None:
                found = self._disc_centroid(roi, binary, low, contour, (x, y, w, h), background)
            else:
                cu, cv = m["m10"] / m["m00"] + u0, m["m01"] / m["m00"] + v0
                reach = radius + disc_hi + 3.0
                close = [
                    (d.uv[0] - u0, d.uv[1] - v0, math.sqrt(d.area_px / math.pi) + 0.5)
                    for d in discs
                    if math.hypot(d.uv[0] - cu, d.uv[1] - cv) < reach
                ]
                found = self._ring_centroid(roi, binary, low, contour, hole, (x, y, w, h), close)
            if found is not None:
                (u, v), area, occluded = found
                out.append(_Candidate(kind, (u + u0, v + v0), area, occluded))
        return out

    def _patch(
        self,
        roi: UInt8Array,
        binary: NDArray[Any],
        rect: tuple[int, int, int, int],
        background: float | None = None,
    ) -> tuple[int, int, NDArray[np.float32], NDArray[np.uint8]]:
        """A blob's bounding box grown by the patch padding: its corner (bx, by), roi px,
        its grey values less ``background`` (default: the configured background; float32,
        clipped at 0) and its thresholded pixels (a 0/255 view of ``binary``)."""
        pad = self._pad
        x, y, w, h = rect
        bx, by = x - pad, y - pad
        sl = (slice(by, by + h + 2 * pad), slice(bx, bx + w + 2 * pad))
        level = np.float32(self.config.background if background is None else background)
        grey = np.subtract(roi[sl], level, dtype=np.float32)
        np.maximum(grey, np.float32(0.0), out=grey)
        return bx, by, grey, binary[sl]

    def _region(
        self,
        own: NDArray[np.uint8],
        grey: NDArray[np.float32],
        fg: NDArray[np.uint8],
        low: np.float32,
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_] | None]:
        """A blob's centroid region and the pixels next to other blobs (None if none).

        The blob's thresholded pixels ``own`` (0/255), grown through pixels above the
        tail level up to tail_px away (motion-blur tails), dilated by dilate_px
        (anti-aliased edges), less the pixels of or next to another thresholded blob
        (``fg``: all thresholded pixels, 0/255).
        """
        region = own
        if self.config.tail_px > 0:
            region = own | (cv2.dilate(own, self._kernel_tail) & (grey > low).view(np.uint8))
        grown: NDArray[np.bool_] = cv2.dilate(region, self._kernel) > 0
        other = fg > own  # thresholded, not the blob's own (both 0/255)
        if cv2.countNonZero(other.view(np.uint8)) == 0:
            return grown, None
        near: NDArray[np.bool_] = cv2.dilate(other.view(np.uint8), self._kernel3) > 0
        grown &= ~near
        return grown, near

    def _disc_centroid(
        self,
        roi: UInt8Array,
        binary: NDArray[Any],
        low: np.float32,
        contour: NDArray[Any],
        rect: tuple[int, int, int, int],
        background: float,
    ) -> tuple[tuple[float, float], float, bool] | None:
        """Intensity-weighted centroid (roi px) and thresholded area (px²) of a disc (and
        False: the _ring_centroid flag).

        Where the 1 px band around the disc's region is all background (no pixel of it
        above the marker threshold: the disc on the background, or in the hole of the
        ring), the weights are the grey values less the band's median — the
        anti-aliased coverage itself, whose centroid is unbiased. Otherwise (the disc
        over the ring's band, or trailing a motion-blur tail) ``background`` (the disc
        floor, above the ring's level) is subtracted, so that the ring's pixels weigh
        nothing; the clipped edge then leaves up to ~0.1 px."""
        bx, by, raw, fg = self._patch(roi, binary, rect, 0.0)  # grey values as they are
        grey = np.maximum(raw - np.float32(background), np.float32(0.0))
        own = np.zeros(grey.shape, dtype=np.uint8)
        cv2.drawContours(own, [contour], -1, 255, thickness=cv2.FILLED, offset=(-bx, -by))
        region, near = self._region(own, grey, fg, low)
        around = cv2.dilate(region.view(np.uint8), self._kernel3) > 0
        around &= ~region
        if near is not None:
            around &= ~near
        level = np.float32(background)
        if np.count_nonzero(around) >= 8 and float(np.max(raw[around])) < self.config.marker_level:
            level = _median(raw[around])  # all background (or a hole's)
        weights = np.where(region, np.maximum(raw - level, np.float32(0.0)), np.float32(0.0))
        m = cv2.moments(weights)
        if not m["m00"] > 0.0:
            return None
        centre = (m["m10"] / m["m00"] + bx, m["m01"] / m["m00"] + by)
        return centre, float(cv2.countNonZero(own)), False

    def _ring_centroid(
        self,
        roi: UInt8Array,
        binary: NDArray[Any],
        low: np.float32,
        outer: NDArray[Any],
        hole: NDArray[Any],
        rect: tuple[int, int, int, int],
        discs: Sequence[tuple[float, float, float]] = (),
    ) -> tuple[tuple[float, float], float, bool] | None:
        """Intensity-weighted centroid (roi px) and thresholded area (px²) of a ring over
        its annulus, and whether that centre came from the outer edge alone; None when
        its outer circle and its hole are not concentric (checked when ``discs`` is not
        empty: the discs close enough to have merged, (u, v, radius), roi px).

        The concentricity check: with c = (grey − background)/(ring level − background)
        the pixels' coverage (the ring level measured on the annulus's inner pixels),
        the annulus's coverage is c_out − c_in, c_out being the outer circle's (c on its
        edge, 1 inside) and c_in the hole's (1 − c on its edge, 1 inside whatever the
        hole holds, e.g. the disc at convergence); edge pixels next to another blob
        count as outside the ring for c_out and inside the hole for c_in. For a clean
        ring the centroids of c_out and c_in agree to ~0.05 px; a blob stuck to either
        edge pulls one of them away.

        A disc in the hole that grazes or covers its edge (an oblique view squeezes the
        ~3 px gap to ~1 px) pulls the hole's centroid and takes pixels from the
        annulus's, while the outer edge stays whole: when every close disc lies inside
        the outer contour with ``_OUTER_CLEARANCE_PX`` to spare, the centroid of c_out
        (coverage capped at 1: the disc's rim may brighten the band) is the centre.
        """
        cfg = self.config
        bx, by, grey, fg = self._patch(roi, binary, rect)
        off = (-bx, -by)
        filled = np.zeros(grey.shape, dtype=np.uint8)  # masks are 0/255
        cv2.drawContours(filled, [outer], -1, 255, thickness=cv2.FILLED, offset=off)
        inside = np.zeros(grey.shape, dtype=np.uint8)  # strictly inside the hole
        cv2.drawContours(inside, [hole], -1, 255, thickness=cv2.FILLED, offset=off)
        cv2.drawContours(inside, [hole], -1, 0, thickness=1, offset=off)
        annulus = filled - inside
        region, near = self._region(annulus, grey, fg, low)
        m = cv2.moments(np.where(region, grey, np.float32(0.0)))
        core = cv2.erode(annulus, self._kernel3)
        if not m["m00"] > 0.0 or cv2.countNonZero(core) < 3:
            return None
        u, v = m["m10"] / m["m00"], m["m01"] / m["m00"]
        if not discs:
            return (u + bx, v + by), float(cv2.countNonZero(annulus)), False
        level = float(cv2.mean(grey, mask=core)[0])
        if level <= 0.0:
            return None
        c = grey * np.float32(1.0 / level)
        # (0/255 masks serve np.where as they are)
        # c_out: 1 inside, c on the edge band, 0 next to another blob outside the ring.
        core_out = cv2.erode(filled, self._kernel3)
        band_out = cv2.dilate(filled, self._kernel3)
        if near is not None:
            band_out[near & (filled == 0)] = 0
        w_out = np.where(core_out, np.float32(1.0), np.where(band_out, c, np.float32(0.0)))
        # c_in: 1 inside (and next to a blob in the hole), 1 − c on the edge band.
        core_in = cv2.erode(inside, self._kernel3)
        if near is not None:
            core_in[near & (inside > 0)] = 255
        band = cv2.dilate(inside, self._kernel3)
        w_in = np.where(core_in, np.float32(1.0), np.where(band, 1.0 - c, np.float32(0.0)))
        m_out, m_in = cv2.moments(w_out), cv2.moments(w_in)
        if not (m_out["m00"] > 0.0 and m_in["m00"] > 0.0):
            return None
        u_out, v_out = m_out["m10"] / m_out["m00"], m_out["m01"] / m_out["m00"]
        du, dv = u_out - m_in["m10"] / m_in["m00"], v_out - m_in["m01"] / m_in["m00"]
        if math.hypot(du, dv) <= cfg.ring_consistency_px:
            return (u + bx, v + by), float(cv2.countNonZero(annulus)), False
        inside_outer = all(
            cv2.pointPolygonTest(outer, (float(u_d), float(v_d)), True) >= r + _OUTER_CLEARANCE_PX
            for u_d, v_d, r in discs
        )
        if not inside_outer:
            return None
        w_out = np.where(core_out, np.float32(1.0), np.where(band_out, np.minimum(c, 1.0), 0.0))
        m_out = cv2.moments(w_out.astype(np.float32))
        u_out, v_out = m_out["m10"] / m_out["m00"], m_out["m01"] / m_out["m00"]
        return (u_out + bx, v_out + by), float(cv2.countNonZero(annulus)), True


def _median(values: NDArray[np.float32]) -> np.float32:
    """The median of a 1-D float32 array (np.median's value, bit for bit, without its
    NaN check and dispatch: a quarter of the detector's time in the control cycle)."""
    n = values.size
    k = n // 2
    if n % 2:
        return np.float32(np.partition(values, k)[k])
    part = np.partition(values, (k - 1, k))
    return np.float32((part[k - 1] + part[k]) / np.float32(2.0))


def _nearest(cands: list[_Candidate], hint: tuple[float, float] | None) -> _Candidate | None:
    if not cands:
        return None
    if hint is None or len(cands) == 1:
        return cands[0] if len(cands) == 1 else None
    return min(cands, key=lambda c: (c.uv[0] - hint[0]) ** 2 + (c.uv[1] - hint[1]) ** 2)


def _detection(
    status: MarkerStatus, cand: _Candidate, *, occluded: bool = False
) -> MarkerDetection:
    return MarkerDetection(
        status, np.array(cand.uv), cand.area_px, occluded=occluded or cand.occluded
    )
