"""The operator's target as a value: what it is (:class:`TargetStatus`, with a first
click waiting for its second as a :class:`PendingClick`), and the checks every way of
setting it passes (the workspace box and reachability, visibility in every camera).
The part of the runtime that sets it (the clicks and their geometry) is
:mod:`csm_console.app.runtime.target_part`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from csm_console.controller.arrays import FloatArray
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    SingularConfigurationError,
    UnreachableError,
    inverse_kinematics,
)
from csm_console.controller.math.validation import InputError

__all__ = ["PendingClick", "TargetStatus", "check_in_images", "check_workspace"]


@dataclass(frozen=True)
class PendingClick:
    """A first click, waiting for the second in another camera.

    Attributes:
        camera: the camera clicked.
        uv: the click, (u, v), px.
        epipolar: for every other camera, (camera, (a, b, c)): the click's epipolar line
            a·u + b·v + c = 0 there, with a² + b² = 1.
    """

    camera: int
    uv: tuple[float, float]
    epipolar: tuple[tuple[int, tuple[float, float, float]], ...]

    def line_in(self, camera: int) -> tuple[float, float, float]:
        """The first click's epipolar line in ``camera`` (not the clicked one)."""
        return next(line for c, line in self.epipolar if c == camera)

    def to_json(self) -> dict[str, Any]:
        return {
            "camera": self.camera,
            "u": self.uv[0],
            "v": self.uv[1],
            "epipolar": [{"camera": c, "line": list(line)} for c, line in self.epipolar],
        }


@dataclass(frozen=True)
class TargetStatus:
    """The operator's target: none, the ring marker, or fixed pixels (clicks / 3D)."""

    mode: str = "none"  # none | marker | pixels
    source: str = ""  # for pixels: "clicks" or "point" (a 3D point was asked for)
    s_star: FloatArray | None = None  # shape (2N,), px
    point_mm: FloatArray | None = None  # triangulated, shape (3,), mm
    pending: PendingClick | None = None  # a first click and its epipolar lines

    def to_json(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "s_star": None if self.s_star is None else self.s_star.reshape(-1, 2).round(3).tolist(),
            "point_mm": None if self.point_mm is None else self.point_mm.round(2).tolist(),
            "pending": None if self.pending is None else self.pending.to_json(),
        }


def check_workspace(X: FloatArray, geom: DeltaGeometry, what: str) -> None:
    """Refuse a target outside the workspace box (1 mm tolerance) or out of reach.

    Args:
        X: the point, shape (3,), mm, base frame (nominal model).
        geom: the nominal model.
        what: names the point in the refusal ("the clicked point").
    Raises:
        InputError: outside the box, or no inverse kinematics there.
    """
    lo, hi = geom.workspace_bounds()
    tol = 1.0
    if np.any(X < lo - tol) or np.any(X > hi + tol):
        raise InputError(
            f"{what} is at ({X[0]:.0f}, {X[1]:.0f}, {X[2]:.0f}) mm, outside the workspace "
            f"box ({lo[0]:.0f}…{hi[0]:.0f}, {lo[1]:.0f}…{hi[1]:.0f}, {lo[2]:.0f}…"
            f"{hi[2]:.0f}) mm: choose a point the robot can reach"
        )
    try:
        inverse_kinematics(X, geom)
    except (UnreachableError, SingularConfigurationError) as exc:
        raise InputError(f"{what} cannot be reached: {exc}") from None


def check_in_images(uv: FloatArray, image_size: tuple[int, int], what: str) -> None:
    """Refuse image points outside a camera's image.

    Args:
        uv: one point per camera, shape (N, 2), px.
        image_size: (width, height) of every camera, px.
        what: names the point in the refusal.
    Raises:
        InputError: a point outside its image.
    """
    w, h = image_size
    if np.any(uv < 0) or np.any(uv[:, 0] > w - 1) or np.any(uv[:, 1] > h - 1):
        raise InputError(f"{what} is outside a camera's image: it could not be seen")
