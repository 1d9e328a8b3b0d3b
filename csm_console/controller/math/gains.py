"""Gains of the camera-space loop from its identified model (docs/loop-identification.md).

The law commands a Cartesian velocity, so around a converged pose each camera-space
coordinate is an integrator behind the servo: with proportional-integral gains
C(s) = k (1 + ω_i / s), ω_i = k / n_i (n_i = 10), the open loop is

    L(s) = k (1 + ω_i / s) · e^{−sD} / (s (1 + sτ))

with τ the servo lag and D the loop's dead time: the frame's age at the encoder latch,
the command's delay and half a period for the zero-order hold (D shrinks to half a
period when the latency is predicted away). The rule picks
the largest k whose phase margin is ``phase_margin_deg``:

    π − (π/2 + ω_c D + atan(ω_c τ) + atan(ω_i / ω_c)) = φ_m,  |L(jω_c)| = 1.

The feed-forward lead is the time from the frame to the command's effect plus τ, and the
planner's limits are the identified ones with a margin, within the drives' rated ones
(an acceleration limit the pre-plan never reached is the rated one:
:meth:`csm_console.controller.math.identification.LoopModel.accel_limit`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from csm_console.controller.math.identification import LoopModel
from csm_console.controller.math.validation import require_numbers

__all__ = [
    "INTEGRAL_RATIO",
    "PLANNER_ACCEL_MARGIN",
    "PLANNER_JERK_FACTOR",
    "LoopGains",
    "derive_gains",
    "integral_gain",
    "phase_margin",
]

# n_i = k / ω_i: the integral's corner a decade below crossover (at 4 it cost too much
# phase and let image noise wander the hold)
INTEGRAL_RATIO = 10.0
# the planner's share of the identified acceleration, and its jerk limit in units of
# a/(τ + T/2): the acceleration built up in half a servo lag and a quarter period, since
# the servo's lag rounds the command's corners again (docs/loop-identification.md §4;
# measured: with 1, the slow drives' 120 mm/s cells were 15–30 % worse)
PLANNER_ACCEL_MARGIN = 0.9
PLANNER_JERK_FACTOR = 2.0


@dataclass(frozen=True)
class LoopGains:
    """What the controller derives from the loop model.

    Attributes:
        k: proportional gain of K = k·I, 1/s.
        k_i: integral gain, 1/s² (0 without integral action).
        dead_time_s: the D the rule used, s.
        horizon_s: from the frame's instant to the command's effect, s (what the
            latency compensation predicts across).
        lead_s: feed-forward lead: ``horizon_s`` + τ, s.
        max_speed: planner's joint-speed limit, rad/s; max_accel: its acceleration
            limit, rad/s²; max_jerk: its jerk limit, rad/s³.
        phase_margin_deg: the margin the gains were chosen for.
    """

    k: float
    k_i: float
    dead_time_s: float
    horizon_s: float
    lead_s: float
    max_speed: float
    max_accel: float
    max_jerk: float
    phase_margin_deg: float

    def __post_init__(self) -> None:
        require_numbers(
            self,
            positive=("k", "max_speed", "max_accel", "max_jerk", "phase_margin_deg"),
            non_negative=("k_i", "dead_time_s", "lead_s"),
        )


def integral_gain(k: float, integral_ratio: float = INTEGRAL_RATIO) -> float:
    """k_i = k ω_i = k² / n_i, 1/s², for a proportional gain k (1/s)."""
    return k * k / integral_ratio


def phase_margin(k: float, k_i: float, dead_time_s: float, tau_s: float) -> tuple[float, float]:
    """Phase margin (rad) and crossover ω_c (rad/s) of L(s) above."""

    def gain(w: float) -> float:
        return k * math.hypot(1.0, k_i / (k * w)) / (w * math.hypot(1.0, w * tau_s))

    lo, hi = 1e-3, 1e4
    for _ in range(100):  # |L| falls monotonically with ω
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if gain(mid) > 1.0 else (lo, mid)
    w = math.sqrt(lo * hi)
    lag = math.pi / 2 + w * dead_time_s + math.atan(w * tau_s) + math.atan(k_i / (k * w))
    return math.pi - lag, w


def derive_gains(
    loop: LoopModel,
    period_s: float,
    *,
    phase_margin_deg: float = 55.0,
    integral_ratio: float = INTEGRAL_RATIO,
    integral: bool = True,
    predicted: bool = True,
    speed_margin: float = 1.0,
    accel_margin: float = PLANNER_ACCEL_MARGIN,
    jerk_factor: float = PLANNER_JERK_FACTOR,
    rated_speed: float = math.inf,
    rated_accel: float = math.inf,
) -> LoopGains:
    """The gains for ``loop`` (see the module's docstring for the rule).

    Args:
        loop: the identified (or assumed) loop.
        period_s: control period, s.
        phase_margin_deg: φ_m.
        integral_ratio: n_i = k / ω_i (the integral's corner a factor below crossover).
        integral: with integral action (k_i = k² / n_i) or without (k_i = 0).
        predicted: the latency is predicted away (Smith predictor): D = T/2. The
            identified delay's uncertainty is not added to D: it costs ω_c·σ of phase
            (≈ 1° at σ ≈ 2 ms, ω_c ≈ 10 rad/s), which the margin covers, whereas two σ
            of dead time lowered k by 6 % against a loop that was assumed exactly.
        speed_margin, accel_margin: fractions of the identified limits the planner uses.
        jerk_factor: the planner's jerk limit over a/(τ + T/2), the jerk at which the
            acceleration a builds up in a servo lag and half a period.
        rated_speed, rated_accel: the drives' rated limits (rad/s, rad/s²), which the law
            and the console's safety filter hold every command to: the planner's limits
            never exceed them, whatever the identification saw.
    """
    if not (0 < phase_margin_deg < 90 and integral_ratio > 1 and period_s > 0):
        raise ValueError("derive_gains: phase margin in (0, 90)°, integral ratio > 1")
    horizon = loop.delay_s + loop.frame_age_s
    if predicted:
        dead = 0.5 * period_s
    else:
        dead = max(0.0, horizon) + 0.5 * period_s
    target = math.radians(phase_margin_deg)
    tau = loop.tau_s

    def margin(k: float) -> float:
        k_i = integral_gain(k, integral_ratio) if integral else 0.0
        return phase_margin(k, k_i, dead, tau)[0]

    lo, hi = 0.05, 200.0
    for _ in range(80):  # the margin falls as k grows
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if margin(mid) > target else (lo, mid)
    k = lo
    max_accel = min(accel_margin * loop.accel_limit(rated_accel), rated_accel)
    return LoopGains(
        k=k,
        k_i=integral_gain(k, integral_ratio) if integral else 0.0,
        dead_time_s=dead,
        horizon_s=horizon,
        lead_s=max(0.0, horizon) + tau,
        max_speed=min(speed_margin * loop.max_speed, rated_speed),
        max_accel=max_accel,
        max_jerk=jerk_factor * max_accel / (tau + 0.5 * period_s),
        phase_margin_deg=phase_margin_deg,
    )
