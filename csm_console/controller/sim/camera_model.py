"""True camera model of the simulated rig: pinhole with radial distortion (docs/math.md §7).

This is ground truth: the controller never sees it, only the images it renders (and the
view parameters it fits from pre-plan samples).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray
from csm_console.controller.math.camera_space import CameraPose

__all__ = ["PinholeCamera", "camera_pose_from_pinhole", "default_camera_pair"]


def _look_at(position: FloatArray, target: FloatArray) -> FloatArray:
    """Rotation base → camera (rows: camera x right, y down, z forward), shape (3, 3)."""
    z = target - position
    z /= np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    norm = np.linalg.norm(x)
    if norm < 1e-9:
        raise ValueError("camera looks straight up or down: its roll is undefined")
    x /= norm
    y = np.cross(z, x)
    return np.stack([x, y, z])


@dataclass(frozen=True)
class PinholeCamera:
    """A pinhole camera looking from ``position`` at ``look_at``.

    Attributes:
        position: optical centre, shape (3,), mm, base frame.
        look_at: a point on the optical axis, shape (3,), mm, base frame.
        focal_px: focal length, px.
        width, height: image size, px; the principal point is the image centre.
        k1: radial distortion coefficient on normalised coordinates
            (x_d = x·(1 + k1·r²)).
    """

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    focal_px: float = 1600.0
    width: int = 640
    height: int = 480
    k1: float = -0.1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.focal_px) and self.focal_px > 0):
            raise ValueError(f"focal_px must be positive; got {self.focal_px}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive; got {self.width}×{self.height}")
        _look_at(np.asarray(self.position, float), np.asarray(self.look_at, float))

    @property
    def rotation(self) -> FloatArray:
        """Base → camera rotation, shape (3, 3)."""
        return _look_at(np.asarray(self.position, float), np.asarray(self.look_at, float))

    @property
    def intrinsics(self) -> FloatArray:
        """K, shape (3, 3), px."""
        return np.array(
            [
                [self.focal_px, 0.0, self.width / 2.0],
                [0.0, self.focal_px, self.height / 2.0],
                [0.0, 0.0, 1.0],
            ]
        )

    def projection_matrix(self) -> FloatArray:
        """The undistorted camera as view parameters: shape (3, 4), p34 = 1."""
        Rm = self.rotation
        t = -Rm @ np.asarray(self.position, float)
        P = self.intrinsics @ np.hstack([Rm, t[:, None]])
        result: FloatArray = P / P[2, 3]
        return result

    def to_camera(self, X: ArrayLike) -> FloatArray:
        """Base-frame points (…, 3), mm -> camera-frame points (…, 3), mm."""
        X_ = np.asarray(X, dtype=np.float64)
        out: FloatArray = (X_ - np.asarray(self.position)) @ self.rotation.T
        return out

    def project(self, X: ArrayLike) -> FloatArray:
        """True (distorted) image points of base-frame points (…, 3), mm -> (…, 2), px.

        Raises ValueError for points behind the camera.
        """
        Xc = self.to_camera(X)
        if np.any(Xc[..., 2] <= 1e-6):
            raise ValueError("point behind the camera")
        xn = Xc[..., :2] / Xc[..., 2:3]
        r2 = np.sum(xn * xn, axis=-1, keepdims=True)
        xd = xn * (1.0 + self.k1 * r2)
        uv: FloatArray = xd * self.focal_px + np.array([self.width / 2.0, self.height / 2.0])
        return uv


def default_camera_pair(
    workspace_center: ArrayLike = (0.0, 0.0, -337.5), *, k1: float = -0.1
) -> tuple[PinholeCamera, PinholeCamera]:
    """The placement of docs/math.md §7 (paper §5.1): at (±450, −1430, +300) mm from the
    workspace centre, looking at it (1.5 m away, 0.9 m apart)."""
    c = np.asarray(workspace_center, dtype=np.float64)
    cams = tuple(
        PinholeCamera(position=tuple(c + np.array([dx, -1430.0, 300.0])), look_at=tuple(c), k1=k1)
        for dx in (-450.0, 450.0)
    )
    return cams[0], cams[1]


def camera_pose_from_pinhole(cam: PinholeCamera, name: str) -> CameraPose:
    """The exact pose of a (simulated) pinhole camera.

    Args:
        cam: the true camera model; its principal point is the image centre.
        name: label for the frustum.
    """
    fov_y = 2.0 * math.atan(0.5 * cam.height / cam.focal_px)
    return CameraPose(
        position=np.asarray(cam.position, dtype=np.float64),
        R_base_to_cam=cam.rotation,
        fov_y_rad=fov_y,
        aspect=cam.width / cam.height,
        name=name,
    )
