"""Velocity CSM control law, eq (26) (paper §4; docs/math.md §4).

q̇ = J_q⁻¹ J_x J_csm⁺ [K (s* − s) + ṡ*], K = k·I_{2N}, for N ≥ 2 cameras, with
whole-vector joint-speed saturation and the paper's 1 px convergence test.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray
from csm_console.controller.math.camera_space import JacobianMode, csm_jacobian, pinv_solve
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    forward_kinematics,
    inverse_jacobian,
)
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.math.validation import require_numbers

__all__ = [
    "ControlLawConfig",
    "ControlOutput",
    "compute_joint_velocity",
    "is_converged",
    "saturate",
]


@dataclass(frozen=True)
class ControlLawConfig:
    """Parameters of eq (26).

    Attributes:
        k: scalar gain of K = k·I, 1/s (paper: 2.3 static, 2.3/2.7/3.1 conveyor,
            2.7 freehand).
        jacobian_mode: ``"paper"`` (constant blocks, eq 21) or ``"exact"`` (docs/math.md §3).
        rcond: relative cut-off of the pseudo-inverse J_csm⁺ (numpy.linalg.pinv).
        drive: the drives' limits: the whole q̇ is scaled to respect their speed, rad/s;
            their acceleration, rad/s², is what a planner assumes when the loop was not
            identified.
        convergence_px: convergence threshold on every camera coordinate, px.
        stop_at_convergence: the paper's rule (§5.4 step 6): command zero while every
            coordinate is within ``convergence_px``.
        feedforward: add the target's camera-space velocity ṡ* (eq 26); False sets it
            to zero (the paper's "no KF" condition).
    """

    k: float = 2.3
    jacobian_mode: JacobianMode = "exact"
    rcond: float = 1e-6
    drive: DriveLimits = field(default_factory=DriveLimits)
    convergence_px: float = 1.0
    stop_at_convergence: bool = False
    feedforward: bool = True

    def __post_init__(self) -> None:
        require_numbers(self, positive=("k", "rcond", "convergence_px"))
        if not isinstance(self.drive, DriveLimits):
            raise ValueError(f"ControlLawConfig.drive must be DriveLimits; got {self.drive!r}")
        if self.rcond >= 1.0:
            raise ValueError(f"ControlLawConfig.rcond must be < 1; got {self.rcond}")
        if self.jacobian_mode not in ("paper", "exact"):
            raise ValueError(
                f"ControlLawConfig.jacobian_mode must be 'paper' or 'exact'; "
                f"got {self.jacobian_mode!r}"
            )

    @property
    def max_joint_speed(self) -> float:
        """The drives' speed limit, rad/s."""
        return self.drive.max_joint_speed

    @property
    def max_joint_accel(self) -> float:
        """The drives' acceleration limit, rad/s²."""
        return self.drive.max_joint_accel


@dataclass(frozen=True)
class ControlOutput:
    """One evaluation of the law.

    Attributes:
        q_dot: joint-velocity command, shape (3,), rad/s (after saturation).
        x_dot: the Cartesian velocity it realises, shape (3,), mm/s, base frame.
        e: camera-space error s* − s, shape (2N,), px (eq 22).
        x_err: the Cartesian displacement the error asks for, J_csm⁺ e, shape (3,), mm.
        x_ff: the feed-forward's Cartesian velocity J_csm⁺ ṡ*, shape (3,), mm/s.
        converged: every |e_j| < convergence_px.
        saturated: the command was scaled down to the joint-speed limit.
    """

    q_dot: FloatArray
    x_dot: FloatArray
    e: FloatArray
    converged: bool
    saturated: bool
    x_err: FloatArray | None = None
    x_ff: FloatArray | None = None


def is_converged(e: ArrayLike, threshold_px: float = 1.0) -> bool:
    """Paper §5.4 step 2: every camera coordinate of ``e`` (px) is below the threshold."""
    err = np.asarray(e, dtype=np.float64)
    if not np.all(np.isfinite(err)):
        raise ValueError("camera-space error contains NaN or Inf")
    return bool(np.all(np.abs(err) < threshold_px))


def saturate(q_dot: ArrayLike, limit: float) -> tuple[FloatArray, float]:
    """Scale the whole joint-velocity vector (rad/s) so max |q̇_i| ≤ limit, keeping its
    direction. Returns (q̇, the scale factor applied, 1.0 when within the limit)."""
    q = np.asarray(q_dot, dtype=np.float64)
    peak = float(np.abs(q).max())
    if peak <= limit:
        return q, 1.0
    scale = limit / peak
    return q * scale, scale


def _vector(x: ArrayLike, shape: tuple[int, ...], name: str) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}; got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or Inf: {arr!r}")
    return arr


def compute_joint_velocity(
    theta: ArrayLike,
    Ps: Sequence[ArrayLike],
    s: ArrayLike,
    s_star: ArrayLike,
    s_star_dot: ArrayLike | None,
    geom: DeltaGeometry,
    config: ControlLawConfig,
    p_base: ArrayLike | None = None,
    x_dot_extra: ArrayLike | None = None,
) -> ControlOutput:
    """Evaluate eq (26) once.

    Args:
        theta: encoder reading θ_i1, shape (3,), rad.
        Ps: view parameters of the N ≥ 2 cameras, each shape (3, 4).
        s: end-effector marker in every camera [u¹ v¹ u² v² …], shape (2N,), px.
        s_star: target in every camera, shape (2N,), px.
        s_star_dot: target's camera-space velocity ṡ*, shape (2N,), px/s; None = 0.
        geom: the *nominal* kinematic model.
        config: gains and switches.
        p_base: nominal FK of ``theta``, shape (3,), mm (computed when None). It is where
            the exact J_csm is evaluated: the pre-plan's samples use the same model.
        x_dot_extra: a Cartesian velocity added to eq (26)'s, shape (3,), mm/s (the
            integral action); None = 0.
    Raises:
        ValueError: NaN / Inf or wrong shapes; SingularConfigurationError near a
            singularity of the robot.
    """
    n_cams = len(Ps)
    if n_cams < 2:
        raise ValueError(f"eq (26) needs at least 2 cameras; got {n_cams}")
    th = _vector(theta, (3,), "theta")
    s_ = _vector(s, (2 * n_cams,), "s")
    s_star_ = _vector(s_star, (2 * n_cams,), "s_star")
    ff = (
        np.zeros(2 * n_cams)
        if s_star_dot is None or not config.feedforward
        else _vector(s_star_dot, (2 * n_cams,), "s_star_dot")
    )
    p = forward_kinematics(th, geom) if p_base is None else _vector(p_base, (3,), "p_base")

    # eq (22)
    e = s_star_ - s_
    converged = bool((np.abs(e) < config.convergence_px).all())  # is_converged; e is finite
    if converged and config.stop_at_convergence:
        zero = np.zeros(3)
        return ControlOutput(q_dot=zero, x_dot=zero.copy(), e=e, converged=True, saturated=False)
    J_csm = csm_jacobian(Ps, p, config.jacobian_mode)
    # eq (26): ẋ = J_csm⁺ [K e + ṡ*], K = k·I — as k·J_csm⁺e + J_csm⁺ṡ* (linear)
    x_err, x_ff = pinv_solve(J_csm, np.stack([e, ff], axis=1), config.rcond).T  # one SVD
    x_dot = config.k * x_err + x_ff
    if x_dot_extra is not None:
        x_dot = x_dot + _vector(x_dot_extra, (3,), "x_dot_extra")
    # eq (5): q̇ = J_q⁻¹ J_x ẋ
    q_dot, scale = saturate(inverse_jacobian(th, p, geom) @ x_dot, config.max_joint_speed)
    if not np.isfinite(q_dot).all():
        raise ValueError(f"control law produced a non-finite command {q_dot!r}")
    return ControlOutput(
        q_dot=q_dot,
        x_dot=x_dot * scale,
        e=e,
        converged=converged,
        saturated=scale < 1.0,
        x_err=x_err,
        x_ff=x_ff,
    )
