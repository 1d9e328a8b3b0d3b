"""Joint motion predicted from the commands already sent (the Smith predictor's model).

Each joint follows its command through the identified servo model of
:mod:`csm_console.controller.math.identification`, ω̇ = clip((c − ω)/τ, ±a), solved in closed form
for a command c held from t_a (s = sign(c − ω_a)):

    while |c − ω| > a·τ, for t_lin = (|c − ω_a| − a·τ)/a:                    (P1)
        ω(t) = ω_a + s·a·(t − t_a),   θ(t) = θ_a + ω_a (t − t_a) + ½ s·a (t − t_a)²
    then, from (θ₁, ω₁) at t₁ = t_a + t_lin (ω₁ = c − s·a·τ):                (P2)
        ω(t) = c + (ω₁ − c) e^{−(t − t₁)/τ}
        θ(t) = θ₁ + c (t − t₁) + (ω₁ − c) τ (1 − e^{−(t − t₁)/τ}).

(:func:`servo_step_batch` solves the same equations for many candidate models at once,
for :func:`csm_console.controller.math.identification.simulate_joints`; the simulator's drives
(:mod:`csm_console.controller.sim.robot`) follow :func:`servo_step` substep by substep; the tests
check all of them against a fine Euler integration.)
Without the acceleration limit (a = ∞) it is the plain first-order lag: on a weak drive
the lag alone would predict the joints reaching a new command sooner than they do, and
the servo would correct an error that is not there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from csm_console.controller.arrays import FloatArray

__all__ = ["Schedule", "advance_joints", "command_at", "servo_step", "servo_step_batch"]

# (time the command acts, s; joint speeds, shape (3,), rad/s), in time order
Schedule = Sequence[tuple[float, FloatArray]]


def command_at(schedule: Schedule, t: float) -> FloatArray:
    """The command acting at time t (s): the last one that acts at or before t; zero
    before the first. Shape (3,), rad/s."""
    active = np.zeros(3)
    for t_eff, cmd in schedule:
        if t_eff > t + 1e-12:
            break
        active = cmd
    return active


def advance_joints(
    theta: FloatArray,
    omega: FloatArray,
    t0: float,
    t1: float,
    schedule: Schedule,
    tau_s: float,
    max_speed: float,
    max_accel: float = math.inf,
) -> tuple[FloatArray, FloatArray]:
    """Joint angles and speeds at t1 from (θ, ω) at t0 under ``schedule``.

    Args:
        theta, omega: shape (3,), rad and rad/s, at t0 (s).
        t1: s, ≥ t0.
        schedule: the commands (see :data:`Schedule`), each clipped to ``max_speed``.
        tau_s: servo lag, s.
        max_accel: the drives' acceleration limit, rad/s² (inf: none).
    Returns:
        (θ(t1), ω(t1)), each shape (3,).
    """
    if t1 < t0 - 1e-12:
        raise ValueError(f"advance_joints goes forward only: {t0} → {t1}")
    th = [float(v) for v in theta]
    om = [float(v) for v in omega]
    # the command acting at t0, then each later one in turn (plain floats: three joints
    # and a handful of segments, where numpy's per-call cost would dominate)
    active = [0.0, 0.0, 0.0]
    later: list[tuple[float, FloatArray]] = []
    for t_eff, cmd in schedule:
        if t_eff <= t0 + 1e-12:
            active = [float(v) for v in cmd]
        elif t_eff < t1:
            later.append((t_eff, cmd))
    ta = t0
    for tb, nxt in [*later, (t1, None)]:
        for i in range(3):
            c = min(max(active[i], -max_speed), max_speed)
            th[i], om[i] = servo_step(th[i], om[i], c, tb - ta, tau_s, max_accel)
        if nxt is not None:
            active = [float(v) for v in nxt]
        ta = tb
    return np.array(th), np.array(om)


def servo_step(
    th: float, om: float, c: float, dt: float, tau: float, a: float
) -> tuple[float, float]:
    """One joint's (θ, rad; ω, rad/s) after dt (s) of the command c (rad/s, within the
    speed limit) held, through the lag τ (s) and the acceleration limit a (rad/s²;
    inf: none): eqs (P1), (P2)."""
    t_lin = 0.0
    if math.isfinite(a):
        gap = c - om
        t_lin = min(max((abs(gap) - a * tau) / a, 0.0), dt)
        step = math.copysign(a * t_lin, gap)
        th += (om + 0.5 * step) * t_lin  # (P1)
        om += step
    rest = dt - t_lin
    decay = math.exp(-rest / tau)
    th += c * rest + (om - c) * tau * (1.0 - decay)  # (P2)
    om = c + (om - c) * decay
    return th, om


def servo_step_batch(
    th: FloatArray, om: FloatArray, c: FloatArray, dt: FloatArray, tau: FloatArray, a: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """:func:`servo_step` for many joints or candidate models at once: every argument an
    array of one shape (a may hold inf: no limit); eqs (P1), (P2)."""
    finite = np.isfinite(a)
    a_ = np.where(finite, a, 1.0)
    gap = c - om
    t_lin = np.where(finite, np.clip((np.abs(gap) - a_ * tau) / a_, 0.0, dt), 0.0)
    step = np.sign(gap) * a_ * t_lin
    th = th + (om + 0.5 * step) * t_lin  # (P1)
    om = om + step
    rest = dt - t_lin
    decay = np.exp(-rest / tau)
    th = th + c * rest + (om - c) * tau * (1.0 - decay)  # (P2)
    om = c + (om - c) * decay
    return th, om
