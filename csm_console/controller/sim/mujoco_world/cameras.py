"""The cameras of the MuJoCo world: MuJoCo's offscreen renderer, then the lens and sensor.

Per frame and camera:

- MuJoCo renders (pinhole, OpenGL through EGL on the CPU: ``MUJOCO_GL=egl``),
  ``RENDER_MARGIN_PX`` beyond each edge, with MuJoCo's multisampling (``offsamples``,
  4×) as the anti-aliasing: the still scene (textured wall, table, lit) once per camera,
  and the two markers at each of the exposure's instants in a pass of their own, unlit,
  the disc in the blue channel and the ring in the green, so that each channel is that
  marker's coverage of the pixel (MuJoCo's depth test lets the disc hide the ring);
- the markers' pass renders only boxes around the markers
  (:mod:`csm_console.controller.sim.mujoco_world.windows`: each marker's bounding sphere
  projected at every instant of the exposure, overlapping boxes merged), each box with
  the frustum of its part of the frame, so that its pixels are the full frame's pixels;
- exposure blur: the coverages are averaged over the instants;
- the frame is the scene's render where no marker covers it and each marker's grey level
  where it does: I = B·(1 − a_disc − a_ring) + L_disc·a_disc + L_ring·a_ring (the
  scene does not move, so its render is reused);
- lens: radial distortion k1 applied by remapping (``cv2.remap``, bilinear) from the
  pinhole render: each output pixel takes the render at its undistorted position. The
  remap is linear, so the frame through the lens is the scene's (remapped once) plus
  each box's I − B remapped into the output pixels that read the box;
- sensor: Gaussian read noise, rounding and clipping to 8-bit grey, over the whole frame.

Pixel convention: the output follows the project's (OpenCV's): ``image[v, u]`` is
centred on the image point (u, v) and the principal point is (width/2, height/2), so a
point projects where :meth:`csm_console.controller.sim.camera_model.PinholeCamera.project` says.
OpenGL's pixel centres sit half a pixel off that; the remap takes the half pixel in.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import mujoco
import numpy as np
from numpy.typing import NDArray

from csm_console.controller.arrays import FloatArray
from csm_console.controller.sim.camera_model import PinholeCamera
from csm_console.controller.sim.mujoco_world.mjcf import (
    MARKER_GROUP,
    RENDER_MARGIN_PX,
    SITE_GROUP,
    STRUCTURE_GROUP,
)
from csm_console.controller.sim.mujoco_world.windows import (
    Box,
    footprint_box,
    lens_box,
    merge_boxes,
    sphere_corners,
)

__all__ = ["MujocoCameras", "distortion_maps"]

UInt8Array = NDArray[np.uint8]
_HIDDEN_M = (0.0, 0.0, 10.0)
"""Where a hidden target goes: far above the cameras' views."""


def distortion_maps(cam: PinholeCamera, margin_px: int) -> tuple[NDArray[np.float32], ...]:
    """``cv2.remap`` maps from the distorted output image (cam.width × cam.height) to the
    pinhole render with ``margin_px`` around it: for every output pixel, where it is in
    the render (x map, y map), each shape (height, width), px."""
    f, cx, cy = cam.focal_px, 0.5 * cam.width, 0.5 * cam.height
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height))
    xd, yd = (u - cx) / f, (v - cy) / f
    xu, yu = xd.copy(), yd.copy()
    for _ in range(20):  # x_d = x_u·(1 + k1·r_u²), solved by fixed-point iteration
        scale = 1.0 + cam.k1 * (xu * xu + yu * yu)
        xu, yu = xd / scale, yd / scale
    # OpenGL's pixel j is centred at j + 0.5 from the image's corner: −0.5
    map_x = (f * xu + cx - 0.5 + margin_px).astype(np.float32)
    map_y = (f * yu + cy - 0.5 + margin_px).astype(np.float32)
    return map_x, map_y


class _OwnedGLContext(mujoco.GLContext):  # type: ignore[misc]
    """A GL context freed only by its :class:`_Offscreen` (after MuJoCo's context in it):
    the garbage collector may finalise the two in any order, and MuJoCo's context,
    freed while another world's GL context is current, deletes that world's buffers
    and display lists (ids are per context: the same numbers)."""

    def __del__(self) -> None:
        pass


class _Offscreen:
    """An EGL context and MuJoCo's multisampled offscreen buffer (the model's
    ``offwidth`` × ``offheight``) that renders a box of a fixed camera's view."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        vis = model.vis.global_
        self.gl: _OwnedGLContext | None = None
        self.context: mujoco.MjrContext | None = None
        self.gl = _OwnedGLContext(int(vis.offwidth), int(vis.offheight))
        self.gl.make_current()
        self.context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self.context)
        self.scene = mujoco.MjvScene(model, maxgeom=1000)
        self._frustum = (0.0, 0.0, 0.0)  # the camera's (bottom, top, centre) at near

    def close(self) -> None:
        """Free MuJoCo's context in this GL context, then the GL context (the one that
        was current stays current)."""
        if self.gl is not None:
            if self.context is not None:
                with self.gl.as_current():
                    self.context.free()
                self.context = None
            self.gl.free()
            self.gl = None

    def __del__(self) -> None:
        self.close()

    def update(self, data: mujoco.MjData, camera: int, option: mujoco.MjvOption) -> None:
        """MuJoCo's scene of ``data`` seen by the model's camera ``camera``."""
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FIXED.value
        cam.fixedcamid = camera
        mujoco.mjv_updateScene(
            self.model, data, option, None, cam, mujoco.mjtCatBit.mjCAT_ALL.value, self.scene
        )
        c = self.scene.camera[0]
        self._frustum = (float(c.frustum_bottom), float(c.frustum_top), float(c.frustum_center))

    def render(self, box: Box, size: tuple[int, int]) -> UInt8Array:
        """RGB of the pixels ``box`` of the last updated scene's render of ``size``
        (height, width), shape (rows, cols, 3), rows from the top. A box smaller than
        the render gets the part of the camera's frustum that it covers, so that its
        pixels are the whole render's: OpenGL fits the frustum's width to the viewport's
        aspect, and the pixels are square."""
        r0, r1, c0, c1 = box
        h, w = size
        rows, cols = r1 - r0, c1 - c0
        if (rows, cols) != (h, w):
            bottom, top, centre = self._frustum
            s = (top - bottom) / h  # a pixel at the near plane
            low = bottom + (h - r1) * s  # OpenGL's rows count from the bottom
            for c in self.scene.camera:
                c.frustum_bottom = low
                c.frustum_top = low + rows * s
                c.frustum_center = centre + (c0 + 0.5 * cols - 0.5 * w) * s
        assert self.gl is not None and self.context is not None, "render after close"
        self.gl.make_current()
        rect = mujoco.MjrRect(0, 0, cols, rows)
        mujoco.mjr_render(rect, self.scene, self.context)
        out = np.empty((rows, cols, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(out, None, rect, self.context)
        return np.flipud(out)


class MujocoCameras:
    """Frames of the MuJoCo world's cameras ``cam0``, ``cam1``, … of the model.

    Args:
        model: the world's model (cameras written from ``cameras``).
        cameras: the true cameras (intrinsics, distortion, image size).
        read_noise: Gaussian read noise, grey levels.
        rng: the read noise's generator.
        disc_level, ring_level: the grey level of a fully covered pixel of each marker.

    ``windowed`` (default True) renders the markers' pass in boxes around the markers;
    False renders it over whole frames (the reference the tests compare with).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        cameras: Sequence[PinholeCamera],
        *,
        read_noise: float,
        rng: np.random.Generator,
        disc_level: float = 250.0,
        ring_level: float = 150.0,
    ) -> None:
        self.model = model
        self.cameras = tuple(cameras)
        self.read_noise = float(read_noise)
        self.rng = rng
        self.windowed = True
        self.data = mujoco.MjData(model)
        m = RENDER_MARGIN_PX
        self._sizes = [(c.height + 2 * m, c.width + 2 * m) for c in self.cameras]
        self._offscreen = _Offscreen(model)
        self._maps = [distortion_maps(c, m) for c in self.cameras]
        self.levels = (float(disc_level), float(ring_level))
        self._markers = mujoco.MjvOption()  # the markers' pass: only their group
        self._markers.geomgroup[:] = 0
        self._markers.geomgroup[MARKER_GROUP] = 1
        self._markers.sitegroup[:] = 0
        self._scene = mujoco.MjvOption()  # the still scene: neither markers nor robot
        self._scene.geomgroup[MARKER_GROUP] = 0
        self._scene.geomgroup[STRUCTURE_GROUP] = 0
        self._scene.sitegroup[:] = 0
        assert SITE_GROUP not in (0, MARKER_GROUP)
        self._camera_ids = [int(model.camera(f"cam{k}").id) for k in range(len(self.cameras))]
        self._target_mocap = int(model.body_mocapid[model.body("target").id])
        self._marker_geoms = [
            int(g) for g in np.flatnonzero(model.geom_group == MARKER_GROUP)
        ]  # the disc and the ring
        self._background = [self._render_scene(k) for k in range(len(self.cameras))]
        self._background_lens = [self.undistorted(b, k) for k, b in enumerate(self._background)]

    def close(self) -> None:
        self._offscreen.close()

    def _render_scene(self, k: int) -> FloatArray:
        """Camera ``k``'s render of the still scene (lit), grey, with the margin."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        h, w = self._sizes[k]
        self._offscreen.update(d, self._camera_ids[k], self._scene)
        out: FloatArray = self._offscreen.render((0, h, 0, w), (h, w))[:, :, 0].astype(np.float64)
        return out

    def _pose(self, q: FloatArray, target_m: FloatArray | None) -> None:
        d = self.data
        d.qpos[:] = q
        d.mocap_pos[self._target_mocap] = _HIDDEN_M if target_m is None else target_m
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_camlight(self.model, d)

    def marker_boxes(
        self, qpos: Sequence[FloatArray], target_m: Sequence[FloatArray | None]
    ) -> list[list[Box]]:
        """Per camera, the boxes of its render (with the margin) that hold every pixel
        the markers touch over the exposure's states (see :meth:`coverages`): each
        marker's bounding sphere (MuJoCo's ``geom_rbound``) at every instant, merged
        where they overlap."""
        m, d = self.model, self.data
        centres: dict[int, list[FloatArray]] = {g: [] for g in self._marker_geoms}
        for q, tgt in zip(qpos, target_m, strict=True):
            self._pose(q, tgt)
            for g in self._marker_geoms:
                centres[g].append(d.geom_xpos[g].copy())
        near = float(m.vis.map.znear * m.stat.extent)
        out: list[list[Box]] = []
        for k, size in enumerate(self._sizes):
            boxes = []
            for g, c in centres.items():
                box = footprint_box(
                    sphere_corners(np.asarray(c), float(m.geom_rbound[g])),
                    d.cam_xpos[self._camera_ids[k]],
                    d.cam_xmat[self._camera_ids[k]],
                    fovy_deg=float(m.cam_fovy[self._camera_ids[k]]),
                    size=size,
                    near_m=near,
                )
                if box is not None:
                    boxes.append(box)
            out.append(merge_boxes(boxes))
        return out

    def _marker_pass(
        self,
        qpos: Sequence[FloatArray],
        target_m: Sequence[FloatArray | None],
        boxes: Sequence[Sequence[Box]],
    ) -> list[list[tuple[Box, FloatArray, FloatArray]]]:
        """Per camera and box of ``boxes``, the disc's and the ring's coverage of each
        pixel of the box, in [0, 1], averaged over the exposure's states."""
        m = self.model
        acc = [[np.zeros((b[1] - b[0], b[3] - b[2], 2)) for b in bs] for bs in boxes]
        active = m.light_active.copy()
        m.light_active[:] = 0  # the markers' pass is unlit: a channel is a coverage
        try:
            for q, tgt in zip(qpos, target_m, strict=True):
                self._pose(q, tgt)
                for k, bs in enumerate(boxes):
                    if not bs:
                        continue
                    self._offscreen.update(self.data, self._camera_ids[k], self._markers)
                    for j, box in enumerate(bs):
                        acc[k][j] += self._offscreen.render(box, self._sizes[k])[:, :, 1:3]
        finally:
            m.light_active[:] = active
        scale = 1.0 / (255.0 * len(qpos))
        return [
            [(box, a[:, :, 1] * scale, a[:, :, 0] * scale) for box, a in zip(bs, ak, strict=True)]
            for bs, ak in zip(boxes, acc, strict=True)
        ]

    def coverages(
        self, qpos: Sequence[FloatArray], target_m: Sequence[FloatArray | None]
    ) -> list[tuple[FloatArray, FloatArray]]:
        """Per camera, the disc's and the ring's coverage of each rendered pixel (with
        the margin), in [0, 1], averaged over the states ``qpos`` (each shape (nq,))
        with the target at ``target_m`` (each shape (3,), m, base frame; None hides it):
        the markers' pass over the whole render."""
        whole = [[(0, h, 0, w)] for h, w in self._sizes]
        return [(cov[0][1], cov[0][2]) for cov in self._marker_pass(qpos, target_m, whole)]

    def pinhole_renders(
        self, qpos: Sequence[FloatArray], target_m: Sequence[FloatArray | None]
    ) -> list[FloatArray]:
        """The exposure's pinhole images (grey, float, with the margin) of the states
        ``qpos`` with the target at ``target_m`` (see :meth:`coverages`), one per
        camera: the markers composited at their levels over the scene's render."""
        L_disc, L_ring = self.levels
        out: list[FloatArray] = []
        for B, (a_disc, a_ring) in zip(
            self._background, self.coverages(qpos, target_m), strict=True
        ):
            out.append(B * (1.0 - a_disc - a_ring) + L_disc * a_disc + L_ring * a_ring)
        return out

    def lens_images(
        self, qpos: Sequence[FloatArray], target_m: Sequence[FloatArray | None]
    ) -> list[NDArray[np.float32]]:
        """The exposure's images through the lens (float, no noise), each shape
        (height, width): the scene's through the lens plus, for each box of
        :meth:`marker_boxes`, the markers' I − B remapped into the output pixels that
        read the box (the remap is linear; I − B is zero outside the boxes)."""
        L_disc, L_ring = self.levels
        boxes = self.marker_boxes(qpos, target_m)
        out = [b.copy() for b in self._background_lens]
        for k, windows in enumerate(self._marker_pass(qpos, target_m, boxes)):
            map_x, map_y = self._maps[k]
            for box, a_disc, a_ring in windows:
                r0, r1, c0, c1 = box
                B = self._background[k][r0:r1, c0:c1]
                delta = (a_disc * (L_disc - B) + a_ring * (L_ring - B)).astype(np.float32)
                lens = lens_box(box, self.cameras[k], RENDER_MARGIN_PX)
                if lens is None:
                    continue
                o0, o1, p0, p1 = lens
                out[k][o0:o1, p0:p1] += cv2.remap(
                    delta,
                    map_x[o0:o1, p0:p1] - np.float32(c0),  # exact: the maps are < 2¹⁴ px
                    map_y[o0:o1, p0:p1] - np.float32(r0),
                    cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT,
                    borderValue=0.0,
                )
        return out

    def frames(
        self, qpos: Sequence[FloatArray], target_m: Sequence[FloatArray | None]
    ) -> tuple[UInt8Array, ...]:
        """8-bit grey frames of an exposure over the states ``qpos`` (see
        :meth:`pinhole_renders`), each shape (height, width): the markers' pass in
        boxes (:meth:`lens_images`) or, with ``windowed`` False, over whole renders."""
        if self.windowed:
            lens = self.lens_images(qpos, target_m)
        else:
            renders = self.pinhole_renders(qpos, target_m)
            lens = [self.undistorted(r, k) for k, r in enumerate(renders)]
        out = []
        for img in lens:
            if self.read_noise > 0:
                noise = self.rng.normal(0.0, self.read_noise, img.shape)
                img = img + noise.astype(np.float32)
            out.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
        return tuple(out)

    def undistorted(self, render: FloatArray, k: int) -> NDArray[np.float32]:
        """A pinhole render of camera ``k`` through its lens (no noise), float."""
        map_x, map_y = self._maps[k]
        return np.asarray(
            cv2.remap(render.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR),
            dtype=np.float32,
        )
