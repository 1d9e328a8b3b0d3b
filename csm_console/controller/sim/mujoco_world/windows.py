"""Where the markers are in a camera's render: the windows the markers' pass renders.

The markers cover a few hundred of a frame's 300 000 pixels; MuJoCo's pass of them costs
what its pixels cost (clearing, multisampling, resolving and reading the frame buffer on
a software rasteriser), so :mod:`csm_console.controller.sim.mujoco_world.cameras`
renders them only in boxes that contain every pixel they can touch. Pure functions:

- :func:`footprint_box`: the box of a marker's bounding sphere, projected by the render's
  pinhole at every instant of the exposure (the union of its footprints, so its blur);
- :func:`merge_boxes`: boxes that overlap become their union (a marker that hides the
  other must be rendered with it, MuJoCo's depth test deciding);
- :func:`lens_box`: the output pixels whose lens remap reads a box of the render.

Boxes are ``(row0, row1, col0, col1)``, half-open, in pixels of an image whose pixel
``[r, c]`` covers [c, c + 1) × [r, r + 1) (OpenGL's pixels, counted from the top).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from csm_console.controller.arrays import FloatArray
from csm_console.controller.sim.camera_model import PinholeCamera

__all__ = ["Box", "footprint_box", "lens_box", "merge_boxes", "sphere_corners"]

Box = tuple[int, int, int, int]
"""(row0, row1, col0, col1), half-open, px."""

PAD_PX = 1
"""Pixels added on each side of a box: a pixel is touched when one of its multisamples is
covered, and every such pixel holds a projected point of the bounding box; one more
pixel absorbs the single-precision projection of OpenGL."""


def sphere_corners(centres_m: FloatArray, radius_m: float) -> FloatArray:
    """The corners of the axis-aligned cube around each sphere (centre ± radius), shape
    (n · 8, 3), m, for centres of shape (n, 3). A sphere lies inside its cube, and a
    pinhole maps the cube (all in front of the camera) onto the convex hull of its
    corners' images: their bounding box bounds the sphere's image."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    c = np.asarray(centres_m, dtype=np.float64).reshape(-1, 1, 3)
    out: FloatArray = (c + radius_m * signs[None, :, :]).reshape(-1, 3)
    return out


def footprint_box(
    points_m: FloatArray,
    cam_pos_m: FloatArray,
    cam_mat: FloatArray,
    *,
    fovy_deg: float,
    size: tuple[int, int],
    near_m: float,
) -> Box | None:
    """The pixels of a MuJoCo camera's render that the points' convex hull can touch.

    Args:
        points_m: shape (n, 3), m, world frame (e.g. :func:`sphere_corners`).
        cam_pos_m, cam_mat: the camera's position (3,) and orientation (9,) or (3, 3)
            (MuJoCo's ``cam_xpos``, ``cam_xmat``: columns x right, y up, −z forward).
        fovy_deg: the vertical field of view, degrees.
        size: the render's (height, width), px; the principal point is its centre.
        near_m: the near clipping distance, m.

    Returns:
        The box clipped to the render, padded by ``PAD_PX``; None when the hull is out
        of the render or behind the near plane; the whole render when it straddles the
        near plane (its image is unbounded).
    """
    h, w = size
    R = np.asarray(cam_mat, dtype=np.float64).reshape(3, 3)
    pc = (np.asarray(points_m, dtype=np.float64) - np.asarray(cam_pos_m)) @ R
    depth = -pc[:, 2]
    if np.all(depth <= near_m):
        return None
    if np.any(depth <= near_m):
        return (0, h, 0, w)
    f = 0.5 * h / math.tan(math.radians(0.5 * fovy_deg))
    x = 0.5 * w + f * pc[:, 0] / depth
    y = 0.5 * h - f * pc[:, 1] / depth
    c0 = max(math.floor(float(x.min())) - PAD_PX, 0)
    c1 = min(math.ceil(float(x.max())) + PAD_PX, w)
    r0 = max(math.floor(float(y.min())) - PAD_PX, 0)
    r1 = min(math.ceil(float(y.max())) + PAD_PX, h)
    if c0 >= c1 or r0 >= r1:
        return None
    return (r0, r1, c0, c1)


def merge_boxes(boxes: Sequence[Box]) -> list[Box]:
    """The boxes with every overlapping pair replaced by its union, until none overlap."""
    out = list(boxes)
    merged = True
    while merged:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                if a[0] < b[1] and b[0] < a[1] and a[2] < b[3] and b[2] < a[3]:
                    out[i] = (min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3]))
                    del out[j]
                    merged = True
                    break
            if merged:
                break
    return out


def lens_box(box: Box, cam: PinholeCamera, margin_px: int) -> Box | None:
    """The output pixels (cam.width × cam.height) whose bilinear lens remap
    (:func:`csm_console.controller.sim.mujoco_world.cameras.distortion_maps`) reads a
    pixel of ``box`` in the render with ``margin_px`` around the image.

    An output pixel reads the render at its undistorted position (x, y) and the pixels
    floor(x) and floor(x) + 1 (and the same in y): it reads the box when x lies in
    (col0 − 1, col1) and y in (row0 − 1, row1). The lens maps that rectangle's boundary
    onto the boundary of its image (k1 keeps the map one-to-one inside the frame), so
    the distorted boundary, sampled every half pixel, bounds it; one pixel more absorbs
    the sampling and the remap's 1/32-px weights.
    """
    r0, r1, c0, c1 = box
    f, cx, cy = cam.focal_px, 0.5 * cam.width, 0.5 * cam.height
    xs = np.arange(c0 - 1.0, c1 + 0.25, 0.5)
    ys = np.arange(r0 - 1.0, r1 + 0.25, 0.5)
    x = np.concatenate([xs, xs, np.full_like(ys, c0 - 1.0), np.full_like(ys, float(c1))])
    y = np.concatenate([np.full_like(xs, r0 - 1.0), np.full_like(xs, float(r1)), ys, ys])
    # the inverse of the maps: render position → undistorted normalised → distorted px
    xu = (x + 0.5 - margin_px - cx) / f
    yu = (y + 0.5 - margin_px - cy) / f
    scale = 1.0 + cam.k1 * (xu * xu + yu * yu)
    u, v = f * xu * scale + cx, f * yu * scale + cy
    oc0 = max(math.floor(float(u.min())) - 1, 0)
    oc1 = min(math.ceil(float(u.max())) + 2, cam.width)
    or0 = max(math.floor(float(v.min())) - 1, 0)
    or1 = min(math.ceil(float(v.max())) + 2, cam.height)
    if oc0 >= oc1 or or0 >= or1:
        return None
    return (or0, or1, oc0, oc1)
