"""The cameras of the MuJoCo world: MuJoCo's offscreen renderer, then the lens and sensor.

Per frame and camera:

- MuJoCo renders (pinhole, OpenGL through EGL on the CPU: ``MUJOCO_GL=egl``),
  ``RENDER_MARGIN_PX`` beyond each edge, with MuJoCo's multisampling (``offsamples``,
  4×) as the anti-aliasing: the still scene (textured wall, table, lit) once per camera,
  and the two markers at each of the exposure's instants in a pass of their own, unlit,
  the disc in the blue channel and the ring in the green, so that each channel is that
  marker's coverage of the pixel (MuJoCo's depth test lets the disc hide the ring);
- exposure blur: the coverages are averaged over the instants;
- the frame is the scene's render where no marker covers it and each marker's grey level
  where it does: I = B·(1 − a_disc − a_ring) + L_disc·a_disc + L_ring·a_ring (the
  scene does not move, so its render is reused; a pass of the markers alone costs a
  fraction of a pass of the whole textured scene on a software rasteriser);
- lens: radial distortion k1 applied by remapping (``cv2.remap``, bilinear) from the
  pinhole render: each output pixel takes the render at its undistorted position;
- sensor: Gaussian read noise, rounding and clipping to 8-bit grey.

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

__all__ = ["MujocoCameras", "distortion_maps"]

UInt8Array = NDArray[np.uint8]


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


class MujocoCameras:
    """Frames of the MuJoCo world's cameras ``cam0``, ``cam1``, … of the model.

    Args:
        model: the world's model (cameras written from ``cameras``).
        cameras: the true cameras (intrinsics, distortion, image size).
        read_noise: Gaussian read noise, grey levels.
        rng: the read noise's generator.
        disc_level, ring_level: the grey level of a fully covered pixel of each marker.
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
        self.data = mujoco.MjData(model)
        m = RENDER_MARGIN_PX
        self._renderers = [
            mujoco.Renderer(model, height=c.height + 2 * m, width=c.width + 2 * m)
            for c in self.cameras
        ]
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
        self._target_mocap = int(model.body_mocapid[model.body("target").id])
        self._background = [self._render_scene(k) for k in range(len(self.cameras))]

    def close(self) -> None:
        for r in self._renderers:
            r.close()
        self._renderers = []

    def _render_scene(self, k: int) -> FloatArray:
        """Camera ``k``'s render of the still scene (lit), grey, with the margin."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        renderer = self._renderers[k]
        renderer.update_scene(d, camera=f"cam{k}", scene_option=self._scene)
        out: FloatArray = renderer.render()[:, :, 0].astype(np.float64)
        return out

    def coverages(
        self, qpos: Sequence[FloatArray], target_m: Sequence[FloatArray | None]
    ) -> list[tuple[FloatArray, FloatArray]]:
        """Per camera, the disc's and the ring's coverage of each rendered pixel (with
        the margin), in [0, 1], averaged over the states ``qpos`` (each shape (nq,))
        with the target at ``target_m`` (each shape (3,), m, base frame; None hides it)."""
        m, d = self.model, self.data
        out: list[tuple[FloatArray, FloatArray]] = []
        active = m.light_active.copy()
        m.light_active[:] = 0  # the markers' pass is unlit: a channel is a coverage
        try:
            for k, renderer in enumerate(self._renderers):
                acc: NDArray[np.float64] | None = None  # the sum over the exposure
                for q, tgt in zip(qpos, target_m, strict=True):
                    d.qpos[:] = q
                    if tgt is None:
                        d.mocap_pos[self._target_mocap] = (0.0, 0.0, 10.0)  # out of view
                    else:
                        d.mocap_pos[self._target_mocap] = tgt
                    mujoco.mj_kinematics(m, d)
                    mujoco.mj_camlight(m, d)
                    renderer.update_scene(d, camera=f"cam{k}", scene_option=self._markers)
                    img = renderer.render()[:, :, 1:3].astype(np.float64)
                    acc = img if acc is None else acc + img
                assert acc is not None
                scale = 1.0 / (255.0 * len(qpos))
                out.append((acc[:, :, 1] * scale, acc[:, :, 0] * scale))
        finally:
            m.light_active[:] = active
        return out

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

    def frames(
        self, qpos: Sequence[FloatArray], target_m: Sequence[FloatArray | None]
    ) -> tuple[UInt8Array, ...]:
        """8-bit grey frames of an exposure over the states ``qpos`` (see
        :meth:`pinhole_renders`), each shape (height, width)."""
        out = []
        for render, (map_x, map_y) in zip(
            self.pinhole_renders(qpos, target_m), self._maps, strict=True
        ):
            img = np.asarray(
                cv2.remap(render.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR),
                dtype=np.float32,
            )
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
