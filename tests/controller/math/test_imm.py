"""The still mode beside the motion model (csm_console.controller.math.imm, eqs. I1–I5):
the IMM's pure functions, and the target filter meeting a dead stop with and without it.
Run with ``-s`` for the measured overshoot."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from csm_console.controller.control.controller_config import improved_config
from csm_console.controller.math import imm
from csm_console.controller.math.imm import (
    combine,
    consistency,
    log_likelihood,
    mix,
    mode_probabilities,
    switch_matrix,
)
from csm_console.controller.math.target_filter import TargetFilterConfig, TargetVelocityFilter

FRAMES = Path(__file__).parent / "data" / "hand_circle_frames.json"
PERIOD = 0.048
NOISE_PX = 0.01  # the identified ring noise of the default rig, about


def test_the_switch_matrix_is_a_poisson_process_s_per_frame() -> None:
    pi = switch_matrix(1.0, PERIOD)
    np.testing.assert_allclose(pi.sum(axis=1), 1.0)
    assert pi[0, 1] == pytest.approx(1.0 - math.exp(-PERIOD))
    np.testing.assert_allclose(switch_matrix(2.0, 0.0), np.eye(2))


def test_mixing_equal_states_changes_nothing_and_spreads_unequal_ones() -> None:
    rng = np.random.default_rng(0)
    X = rng.normal(size=(5, 4))
    A = rng.normal(size=(4, 5, 5))
    P = A @ A.transpose(0, 2, 1)
    mu = np.array([0.7, 0.3])
    pi = switch_matrix(1.0, PERIOD)
    for j in (0, 1):
        x, p, c = mix(mu, pi, [X, X.copy()], [P, P.copy()], j)
        np.testing.assert_allclose(c, pi.T @ mu)
        np.testing.assert_allclose(x, X)
        np.testing.assert_allclose(p, P)
    # unequal states: each mixture lies between them, its covariance grows by the spread
    Y = X + 1.0
    x0, p0, _ = mix(mu, pi, [X, Y], [P, P], 0)
    assert np.all((x0 > X) & (x0 < Y))
    assert np.all(np.linalg.eigvalsh(p0 - P) >= -1e-12)
    x, p = combine(np.array([0.5, 0.5]), [X, Y], [P, P])
    np.testing.assert_allclose(x, X + 0.5)
    np.testing.assert_allclose(p - P, 0.25 * np.ones((4, 5, 5)))


def test_mode_probabilities_survive_likelihoods_that_would_overflow() -> None:
    nu = np.full(4, 5.0)  # five pixels off, against 0.01 px of noise
    far = log_likelihood(nu, np.full(4, NOISE_PX**2))
    near = log_likelihood(np.full(4, 0.01), np.full(4, NOISE_PX**2))
    assert far < -1e5  # exp() of it is 0 in floating point
    mu = mode_probabilities(np.array([0.5, 0.5]), np.array([far, near]))
    assert mu[1] == pytest.approx(1.0, abs=2e-6) and mu[0] >= 1e-6
    assert mu.sum() == pytest.approx(1.0)
    even = mode_probabilities(np.array([0.9, 0.1]), np.array([near, near]))
    np.testing.assert_allclose(even, [0.9, 0.1], atol=1e-5)


def _filter(stop_model: bool) -> TargetVelocityFilter:
    cfg: TargetFilterConfig = replace(improved_config().target_filter, stop_model=stop_model)
    f = TargetVelocityFilter(4, cfg)
    f.set_measurement_noise(NOISE_PX)
    return f


def _dead_stop(stop_model: bool, seed: int) -> tuple[float, float, float]:
    """A target at 100 px/s along every coordinate for 3 s that stops dead: the most
    negative velocity estimate after the stop as a share of the speed, the time until
    the estimate stays below 5 % of it, s, and the still mode's probability 0.5 s in."""
    rng = np.random.default_rng(seed)
    f = _filter(stop_model)
    speed, t_stop = 100.0, 3.0
    worst, settled, still_late = 0.0, math.inf, math.nan
    for k in range(int(4.5 / PERIOD)):
        t = k * PERIOD
        z = np.full(4, speed * min(t, t_stop)) + rng.normal(0.0, NOISE_PX, 4)
        est = f.update(z, t)
        assert est is not None
        if t > t_stop:
            v = float(np.mean(est.velocity)) / speed
            worst = min(worst, v)
            if abs(v) > 0.05:
                settled = math.inf
            elif math.isinf(settled):
                settled = t - t_stop
            if abs(t - t_stop - 0.5) < PERIOD / 2:
                still_late = f.still_probability
    return worst, settled, still_late


def test_a_dead_stop_is_met_without_the_velocity_swinging_through_zero() -> None:
    for seed in range(3):
        ca_worst, ca_settled, _ = _dead_stop(False, seed)
        imm_worst, imm_settled, still = _dead_stop(True, seed)
        print(
            f"\nseed {seed}: velocity after a dead stop, most negative / settled within 5 % "
            f"— motion model alone {ca_worst:+.2f} of the speed / {ca_settled:.2f} s; "
            f"with the still mode {imm_worst:+.2f} / {imm_settled:.2f} s "
            f"(its probability 0.5 s after the stop: {still:.3f})"
        )
        assert ca_worst < -0.3  # the third-order model rings through zero
        assert imm_worst > -0.1 and imm_settled < ca_settled
        assert still > 0.8  # a motion model at rest explains a still target nearly as well


def test_a_moving_target_is_left_to_the_motion_model_and_a_still_one_to_the_still() -> None:
    rng = np.random.default_rng(1)
    moving, still = _filter(True), _filter(True)
    for k in range(60):
        t = k * PERIOD
        moving.update(np.full(4, 80.0 * t) + rng.normal(0.0, NOISE_PX, 4), t)
        est = still.update(np.full(4, 200.0) + rng.normal(0.0, NOISE_PX, 4), t)
    assert moving.still_probability < 1e-3
    assert still.still_probability > 0.8
    assert est is not None and np.max(np.abs(est.velocity)) < 0.5
    plain = _filter(False)
    assert plain.still_probability == 0.0


def _replay(kappa_on: bool, monkeypatch: pytest.MonkeyPatch) -> tuple[float, float]:
    """The recorded frames through improved's filter: the still mode's largest
    probability while the hand moves (before 6.9 s) and its least once it has stopped
    (after 7.4 s)."""
    doc = json.loads(FRAMES.read_text())
    if not kappa_on:
        monkeypatch.setattr(imm, "consistency", lambda kappa, nu, S: 1.0)
    f = TargetVelocityFilter(4, improved_config().target_filter)
    f.set_measurement_noise(doc["noise_px"])
    moving, stopped = 0.0, 1.0
    for z, t in doc["frames"]:
        f.update(np.asarray(z), t)
        if 0.5 < t < 6.9:
            moving = max(moving, f.still_probability)
        elif t > 7.4:
            stopped = min(stopped, f.still_probability)
    return moving, stopped


def test_an_inconsistent_motion_model_does_not_hand_a_moving_hand_to_the_still_mode(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A hand's circle recorded from a trial (its ring's coordinates in both cameras):
    from its tremor's discovery on, the motion model's innovations ran eleven of its σ,
    and a frame in which "it stands still" was less wrong handed the moving hand to the
    still mode (e⁶⁷ in one frame) every few frames; the feed-forward went to zero and the
    arm shook at the drives' limit (7.9 mm RMS on the smoothness matrix's default cell).
    Measured against κS the still mode stays out while the hand moves and takes over
    once it has stopped."""
    moving, stopped = _replay(True, monkeypatch)
    print(
        f"\nthe still mode while the hand moves, at most {moving:.3g}; once stopped, "
        f"at least {stopped:.3f}"
    )
    assert moving < 0.2 and stopped > 0.8
    moving_raw, _ = _replay(False, monkeypatch)
    print(f"the same likelihoods against S alone: at most {moving_raw:.3g} while it moves")
    assert moving_raw > 0.9  # what κ is there for


def test_consistency_is_a_running_mean_of_the_nis_per_coordinate_at_least_one() -> None:
    S = np.full(4, 0.01)
    assert consistency(1.0, np.full(4, 0.05), S) == 1.0  # within its σ: 1
    k = 1.0
    for _ in range(200):
        k = consistency(k, np.full(4, 1.0), S)  # ten σ per coordinate: NIS 100
    assert k == pytest.approx(100.0, rel=1e-3)
    # against κS a ten-σ frame of the motion model loses to a seven-σ one of the still
    # mode by a little, not by e⁶⁷
    move, still = np.full(4, 10.0 * 0.1), np.full(4, 7.0 * 0.1)
    gap = log_likelihood(still, S) - log_likelihood(move, S)
    assert gap == pytest.approx(0.5 * 4 * (100 - 49))
    assert log_likelihood(still, S, 60.0) - log_likelihood(move, S, 60.0) == pytest.approx(gap / 60)
