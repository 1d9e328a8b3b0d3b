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
the pixels of or next to any other blob (:mod:`csm_console.controller.vision.centroids`,
which also checks a ring's concentricity).

Pixel convention (OpenCV's): ``image[v, u]`` is centred on the image point (u, v).

The detector's settings and results (:class:`DetectorConfig`, :class:`MarkerDetection`,
:class:`FrameDetections`) live in :mod:`csm_console.controller.vision.markers` and are re-exported
here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.vision.centroids import BlobCentroids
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

UInt8Array = NDArray[np.uint8]

# Holes smaller than this (px², polygon area) are ignored as noise.
_MIN_HOLE_AREA_PX = 2.0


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
        self._centroids = BlobCentroids(config)  # a found blob's sub-pixel centroid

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
                found there (unless ``full_frame_recovery`` is off: then LOST), or
                without a hint, in the full frame, where with a hint the match
                nearest to it wins and without one a unique match is needed.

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

    def find_marker(
        self,
        kind: str,
        image: NDArray[np.uint8],
        hint: ArrayLike | None,
        discs: Sequence[MarkerDetection] = (),
    ) -> MarkerDetection:
        """One marker, as :meth:`detect` finds it: ``kind`` "disc" or "ring" in
        ``image`` (2-D uint8, ``image[v, u]``) around ``hint`` (shape (2,), px, or None);
        for the ring, ``discs`` are the discs found in the same image (blanked where
        they may cover it). For detectors built on this one
        (:mod:`csm_console.controller.vision.adaptive`): the same search, on an image
        of their own making."""
        if kind not in ("disc", "ring"):
            raise ValueError(f"kind must be 'disc' or 'ring'; got {kind!r}")
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 2:
            raise ValueError("image must be a 2-D uint8 array")
        if image.shape[0] < 3 or image.shape[1] < 3:
            raise ValueError(f"image is too small: {image.shape}")
        found = [
            _Candidate("disc", (float(d.uv[0]), float(d.uv[1])), d.area_px)
            for d in discs
            if d.uv is not None
        ]
        return self._find(kind, image, _hint(hint, "hint"), found)[0]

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
            if not cfg.full_frame_recovery:
                return LOST, None  # not in its window: the caller recovers (no hint)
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
        margin = self._centroids.pad  # room for the blob's patch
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
                found = self._centroids.disc(roi, binary, low, contour, (x, y, w, h), background)
            else:
                cu, cv = m["m10"] / m["m00"] + u0, m["m01"] / m["m00"] + v0
                reach = radius + disc_hi + 3.0
                close = [
                    (d.uv[0] - u0, d.uv[1] - v0, math.sqrt(d.area_px / math.pi) + 0.5)
                    for d in discs
                    if math.hypot(d.uv[0] - cu, d.uv[1] - cv) < reach
                ]
                found = self._centroids.ring(roi, binary, low, contour, hole, (x, y, w, h), close)
            if found is not None:
                (u, v), area, occluded = found
                out.append(_Candidate(kind, (u + u0, v + v0), area, occluded))
        return out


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
