"""The occluded-ring fit: the target ring's centre when the end-effector disc covers part
of its band (docs/math.md §7). :class:`csm_console.controller.vision.detector.MarkerDetector` calls
it after blanking the disc out of the image, when the ring is not found as seen.

Images only, like the detector: it never imports the simulator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from csm_console.controller.arrays import FloatArray

if TYPE_CHECKING:  # the detector's settings; vision imports this module at run time
    from csm_console.controller.vision.detector import DetectorConfig

__all__ = ["fit_occluded_ring"]

UInt8Array = NDArray[np.uint8]


def fit_occluded_ring(
    image: UInt8Array,
    box: tuple[int, int, int, int],
    hint: tuple[float, float],
    discs: Sequence[tuple[tuple[float, float], float]],
    cfg: DetectorConfig,
    origin: tuple[int, int] = (0, 0),
) -> tuple[tuple[float, float], float] | None:
    """The ring's centre (u, v), px, and its visible area, px², when the disc covers
    part of its band (the disc already blanked out of ``image``, whose pixel [0, 0]
    is the image pixel ``origin``). ``box`` (u0, v0, u1, v1), px, bounds the search;
    ``discs`` are the blanked discs' (centre (u, v), area), px and px²; ``hint`` is the
    filter's prediction (u, v), px.

    A first centre comes from two concentric circles fitted to the visible outer and
    inner edge points of the ring's blob (edge points next to the blanked disc left
    out), split by their distance from the hint (the filter's prediction). It is then
    refined by the intensity-weighted centroid of the annulus with its blanked part
    filled in by the ring model (radii from the visible edge pixels' coverage): the
    fill's error is the estimate's error times the occluded fraction, so each pass
    shrinks it. None unless the ring's size and edges are consistent.
    """
    reach = math.ceil(cfg.ring_outer_radius_px[1]) + 4  # the hint ± the largest ring
    u0 = max(box[0], math.floor(hint[0]) - reach)
    v0 = max(box[1], math.floor(hint[1]) - reach)
    u1 = min(box[2], math.ceil(hint[0]) + reach + 1)
    v1 = min(box[3], math.ceil(hint[1]) + reach + 1)
    if u1 - u0 < 8 or v1 - v0 < 8:
        return None
    roi = image[v0 - origin[1] : v1 - origin[1], u0 - origin[0] : u1 - origin[0]]
    threshold = cfg.threshold if cfg.threshold is not None else (cfg.background + cfg.min_contrast)
    _, binary = cv2.threshold(roi, threshold, 255, cv2.THRESH_BINARY)
    contours, _ = cv2.findContours(binary, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    long_contours = [c.reshape(-1, 2) for c in contours if len(c) >= 8]
    if not long_contours:
        return None
    pts = np.vstack(long_contours).astype(np.float64) + (u0, v0)
    blank_radii = [math.ceil(math.sqrt(area / math.pi) + 1.5) + 0.5 for _, area in discs]
    for (uv, _), radius in zip(discs, blank_radii, strict=True):  # drop the cut edge
        pts = pts[_dist2(pts, uv) > (radius + 2.0) ** 2]
    pts = pts[_dist2(pts, hint) < (cfg.ring_outer_radius_px[1] + 4.0) ** 2]
    if len(pts) < 24:
        return None
    # Start from the circle enclosing the ring's blob: its outer edge survives the
    # blanking wherever the disc does not cross it (the hint may be a few px off).
    outline = max(contours, key=cv2.contourArea)
    (cu, cv), _ = cv2.minEnclosingCircle(outline)
    centre = (cu + u0, cv + v0)
    fit = None
    for _ in range(3):  # split the edge points into outer and inner, fit, re-split
        d = np.sqrt(_dist2(pts, centre))
        k = len(d) // 20
        lo_d, hi_d = np.partition(d, (k, len(d) - 1 - k))[[k, len(d) - 1 - k]]
        split = d > 0.5 * (lo_d + hi_d)
        fit = _fit_concentric(pts[split], pts[~split])
        if fit is None:
            return None
        moved = math.hypot(fit[0][0] - centre[0], fit[0][1] - centre[1])
        centre = fit[0]
        if moved < 0.2:
            break
    if fit is None or fit[3] > 1.5:
        return None
    _, r_out, r_in, _ = fit
    r_out, r_in = r_out + 0.5, r_in - 0.5  # contours run through edge pixel centres

    grey = roi.astype(np.float64) - cfg.background
    grey_pos = np.maximum(grey, 0.0)
    uu = np.arange(u0, u1, dtype=np.float64)  # the roi's pixel coordinates
    vv = np.arange(v0, v1, dtype=np.float64)
    blank = np.zeros(roi.shape, dtype=bool)
    for (uv, _), radius in zip(discs, blank_radii, strict=True):
        blank |= np.add.outer((vv - uv[1]) ** 2, (uu - uv[0]) ** 2) <= radius**2
    level = 0.0
    # The passes below run on boxes of ~35 × 35 px, where the number of numpy calls
    # sets the cost: masks go to OpenCV's mean / countNonZero as uint8 views.
    for _ in range(3):
        # A pass reads pixels within r_out + 1.5 of the centre (the edge band), and
        # its updated radii (r_out grows by < 0.9 + 1.5 − 0.5 = 1.9 px) put the new
        # band within r_out + 3.4: work on the box around the centre that holds it.
        span = r_out + 4.0
        a0, a1 = max(0, math.floor(centre[0] - span) - u0), math.ceil(centre[0] + span) + 1
        b0, b1 = max(0, math.floor(centre[1] - span) - v0), math.ceil(centre[1] + span) + 1
        a1, b1 = min(u1, a1) - u0, min(v1, b1) - v0
        if a1 - a0 < 3 or b1 - b0 < 3:
            return None
        g, hidden = grey[b0:b1, a0:a1], blank[b0:b1, a0:a1]
        rr = np.sqrt(np.add.outer((vv[b0:b1] - centre[1]) ** 2, (uu[a0:a1] - centre[0]) ** 2))
        mid, half = 0.5 * (r_in + r_out), 0.5 * (r_out - r_in)
        d = rr - mid
        off = np.abs(d)
        off[hidden] = np.inf  # only visible pixels count for the level and the edges
        core = off < half - 1.0
        n_core = cv2.countNonZero(core.view(np.uint8))
        if n_core < 10:
            return None
        # sum / count, as numpy's mean: grey levels are integers, so the level is
        # often exact and cov hits 0.1 and 0.9 exactly (a rounded mean would move
        # those pixels across the edge tests)
        level = float((g * core).sum()) / n_core
        cov = g * (1.0 / level)
        # sub-pixel radii from the visible edge pixels' coverage (c = r_out − r + ½ on
        # the outer edge, c = r − r_in + ½ on the inner one)
        edge = (cov > 0.1) & (cov < 0.9) & (off < half + 1.5)
        outer, inner = (edge & (d > 0.0)).view(np.uint8), (edge & (d < 0.0)).view(np.uint8)
        if cv2.countNonZero(outer) < 8 or cv2.countNonZero(inner) < 8:
            return None
        r_out = cv2.mean(cov, mask=outer)[0] + cv2.mean(rr, mask=outer)[0] - 0.5
        r_in = cv2.mean(rr, mask=inner)[0] + 0.5 - cv2.mean(cov, mask=inner)[0]
        model = _clip01(rr - r_in + 0.5) * _clip01(r_out - rr + 0.5)
        band = np.abs(rr - 0.5 * (r_in + r_out)) < 0.5 * (r_out - r_in) + 1.5
        w = np.where(hidden, model * level, grey_pos[b0:b1, a0:a1]) * band
        m = cv2.moments(w)
        if not m["m00"] > 0.0:
            return None
        centre = (m["m10"] / m["m00"] + u0 + a0, m["m01"] / m["m00"] + v0 + b0)
    ratio = r_in / r_out
    if not (
        cfg.ring_outer_radius_px[0] <= r_out <= cfg.ring_outer_radius_px[1]
        and cfg.ring_inner_ratio[0] <= ratio <= cfg.ring_inner_ratio[1]
    ):
        return None
    return centre, math.pi * (r_out**2 - r_in**2)


def _clip01(x: FloatArray) -> FloatArray:
    """``np.clip(x, 0, 1)`` in place, by maximum and minimum (np.clip's dispatch costs
    more than the work on a ring's box)."""
    np.maximum(x, 0.0, out=x)
    np.minimum(x, 1.0, out=x)
    return x


def _dist2(pts: FloatArray, centre: Sequence[float]) -> FloatArray:
    """Squared distances of points (N, 2) from ``centre`` (u, v), px²."""
    du, dv = pts[:, 0] - centre[0], pts[:, 1] - centre[1]
    out: FloatArray = du * du + dv * dv
    return out


def _fit_concentric(
    outer: FloatArray, inner: FloatArray
) -> tuple[tuple[float, float], float, float, float] | None:
    """Algebraic (Kåsa) fit of two concentric circles to edge points (N, 2), px:
    (centre (u, v), outer radius, inner radius, RMS residual), or None for fewer than 8
    points on either circle.

    Least squares for 2·c·p + k_j = |p|² (k_j = r_j² − |c|², j = outer, inner) by its
    4 × 4 normal equations, solved with cv2.solve (numpy.linalg.solve's per-call
    overhead exceeds the work here)."""
    n_out = len(outer)
    if n_out < 8 or len(inner) < 8:
        return None
    # centred coordinates keep the 4 × 4 system well-conditioned
    ou, ov, _, _ = cv2.mean(outer.reshape(-1, 1, 2))
    pts = np.concatenate([outer, inner]) - (ou, ov)
    A = np.zeros((len(pts), 4))
    A[:, :2] = 2.0 * pts
    A[:n_out, 2] = 1.0
    A[n_out:, 3] = 1.0
    rhs = (A.T @ _dist2(pts, (0.0, 0.0)))[:, None]
    ok, sol = cv2.solve(A.T @ A, rhs, flags=cv2.DECOMP_LU)
    if not ok:
        return None
    cu, cv, k_out, k_in = (float(x) for x in sol[:, 0])
    r2_out, r2_in = k_out + cu * cu + cv * cv, k_in + cu * cu + cv * cv
    if r2_out <= 0.0 or r2_in <= 0.0:
        return None
    r_out, r_in = math.sqrt(r2_out), math.sqrt(r2_in)
    d = np.sqrt(_dist2(pts, (cu, cv)))
    d[:n_out] -= r_out
    d[n_out:] -= r_in
    return (cu + ou, cv + ov), r_out, r_in, math.sqrt(float(d @ d) / len(d))
