"""Pre-plan: the grid of poses whose samples seed the view parameters (SPEC.md §2)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from controller.kinematics import DeltaGeometry

__all__ = ["preplan_grid"]


def preplan_grid(
    geom: DeltaGeometry, spacing_xy: float = 50.0, spacing_z: float = 25.0
) -> NDArray[np.float64]:
    """Grid over the workspace box: ``spacing_xy`` mm in x and y, ``spacing_z`` mm in z,
    including both faces of the box on every axis.

    Returns:
        Shape (N, 3), mm, base frame; for the default box 6 × 6 × 10 = 360 poses.
    """
    if not (spacing_xy > 0 and spacing_z > 0):
        raise ValueError(f"grid spacings must be positive; got {spacing_xy}, {spacing_z}")
    lo, hi = geom.workspace_bounds()
    axes = [
        np.linspace(lo[k], hi[k], int(np.floor((hi[k] - lo[k]) / s + 1e-9)) + 1)
        for k, s in enumerate((spacing_xy, spacing_xy, spacing_z))
    ]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid
