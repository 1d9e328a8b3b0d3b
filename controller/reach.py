"""How close any controller can be to a moving target, given the drives' limits.

A lower bound, not a controller: from rest at the start pose, joint i can be anywhere
within θ_i(0) ± d(t) at time t, d being the farthest the joint gets after the dead time
t₀ in which no command has acted yet, commanded at full speed v from then on, through
the drive's model ω̇ = clip((c − ω)/τ, ±a) (the loop identification's, docs/math.md):

    τ' = t − t₀;  ω rises at a until ω₁ = max(0, v − a·τ) (at t₁ = ω₁/a), then
    ω = v − (v − ω₁)·e^{−(τ' − t₁)/τ},  d = ∫ω  (τ = 0: the bang-bang move)

and the box is clipped to the joint range. No trajectory is closer to the target at
time t than the box's closest point (the jerk, the joints' coupling and the need to
arrive with the target's speed only make it farther), so the RMS of those distances
over a protocol's scored window bounds its score from below. ``csm-console reach``
prints it for a rig's conveyor cells: a cell whose bound is above a fifth of the
paper's method's score cannot be won by 5× by any controller.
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


def bang_bang_reach(t: float, limits: DriveLimits, dead_s: float, tau_s: float = 0.0) -> float:
    """The farthest a joint gets from rest in time t (s), rad: commanded at the speed
    limit from ``dead_s`` (s) on, through a servo of time constant ``tau_s`` (s) and the
    acceleration limit (see the module's docstring)."""
    tp = max(0.0, t - dead_s)
    v, a = limits.max_joint_speed, limits.max_joint_accel
    w1 = max(0.0, v - a * tau_s)  # the speed where the servo's own rate falls below a
    t1 = w1 / a
    if tp <= t1:
        return 0.5 * a * tp * tp
    d1 = 0.5 * w1 * t1
    if tau_s <= 0.0:
        return d1 + v * (tp - t1)
    x = (tp - t1) / tau_s
    return d1 + v * (tp - t1) - (v - w1) * tau_s * (1.0 - math.exp(-x))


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
    tau_s: float = 0.0,
) -> float:
    """The lowest RMS error, mm, that any controller starting at rest at ``start_mm``
    (shape (3,), mm) can reach over the cycles at ``times_s`` (shape (m,), s from the
    start) against the target at ``targets_mm`` (shape (m, 3), mm), through drives of
    servo time constant ``tau_s`` (s) — see the module's docstring."""
    theta0 = inverse_kinematics(np.asarray(start_mm, dtype=np.float64), geom)
    t = np.asarray(times_s, dtype=np.float64)
    P = np.asarray(targets_mm, dtype=np.float64).reshape(len(t), 3)
    d = [
        closest_reachable_mm(
            p, theta0, bang_bang_reach(float(tt), limits, dead_s, tau_s), limits, geom
        )
        for tt, p in zip(t, P, strict=True)
    ]
    return float(np.sqrt(np.mean(np.square(d))))
