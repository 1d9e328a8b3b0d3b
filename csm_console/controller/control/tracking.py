"""Marker tracking shared by every controller: where to look, what was seen, and the
target's image position, velocity and acceleration from its filter (paper Appendix A).

One :class:`MarkerTracker` per controller keeps the search windows' hints, the detectors
(one per camera), the target filter and the target mode (the detected ring, or fixed
image points from the operator's clicks). :class:`DeadReckoning` carries the
end-effector's disc through a moment hidden.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.arrays import FloatArray
from csm_console.controller.math.camera_space import project, triangulate
from csm_console.controller.math.target_filter import TargetFilterConfig, TargetVelocityFilter
from csm_console.controller.vision.adaptive import make_detector
from csm_console.controller.vision.detector import DetectorConfig, FrameDetections

__all__ = [
    "DeadReckoning",
    "MarkerTracker",
    "TargetMode",
    "TrackedTarget",
    "image_points",
    "transfer_hidden",
]

TargetMode = Literal["marker", "pixels"]


def image_points(s_star: ArrayLike, n_cams: int) -> FloatArray:
    """A validated copy of fixed image points s* (shape (2·n_cams,), px)."""
    s: FloatArray = np.array(s_star, dtype=np.float64)
    if s.shape != (2 * n_cams,) or not np.all(np.isfinite(s)):
        raise ValueError(f"s_star must be {2 * n_cams} finite pixel coordinates")
    return s


def transfer_hidden(
    Ps: Sequence[FloatArray], uv: FloatArray, seen: NDArray[np.bool_]
) -> FloatArray | None:
    """A point's image in the cameras that do not see it, from the ones that do: the
    seen images triangulated through the view parameters (eq 27) and the point
    projected into the others (eq 9), as a click's s* in a camera not clicked.

    Args:
        Ps: N view parameter matrices, each shape (3, 4).
        uv: the point per camera, shape (N, 2), px (any value where not seen).
        seen: per camera, shape (N,), bool.
    Returns:
        ``uv`` with every camera filled, shape (N, 2), px; None with fewer than two
        cameras seeing it or rays that give no point.
    """
    if int(np.count_nonzero(seen)) < 2:
        return None
    idx = np.flatnonzero(seen)
    try:
        X = triangulate([Ps[int(c)] for c in idx], uv[idx])
        out = np.array(uv, dtype=np.float64)
        for c in np.flatnonzero(~seen):
            out[c] = project(Ps[int(c)], X)
    except ValueError:  # parallel rays, a point on a principal plane
        return None
    return out


@dataclass(frozen=True)
class TrackedTarget:
    """The target in every camera [u¹ v¹ u² v² …]: s* (px), ṡ* (px/s), s̈* (px/s²), the
    evidence that it moves at all, in [0, 1] (the filter's motion test), the
    acceleration's 1σ (px/s², None: not estimated), and whether the motion test has
    decided yet (``moving`` is 1 until it has)."""

    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    moving: float = 1.0
    acceleration_std: FloatArray | None = None
    motion_known: bool = True


class MarkerTracker:
    """Detection and target filtering for N cameras.

    Args:
        n_cams: number of cameras (N ≥ 2).
        detector: marker detector settings (one detector per camera).
        target_filter: the target's Kalman filter.
        coast_s: while the ring is hidden, coast on the filter's prediction this long, s.
        filtered_target: report the filter's position as s* (otherwise the measured ring,
            as the paper does; the prediction stands in only while the ring is hidden).
    """

    def __init__(
        self,
        n_cams: int,
        detector: DetectorConfig,
        target_filter: TargetFilterConfig,
        *,
        coast_s: float,
        filtered_target: bool,
    ) -> None:
        self.n_cams = n_cams
        self.detectors = [make_detector(detector) for _ in range(n_cams)]
        self.filter = TargetVelocityFilter(2 * n_cams, target_filter)
        self.coast_s = coast_s
        self.filtered_target = filtered_target
        self.mode: TargetMode = "marker"
        self.fixed_s_star: FloatArray | None = None
        self._disc_hint: list[FloatArray | None] = [None] * n_cams
        self._ring_hint: list[FloatArray | None] = [None] * n_cams

    def track_marker(self) -> None:
        """Follow the detected target ring."""
        self.mode = "marker"
        self.fixed_s_star = None
        self.filter.reset()

    def set_target_pixels(self, s_star: ArrayLike) -> None:
        """Hold fixed image points s* (shape (2N,), px); bad input changes nothing."""
        s = image_points(s_star, self.n_cams)
        self.mode = "pixels"
        self.fixed_s_star = s
        self.filter.reset()

    def reset(self) -> None:
        self.filter.reset()

    def detect(
        self,
        frames: Sequence[NDArray[np.uint8]],
        t_frame: float,
        disc_prediction: FloatArray | None = None,
    ) -> tuple[FrameDetections, ...]:
        """Detect both markers in every frame. The disc is looked for first where
        ``disc_prediction`` (shape (2N,), px) puts it, else where it was last seen; the
        ring where its filter predicts it for ``t_frame`` (s), else where last seen."""
        if len(frames) != self.n_cams:
            raise ValueError(f"expected {self.n_cams} frames; got {len(frames)}")
        disc: list[FloatArray | None] = list(self._disc_hint)
        ring: list[FloatArray | None] = list(self._ring_hint)
        if disc_prediction is not None:
            disc = [disc_prediction[2 * c : 2 * c + 2] for c in range(self.n_cams)]
        if self.filter.t is not None and t_frame >= self.filter.t:
            est = self.filter.estimate(t_frame)
            if est is not None and est.coasting_s <= self.coast_s:
                ring = [est.position[2 * c : 2 * c + 2] for c in range(self.n_cams)]
        dets = []
        for c, (detector, frame) in enumerate(zip(self.detectors, frames, strict=True)):
            d = detector.detect(frame, disc[c], ring[c])
            if d.disc.uv is not None:
                self._disc_hint[c] = d.disc.uv
            if d.ring.uv is not None:
                self._ring_hint[c] = d.ring.uv
            dets.append(d)
        return tuple(dets)

    @staticmethod
    def disc(dets: Sequence[FrameDetections]) -> FloatArray | None:
        """The disc in every camera, shape (2N,), px, or None unless seen in all."""
        if all(d.disc.uv is not None for d in dets):
            return np.concatenate([d.disc.uv for d in dets if d.disc.uv is not None])
        return None

    def target(
        self,
        dets: Sequence[FrameDetections],
        t_frame: float,
        Ps: Sequence[FloatArray] | None = None,
    ) -> TrackedTarget | None:
        """The fixed target, or the measured ring fused into its filter at ``t_frame``
        (s); None when the ring has been hidden from a camera longer than the coasting
        limit. A camera that does not see the ring leaves the others measured; with the
        view parameters ``Ps`` (N of shape (3, 4)) and three or more cameras, a camera
        that does not see it while two others do gets the ring's image through them
        (:func:`transfer_hidden`): a camera more never stops the servo that the others
        could run (the ring hidden behind the disc in one camera, from the start pose,
        kept it lost for a whole trial). With two cameras nothing changes."""
        if self.mode == "pixels":
            assert self.fixed_s_star is not None
            zero = np.zeros_like(self.fixed_s_star)
            return TrackedTarget(self.fixed_s_star, zero, zero, moving=0.0)
        cams = np.array([d.ring.uv is not None for d in dets])
        uv = np.stack([d.ring.uv if d.ring.uv is not None else np.full(2, np.nan) for d in dets])
        if Ps is not None and self.n_cams > 2 and not cams.all():
            filled = transfer_hidden(Ps, uv, cams)
            if filled is not None:
                uv, cams = filled, np.ones_like(cams)
        seen = np.repeat(cams, 2)
        ring = uv.reshape(-1)
        if self.filter.t is not None and t_frame <= self.filter.t:
            est = self.filter.estimate()  # a repeated (stale) frame: nothing new to fuse
        else:
            est = self.filter.update(ring if seen.any() else None, t_frame, seen)
        if est is None or est.coasting_s > self.coast_s:
            return None
        # The paper measures s* and estimates only ṡ* (§4); where the ring is hidden the
        # filter's prediction stands in for the measurement.
        position = est.position if self.filtered_target else np.where(seen, ring, est.position)
        return TrackedTarget(
            position,
            est.velocity,
            est.acceleration,
            est.moving,
            est.acceleration_std,
            est.motion_known,
        )


class DeadReckoning:
    """The end-effector's disc while it is hidden (e.g. crossing the ring): its image
    position dead-reckoned from the encoders through the view parameters, keeping the
    offset between the measured disc and that projection when it was last seen, for at
    most ``max_s`` seconds and ``max_mm`` of the platform's travel.

    Args:
        max_s: how long after the disc was last seen, s.
        max_mm: how far the nominal platform may have moved since, mm.
    """

    def __init__(self, max_s: float, max_mm: float) -> None:
        self.max_s = max_s
        self.max_mm = max_mm
        self.offset: FloatArray | None = None  # s_measured − s_model, px
        self.seen: tuple[float, FloatArray] | None = None  # (t, p_nom) last seen

    def reset(self) -> None:
        self.offset = None
        self.seen = None

    def prediction(self, s_model: FloatArray) -> FloatArray | None:
        """Where the disc is expected, shape (2N,), px (the detector's hint), or None."""
        return None if self.offset is None else s_model + self.offset

    def disc(
        self, s: FloatArray | None, p_nom: FloatArray, s_model: FloatArray, t: float
    ) -> FloatArray | None:
        """s from the images (``s``, shape (2N,), px, None where the disc is hidden);
        while it is hidden, ``s_model`` (the projection of the nominal FK ``p_nom``, mm)
        plus the last measured offset, within the limits; None beyond them."""
        if s is not None:
            self.offset = s - s_model
            self.seen = (t, p_nom)
            return s
        if self.offset is None or self.seen is None:
            return None
        t_seen, p_seen = self.seen
        if t - t_seen > self.max_s or float(np.linalg.norm(p_nom - p_seen)) > self.max_mm:
            return None
        out: FloatArray = s_model + self.offset
        return out
