"""The simplest reading of the paper's marker detection: a global threshold and a blob
centroid — the vision benchmark's baseline (docs/vision.md), not used by the controller.

Per marker: the whole frame binarised at one fixed grey level (the disc's threshold for
the disc, the ring's for the ring), its connected components, and the one nearest the
hint within the search window; its position is the centroid of its thresholded pixels
(unweighted). No shape, size or hole test, no full-frame search: a marker with no
component in the window is LOST.
"""

from __future__ import annotations

import math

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

__all__ = ["GlobalThresholdDetector"]

# components smaller than this are noise, px
_MIN_AREA_PX = 3


class GlobalThresholdDetector:
    """Global threshold + centroid, with the thresholds and window of a
    :class:`DetectorConfig` (its fixed ``threshold``; 95 when it is None)."""

    def __init__(self, config: DetectorConfig | None = None) -> None:
        self.config = config if config is not None else DetectorConfig()

    def detect(
        self,
        image: NDArray[np.uint8],
        disc_hint: ArrayLike | None = None,
        ring_hint: ArrayLike | None = None,
    ) -> FrameDetections:
        """Both markers in one grey frame (uint8, (H, W)); a marker without a hint or
        without a component within ``window_half_px`` of it is LOST."""
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 2:
            raise ValueError("image must be a 2-D uint8 array")
        cfg = self.config
        ring_level = cfg.threshold if cfg.threshold is not None else 95.0
        return FrameDetections(
            disc=self._one(image, cfg.disc_threshold, disc_hint),
            ring=self._one(image, ring_level, ring_hint),
        )

    def _one(
        self, image: NDArray[np.uint8], threshold: float, hint: ArrayLike | None
    ) -> MarkerDetection:
        if hint is None:
            return LOST
        hu, hv = (float(x) for x in np.asarray(hint, dtype=np.float64))
        _, binary = cv2.threshold(image, threshold, 255, cv2.THRESH_BINARY)
        n, _, stats, centroids = cv2.connectedComponentsWithStats(binary, connectivity=8)
        best, best_d = None, math.inf
        half = self.config.window_half_px
        for i in range(1, n):
            if stats[i, cv2.CC_STAT_AREA] < _MIN_AREA_PX:
                continue
            u, v = float(centroids[i, 0]), float(centroids[i, 1])
            if abs(u - hu) > half or abs(v - hv) > half:
                continue
            d = math.hypot(u - hu, v - hv)
            if d < best_d:
                best, best_d = i, d
        if best is None:
            return LOST
        uv = np.array(centroids[best], dtype=np.float64)
        return MarkerDetection(MarkerStatus.FOUND_WINDOW, uv, float(stats[best, cv2.CC_STAT_AREA]))
