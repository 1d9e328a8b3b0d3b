"""How close any controller can be to a moving target, given the drives' limits.

A lower bound, not a controller: from rest at the start pose, joint i can be anywhere
within θ_i(0) ± d(t) at time t, with d the distance a bang-bang move covers under the
speed limit v and acceleration limit a after the dead time t₀ in which no command has
acted yet,

    d(t) = ½·a·τ²                 for τ = t − t₀ ≤ v/a,
    d(t) = v²/(2a) + v·(τ − v/a)   beyond,

the box clipped to the joint range. No trajectory is closer to the target at time t than
the box's closest point (the servo lag, the jerk and the need to arrive with the
target's speed only make it farther), so the RMS of those distances over a protocol's
scored window bounds its score from below. ``csm-console reach`` prints it for a rig's
conveyor cells: a cell whose bound is above a fifth of the paper's method cannot be won
by 5× by any controller.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize

from controller.kinematics import DeltaGeometry, forward_kinematics, inverse_kinematics
from controller.limits import DriveLimits

__all__ = ["bang_bang_reach", "closest_reachable_mm", "scored_rms_bound"]

FloatArray = NDArray[np.float64]


def bang_bang_reach(t: float, limits: DriveLimits, dead_s: float) -> float:
    """The farthest a joint gets from rest in time t (s), rad: the speed and
    acceleration limits of ``limits``, nothing before ``dead_s`` (s)."""
    tau = max(0.0, t - dead_s)
    v, a = limits.max_joint_speed, limits.max_joint_accel
    if tau <= v / a:
        return 0.5 * a * tau * tau
    return v * v / (2.0 * a) + v * (tau - v / a)


def closest_reachable_mm(
    target_mm: ArrayLike,
    theta0: ArrayLike,
    reach_rad: float,
    limits: DriveLimits,
    geom: DeltaGeometry,
) -> float:
    """The distance, mm, from ``target_mm`` (shape (3,), base frame) to the nearest
    platform position with every joint within ``reach_rad`` of ``theta0`` (shape (3,),
    rad) and within the joint range: a box-bounded least squares on the forward
    kinematics, started from the target's inverse kinematics clipped to the box."""
    p = np.asarray(target_mm, dtype=np.float64)
    th0 = np.asarray(theta0, dtype=np.float64)
    lo_j, hi_j = limits.joint_limits
    lo = np.maximum(th0 - reach_rad, lo_j)
    hi = np.minimum(th0 + reach_rad, hi_j)
    try:
        start = np.clip(inverse_kinematics(p, geom), lo, hi)
    except ValueError:
        start = th0.copy()

    def cost(theta: FloatArray) -> float:
        try:
            d = forward_kinematics(theta, geom) - p
        except ValueError:  # outside the model's assembly: far away
            return 1e12
        return float(d @ d)

    best = minimize(cost, start, method="L-BFGS-B", bounds=list(zip(lo, hi, strict=True)))
    return math.sqrt(max(float(best.fun), 0.0))


def scored_rms_bound(
    times_s: ArrayLike,
    targets_mm: ArrayLike,
    start_mm: ArrayLike,
    limits: DriveLimits,
    geom: DeltaGeometry,
    dead_s: float,
) -> float:
    """The lowest RMS error, mm, that any controller starting at rest at ``start_mm``
    (shape (3,), mm) can reach over the cycles at ``times_s`` (shape (m,), s from the
    start) against the target at ``targets_mm`` (shape (m, 3), mm) — see the module's
    docstring."""
    theta0 = inverse_kinematics(np.asarray(start_mm, dtype=np.float64), geom)
    t = np.asarray(times_s, dtype=np.float64)
    P = np.asarray(targets_mm, dtype=np.float64).reshape(len(t), 3)
    d = [
        closest_reachable_mm(p, theta0, bang_bang_reach(float(tt), limits, dead_s), limits, geom)
        for tt, p in zip(t, P, strict=True)
    ]
    return float(np.sqrt(np.mean(np.square(d))))
