"""The cameras of the MuJoCo world: MuJoCo's offscreen renderer, then the lens and sensor.

Per frame and camera:

- MuJoCo renders the scene (pinhole, OpenGL through EGL on the CPU: ``MUJOCO_GL=egl``)
  at each of the exposure's instants, ``RENDER_MARGIN_PX`` beyond each edge, with
  MuJoCo's multisampling (``offsamples``) as the anti-aliasing;
- exposure blur: the renders are averaged;
- lens: radial distortion k1 applied by remapping (``cv2.remap``, bilinear) from the
  pinhole render: each output pixel takes the render at its undistorted position;
- sensor: Gaussian read noise, rounding and clipping to 8-bit grey.

Pixel convention: the output follows the project's (OpenCV's): ``image[v, u]`` is
centred on the image point (u, v) and the principal point is (width/2, height/2), so a
point projects where :meth:`controller.sim.camera_model.PinholeCamera.project` says.
OpenGL's pixel centres sit half a pixel off that; the remap takes the half pixel in.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import mujoco
import numpy as np
from numpy.typing import NDArray

from controller.sim.camera_model import PinholeCamera
from controller.sim.mujoco_world.mjcf import RENDER_MARGIN_PX, SITE_GROUP, STRUCTURE_GROUP

__all__ = ["MujocoCameras", "distortion_maps"]

FloatArray = NDArray[np.float64]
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
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        cameras: Sequence[PinholeCamera],
        *,
        read_noise: float,
        rng: np.random.Generator,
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
        self._option = mujoco.MjvOption()
        self._option.geomgroup[STRUCTURE_GROUP] = 0
        self._option.sitegroup[:] = 0
        self._option.sitegroup[SITE_GROUP] = 0
        self._target_mocap = int(model.body_mocapid[model.body("target").id])

    def close(self) -> None:
        for r in self._renderers:
            r.close()
        self._renderers = []

    def pinhole_renders(
        self, qpos: Sequence[FloatArray], target_m: Sequence[FloatArray | None]
    ) -> list[FloatArray]:
        """The averaged pinhole renders (grey, float, with the margin) of the states
        ``qpos`` (each shape (nq,)) with the target at ``target_m`` (each shape (3,), m,
        base frame; None hides it), one per camera."""
        m, d = self.model, self.data
        sums: list[FloatArray] = []
        for k, renderer in enumerate(self._renderers):
            acc: FloatArray | None = None  # the sum of the exposure's renders
            for q, tgt in zip(qpos, target_m, strict=True):
                d.qpos[:] = q
                if tgt is None:
                    d.mocap_pos[self._target_mocap] = (0.0, 0.0, 10.0)  # out of view
                else:
                    d.mocap_pos[self._target_mocap] = tgt
                mujoco.mj_kinematics(m, d)
                mujoco.mj_camlight(m, d)
                renderer.update_scene(d, camera=f"cam{k}", scene_option=self._option)
                img = renderer.render()[:, :, 0].astype(np.float64)
                acc = img if acc is None else acc + img
            assert acc is not None
            sums.append(np.asarray(acc, dtype=np.float64) / len(qpos))
        return sums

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
