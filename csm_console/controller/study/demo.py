"""A closed-loop toy of eq (26): exact kinematics, noise-free projection, no latency.

Used by ``csm-console demo`` and by the tests. The cameras are the simulated rig's
true cameras (with radial distortion); the controller sees only their projections and
the view parameters fitted from a pre-plan grid, as it would on the rig.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.control.preplan import preplan_grid
from csm_console.controller.math.camera_space import ViewParameterEstimator
from csm_console.controller.math.control_law import (
    ControlLawConfig,
    compute_joint_velocity,
    is_converged,
)
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    forward_kinematics,
    inverse_kinematics,
)
from csm_console.controller.sim.camera_model import PinholeCamera, default_camera_pair

__all__ = ["ToyServoResult", "toy_servo"]


@dataclass(frozen=True)
class ToyServoResult:
    """Outcome of :func:`toy_servo`.

    Attributes:
        cycles: cycles until every |e| < ``threshold_px``, or None if it never did.
        error_px: max |e| per cycle, shape (n,), px.
        error_mm: distance to the target per cycle, shape (n,), mm.
    """

    cycles: int | None
    error_px: NDArray[np.float64]
    error_mm: NDArray[np.float64]


def toy_servo(
    start: ArrayLike,
    target: ArrayLike,
    config: ControlLawConfig,
    *,
    geom: DeltaGeometry | None = None,
    cameras: tuple[PinholeCamera, ...] | None = None,
    period_s: float = 0.048,
    threshold_px: float = 0.1,
    max_cycles: int = 400,
) -> ToyServoResult:
    """Servo from ``start`` to ``target`` (shape (3,), mm, base frame) with eq (26),
    integrating θ ← θ + q̇·Δt each cycle."""
    geom = geom or DeltaGeometry()
    cams = cameras or default_camera_pair(geom.workspace_center)
    grid = preplan_grid(geom)
    target_ = np.asarray(target, dtype=np.float64)

    def observe(p: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.concatenate([cam.project(p) for cam in cams])

    s_star = observe(target_)
    Ps = [
        ViewParameterEstimator(grid, cam.project(grid)).fit(s_star[2 * c : 2 * c + 2])
        for c, cam in enumerate(cams)
    ]
    theta = inverse_kinematics(start, geom)
    err_px, err_mm = [], []
    for cycle in range(max_cycles):
        p = forward_kinematics(theta, geom)
        out = compute_joint_velocity(theta, Ps, observe(p), s_star, None, geom, config, p)
        err_px.append(float(np.abs(out.e).max()))
        err_mm.append(float(np.linalg.norm(p - target_)))
        if is_converged(out.e, threshold_px):
            return ToyServoResult(cycle, np.array(err_px), np.array(err_mm))
        theta = theta + out.q_dot * period_s
    return ToyServoResult(None, np.array(err_px), np.array(err_mm))
