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

From the other side, :func:`best_open_loop_rms` finds a score that *can* be reached: the
best sequence of per-cycle joint commands, knowing the target's whole path in advance,
through the same servo model (:func:`csm_console.controller.math.prediction.advance_joints`),
optimised by bounded quasi-Newton (L-BFGS-B) from two starts. It is an achievable score for a
controller with perfect knowledge (no vision, no noise, the nominal kinematics), so the
optimum lies between the two: how much a real controller's approach leaves on the table.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import minimize

from csm_console.controller.arrays import FloatArray
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    forward_kinematics,
    forward_kinematics_batch,
    inverse_kinematics,
    inverse_kinematics_batch,
)
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.math.prediction import advance_joints

__all__ = ["bang_bang_reach", "best_open_loop_rms", "closest_reachable_mm", "scored_rms_bound"]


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


def _open_loop_angles(
    commands: FloatArray,
    times: FloatArray,
    theta0: FloatArray,
    dead_s: float,
    tau_s: float,
    limits: DriveLimits,
) -> FloatArray:
    """Joint angles at ``times`` (shape (m,), s) from rest at ``theta0`` when the command
    of cycle k (``commands[k]``, shape (m, 3), rad/s) acts from times[k] + dead_s: the
    Smith predictor's :func:`csm_console.controller.math.prediction.advance_joints`, sample to
    sample, each step given only the commands that act in it."""
    acts = times + dead_s
    schedule = list(zip(acts, commands, strict=True))
    th, om = np.asarray(theta0, dtype=np.float64), np.zeros(3)
    out = np.empty((len(times), 3))
    out[0] = th
    for k in range(1, len(times)):
        lo = max(0, bisect.bisect_right(acts, times[k - 1] + 1e-12) - 1)
        hi = bisect.bisect_left(acts, times[k])
        th, om = advance_joints(
            th,
            om,
            times[k - 1],
            times[k],
            schedule[lo:hi],
            tau_s,
            limits.max_joint_speed,
            limits.max_joint_accel,
        )
        out[k] = th
    return out


def best_open_loop_rms(
    times_s: ArrayLike,
    targets_mm: ArrayLike,
    start_mm: ArrayLike,
    limits: DriveLimits,
    geom: DeltaGeometry,
    dead_s: float,
    tau_s: float,
    *,
    scored_from: int,
    max_iter: int = 300,
) -> float:
    """The best RMS error, mm, over the cycles ``scored_from`` on, that per-cycle joint
    commands (within the speed limit, held a cycle, acting ``dead_s`` after their cycle)
    reach through the servo model of time constant ``tau_s`` (s) and the acceleration
    limit, starting at rest at ``start_mm`` (shape (3,), mm), against the target at
    ``targets_mm`` (shape (m, 3), mm) at ``times_s`` (shape (m,), s, the cycles) — known
    in advance. Starts: the target's joint speeds (a direct chase) and rest; the better
    local optimum is returned, so the true optimum is at most this."""
    t = np.asarray(times_s, dtype=np.float64)
    P = np.asarray(targets_mm, dtype=np.float64).reshape(len(t), 3)
    theta0 = inverse_kinematics(np.asarray(start_mm, dtype=np.float64), geom)
    v = limits.max_joint_speed
    scored = slice(scored_from, len(t))

    def cost(x: FloatArray) -> float:
        theta = _open_loop_angles(x.reshape(len(t), 3), t, theta0, dead_s, tau_s, limits)
        try:
            d = forward_kinematics_batch(theta[scored], geom) - P[scored]
        except ValueError:  # outside the model's assembly
            return 1e12
        return float(np.mean(np.sum(d * d, axis=1)))

    starts = [np.zeros((len(t), 3))]
    try:
        goal = inverse_kinematics_batch(P, geom)
    except ValueError:  # a target out of the model's reach somewhere: start at rest only
        pass
    else:
        chase = np.clip(np.gradient(goal, t, axis=0), -v, v)
        span = max(float(t[scored_from] - t[0]), 1e-9)
        chase[:scored_from] = np.clip((goal[scored_from] - theta0) / span, -v, v)
        starts.insert(0, chase)
    best = math.inf
    for start in starts:
        result = minimize(
            cost,
            start.ravel(),
            method="L-BFGS-B",
            bounds=[(-v, v)] * start.size,
            options={"maxiter": max_iter, "maxfun": 10**6},
        )
        best = min(best, float(result.fun))
    return math.sqrt(max(best, 0.0))
