"""The boxes of the MuJoCo cameras' markers' pass (csm_console.controller.sim.mujoco_world.windows):
pure geometry, no renderer."""

from __future__ import annotations

import math

import numpy as np

from csm_console.controller.sim.camera_model import PinholeCamera
from csm_console.controller.sim.mujoco_world.cameras import distortion_maps
from csm_console.controller.sim.mujoco_world.windows import (
    footprint_box,
    lens_box,
    merge_boxes,
    sphere_corners,
)

CAM = PinholeCamera(position=(0.0, -800.0, 300.0), look_at=(0.0, 0.0, 0.0), k1=-0.1)


def test_merge_boxes_unites_overlapping_boxes_only() -> None:
    assert merge_boxes([(0, 10, 0, 10), (20, 30, 20, 30)]) == [(0, 10, 0, 10), (20, 30, 20, 30)]
    assert merge_boxes([(0, 10, 0, 10), (5, 15, 8, 20), (14, 30, 19, 25)]) == [(0, 30, 0, 25)]
    assert merge_boxes([(0, 10, 0, 10), (10, 20, 0, 10)]) == [(0, 10, 0, 10), (10, 20, 0, 10)]


def test_footprint_box_holds_the_sphere_and_refuses_what_is_behind() -> None:
    # a camera at the origin looking along −z (MuJoCo's convention), 90° vertical view
    eye = np.eye(3)
    size = (100, 200)
    rng = np.random.default_rng(1)
    for _ in range(50):
        centre = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), -rng.uniform(1, 3)])
        radius = 0.05
        box = footprint_box(
            sphere_corners(centre[None], radius),
            np.zeros(3),
            eye,
            fovy_deg=90.0,
            size=size,
            near_m=0.01,
        )
        assert box is not None
        r0, r1, c0, c1 = box
        # points on the sphere project inside the box
        d = rng.normal(size=(200, 3))
        p = centre + radius * d / np.linalg.norm(d, axis=1, keepdims=True)
        f = 0.5 * size[0] / math.tan(math.radians(45.0))
        x = 0.5 * size[1] + f * p[:, 0] / -p[:, 2]
        y = 0.5 * size[0] - f * p[:, 1] / -p[:, 2]
        inside = (x >= 0) & (x < size[1]) & (y >= 0) & (y < size[0])
        assert np.all((x[inside] >= c0) & (x[inside] < c1) & (y[inside] >= r0) & (y[inside] < r1))
    behind = sphere_corners(np.array([[0.0, 0.0, 1.0]]), 0.05)
    assert footprint_box(behind, np.zeros(3), eye, fovy_deg=90.0, size=size, near_m=0.01) is None
    straddles = sphere_corners(np.array([[0.0, 0.0, 0.0]]), 0.05)
    whole = footprint_box(straddles, np.zeros(3), eye, fovy_deg=90.0, size=size, near_m=0.01)
    assert whole == (0, 100, 0, 200)


def test_lens_box_holds_every_output_pixel_that_reads_the_box() -> None:
    margin = 4
    map_x, map_y = distortion_maps(CAM, margin)
    for box in [(0, 12, 0, 15), (100, 140, 300, 330), (470, 488, 630, 648), (230, 250, 5, 40)]:
        r0, r1, c0, c1 = box
        reads = (map_x > c0 - 1) & (map_x < c1) & (map_y > r0 - 1) & (map_y < r1)
        lens = lens_box(box, CAM, margin)
        if not reads.any():
            continue
        assert lens is not None
        o0, o1, p0, p1 = lens
        rows, cols = np.nonzero(reads)
        assert rows.min() >= o0 and rows.max() < o1 and cols.min() >= p0 and cols.max() < p1
