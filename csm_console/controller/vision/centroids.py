"""Sub-pixel centroids of the markers' blobs (docs/math.md §7), for the detector.

:class:`BlobCentroids` takes a blob that the detector
(:class:`csm_console.controller.vision.detector.MarkerDetector`) found — its contour in a
thresholded region of interest — and returns its intensity-weighted centroid: the
background-subtracted grey values over the marker's own region (its thresholded pixels;
for the ring the annulus only, without its hole or anything in it), grown through faint
motion-blur tails (``tail_px``), dilated by ``dilate_px`` to take in the anti-aliased
edge, less the pixels of or next to any other blob. For a ring it also checks that its
outer circle and its hole are concentric (a merged blob is not), and centres a ring
whose hole holds a disc that grazes its inner edge on its outer edge.

Pixel convention (OpenCV's): ``image[v, u]`` is centred on the image point (u, v).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from csm_console.controller.vision.markers import DetectorConfig

__all__ = ["BlobCentroids"]

UInt8Array = NDArray[np.uint8]

# a disc this far inside a ring's outer edge leaves it whole (its rim and the ring's
# anti-aliased edge are ~1 px each), px
_OUTER_CLEARANCE_PX = 1.0


class BlobCentroids:
    """The centroids of a disc's and a ring's blobs under one detector's settings (it
    keeps no state between blobs: only the settings' morphology kernels)."""

    def __init__(self, config: DetectorConfig) -> None:
        self.config = config
        d, t = config.dilate_px, config.tail_px
        self._kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * d + 1, 2 * d + 1))
        self._kernel_tail = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * t + 1, 2 * t + 1))
        self._kernel3 = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))
        # A blob's patch: its bounding box grown by this, px (the detector keeps this
        # margin from its region's edge).
        self.pad = d + t + 1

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
        pad = self.pad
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

    def disc(
        self,
        roi: UInt8Array,
        binary: NDArray[Any],
        low: np.float32,
        contour: NDArray[Any],
        rect: tuple[int, int, int, int],
        background: float,
    ) -> tuple[tuple[float, float], float, bool] | None:
        """Intensity-weighted centroid (roi px) and thresholded area (px²) of a disc (and
        False: :meth:`ring`'s flag).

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

    def ring(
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
