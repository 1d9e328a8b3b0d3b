"""The command's smoothness figure, the identified noise and the filter's consistency test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from csm_console.controller.math.noise import identify_noise, pooled_noise
from csm_console.controller.math.target_filter import (
    NIS_FAST,
    NIS_WINDOW,
    TREMOR_NIS_RANGE,
    TargetFilterConfig,
    TargetVelocityFilter,
    nis_test,
)
from csm_console.controller.study.trials import smoothness_arrays, smoothness_window


def test_smoothness_counts_the_change_of_the_command_over_the_scored_half():
    t = np.arange(100) * 0.048
    q = np.zeros((100, 3))
    q[60::2, 0] = 0.5  # a chatter of ±0.5 rad/s on joint 0 in the second half
    m = smoothness_arrays("conveyor", t, q, max_joint_accel=30.0)
    # 49 changes of 0.5 on one joint of three, over the 49 steps of the scored window
    dq = np.abs(np.diff(q[50:], axis=0))
    assert m["dq_mean_rad_s"] == pytest.approx(dq.mean())
    assert m["dq_max_rad_s"] == pytest.approx(0.5)
    assert m["qddot_rms_rad_s2"] == pytest.approx(math.sqrt(np.mean((dq / 0.048) ** 2)))
    # 0.5 rad/s in 48 ms is 10.4 rad/s²: clipped by a 10 rad/s² drive, not by a 30 one
    assert m["clipped_cycles"] == 0
    clipped = smoothness_arrays("conveyor", t, q, max_joint_accel=10.0)
    assert clipped["clipped_cycles"] == np.count_nonzero(dq[:, 0] > 0)
    assert clipped["clipped_share"] == pytest.approx(clipped["clipped_cycles"] / 49)
    assert math.isnan(m["stop_step_rad_s"])


def test_a_chatter_in_the_first_half_of_a_conveyor_trial_is_not_scored():
    t = np.arange(100) * 0.048
    q = np.zeros((100, 3))
    q[:40:2] = 1.0
    m = smoothness_arrays("conveyor", t, q, max_joint_accel=30.0)
    assert m["dq_mean_rad_s"] == 0.0 and m["clipped_cycles"] == 0
    # … but the whole trial's figure from 0.5 s on sees it
    assert m["dq_p99_start_rad_s"] == pytest.approx(1.0)
    assert smoothness_arrays("conveyor", t, np.zeros((100, 3)), 30.0)["dq_p99_start_rad_s"] == 0


def test_a_freehand_window_includes_the_stop_and_reports_its_step():
    t = np.arange(100) * 0.048
    q = np.full((100, 3), 0.3)
    q[80:] = 0.0  # the hand stops at t = 80 cycles: one step of 0.3
    m = smoothness_arrays("freehand", t, q, max_joint_accel=30.0, moving_s=t[80] - 1e-9)
    assert smoothness_window("freehand", t, t[80] - 1e-9) == slice(40, 100)
    assert m["stop_step_rad_s"] == pytest.approx(0.3)
    assert m["dq_max_rad_s"] == pytest.approx(0.3)


def test_a_static_window_starts_after_the_approach():
    t = np.arange(50) * 0.048
    window = smoothness_window("static", t)
    assert t[window.start] >= 0.5 and t[window.start - 1] < 0.5


def test_nis_test_says_which_way_the_filter_is_wrong():
    rng = np.random.default_rng(1)
    count = 64
    consistent = float(np.sum(rng.standard_normal(count) ** 2))
    assert nis_test(consistent, count) == 0
    assert nis_test(5.0 * count, count) == 1
    assert nis_test(0.1 * count, count) == -1
    with pytest.raises(ValueError):
        nis_test(1.0, 0)


def _track(filt: TargetVelocityFilter, z: np.ndarray, dt: float = 0.048) -> None:
    for k, zk in enumerate(z):
        filt.update(zk, 0.1 + k * dt)


def test_the_consistency_test_narrows_on_a_smooth_track_and_widens_on_a_turn():
    rng = np.random.default_rng(0)
    cfg = TargetFilterConfig(model="ca", measurement_noise_px=0.05, process_noise=1e4, adapt=True)
    n = 8 * NIS_WINDOW
    t = np.arange(n) * 0.048
    straight = np.stack([100 + 50 * t] * 2, axis=1) + 0.05 * rng.standard_normal((n, 2))
    filt = TargetVelocityFilter(2, cfg)
    _track(filt, straight)
    assert filt.process_noise < cfg.process_noise  # innovations far below the band
    narrowed = filt.process_noise
    # then the target turns hard: within a few fast windows the band widens
    turn = straight[-1] + np.stack([300 * np.sin(6 * t[:16]), 300 * (1 - np.cos(6 * t[:16]))], 1)
    for k, zk in enumerate(turn):
        filt.update(zk, 0.1 + (n + k) * 0.048)
    assert filt.process_noise > narrowed
    # without the switch, nothing moves
    still = TargetVelocityFilter(2, TargetFilterConfig(model="ca", process_noise=1e4))
    _track(still, straight)
    assert still.process_noise == 1e4
    assert NIS_FAST < NIS_WINDOW


def test_a_coherent_tremor_narrows_its_own_band_and_a_turn_is_followed():
    """A hand on a straight line with a steady 4.5 Hz tremor, measured at 0.01 px, then
    a rounded corner: the oscillator's default band makes the innovations far smaller
    than S. The small NIS narrows the tremor's band (to its bound) with the smooth band,
    so the tremor's oscillator cannot take the corner for itself: the smooth estimate
    follows the turn within 1.5 px (2.5 px when the smooth band narrows alone)."""
    rng = np.random.default_rng(2)
    cfg = TargetFilterConfig(
        model="ca",
        measurement_noise_px=0.01,
        process_noise=1e4,
        tremor_hz=6.0,
        tremor_band_hz=(3.0, 10.0),
        motion_test=True,
        adapt=True,
    )
    n, dt = 12 * NIS_WINDOW, 0.048
    t = np.arange(2 * n) * dt
    # 50 px/s in y, reversed over ~0.3 s (a Gaussian of 0.1 s) at frame n
    kernel = np.exp(-0.5 * (np.arange(-20, 21) * dt / 0.1) ** 2)
    vy = np.convolve(np.pad(np.where(t < t[n], 50.0, -50.0), 20, mode="edge"), kernel, "valid")
    hand = np.stack([100 + 20 * t, 200 + np.cumsum(vy / kernel.sum()) * dt], axis=1)
    z = hand + np.sin(2 * np.pi * 4.5 * t)[:, None] * [0.6, 0.4]
    z += 0.01 * rng.standard_normal(z.shape)
    filt = TargetVelocityFilter(2, cfg)
    error = []
    for k, zk in enumerate(z):
        error.append(np.abs(filt.update(zk, 0.1 + k * dt).position - hand[k]).max())
        if k == n - 1:
            assert filt.tremor_found
            assert filt.tremor_damping == pytest.approx(cfg.tremor_damping * TREMOR_NIS_RANGE[0])
    assert max(error[n : n + 30]) < 1.5
    # a new tremor (6.5 Hz): the search moves the oscillator, whose band starts again
    # as configured
    for k in range(4 * NIS_WINDOW):
        tk = t[-1] + (k + 1) * dt
        zk = hand[-1] + [20 * (k + 1) * dt, -50 * (k + 1) * dt]
        filt.update(zk + np.sin(2 * np.pi * 6.5 * tk) * np.array([0.6, 0.4]), 0.1 + tk)
        if abs(filt.tremor_hz - 6.5) < 0.2:
            break
    assert filt.tremor_hz == pytest.approx(6.5, abs=0.2)
    assert filt.tremor_damping == cfg.tremor_damping
    filt.reset()
    assert filt.tremor_damping == cfg.tremor_damping


def test_large_innovations_before_the_tremor_search_has_run_widen_nothing():
    """Until the tremor search has the frames it needs, innovations too large only may
    be a tremor it has not yet found: the smooth band stays; innovations that keep
    their sign (a turn, the whiteness test) still widen it."""
    cfg = TargetFilterConfig(
        model="ca",
        measurement_noise_px=0.05,
        process_noise=10.0,
        tremor_hz=6.0,
        tremor_band_hz=(3.0, 10.0),
        adapt=True,
    )
    rng = np.random.default_rng(4)
    n = 24  # fewer than the search needs (TREMOR_WINDOW // 2)
    t = np.arange(n) * 0.048
    line = np.stack([100 + 50 * t] * 2, axis=1)
    # an 8 Hz tremor of 2 px, far above the 0.05 px noise
    shaking = line + 2.0 * np.sin(2 * np.pi * 8.0 * t)[:, None] + 0.05 * rng.standard_normal((n, 2))
    filt = TargetVelocityFilter(2, cfg)
    _track(filt, shaking)
    assert not filt.tremor_found and filt.process_noise == pytest.approx(cfg.process_noise)
    # the same innovations with no tremor search: widened
    no_search = TargetVelocityFilter(2, TargetFilterConfig(**{**cfg.__dict__, "tremor_hz": 0.0}))
    _track(no_search, shaking)
    assert no_search.process_noise > cfg.process_noise
    # a turn before the search has run: the innovations keep their sign and widen it
    turn = line + np.stack([np.zeros(n), np.where(t > t[4], 400 * (t - t[4]) ** 2, 0.0)], 1)
    turning = TargetVelocityFilter(2, cfg)
    _track(turning, turn + 0.05 * rng.standard_normal((n, 2)))
    assert turning.process_noise > cfg.process_noise


def test_an_identified_noise_scales_the_process_noise_with_it():
    """q/r stays as configured (the filter's gains depend on it alone): a ring
    identified 20 times quieter than configured does not make the band 400 times
    wider."""
    cfg = TargetFilterConfig(model="ca", measurement_noise_px=0.2, process_noise=1e4)
    filt = TargetVelocityFilter(2, cfg)
    filt.set_measurement_noise([0.01, 0.01])
    assert filt.process_noise == pytest.approx(1e4 * (0.01 / 0.2) ** 2)
    # the same track, measured with noise in proportion: the same gains, so errors in
    # proportion once the priors are forgotten
    rng = np.random.default_rng(5)
    t = np.arange(60) * 0.048
    track = np.stack([100 + 40 * t] * 2, axis=1)
    unit = rng.standard_normal(track.shape)
    loud = TargetVelocityFilter(2, cfg)
    velocities = []
    for f, sigma in ((loud, 0.2), (filt, 0.01)):
        out = [f.update(track[k] + sigma * unit[k], 0.1 + t[k]).velocity for k in range(60)]
        velocities.append((np.array(out) - 40) / sigma)
    # the errors scale with the noise: 20 times smaller measured 20 times better
    assert np.abs(velocities[1][-20:]).mean() == pytest.approx(
        np.abs(velocities[0][-20:]).mean(), rel=0.2
    )


def test_identified_measurement_noise_is_used_and_bad_values_change_nothing():
    filt = TargetVelocityFilter(4, TargetFilterConfig(measurement_noise_px=0.2))
    filt.set_measurement_noise([0.01, 0.01, 0.02, 0.02])
    assert filt.measurement_noise_px == pytest.approx([0.01, 0.01, 0.02, 0.02])
    for bad in ([0.01, 0.0, 0.02, 0.02], [math.nan] * 4, [0.1, 0.1]):
        with pytest.raises(ValueError):
            filt.set_measurement_noise(bad)
    assert filt.measurement_noise_px == pytest.approx([0.01, 0.01, 0.02, 0.02])


def test_pooled_noise_recovers_a_known_sigma_robustly():
    rng = np.random.default_rng(3)
    poses, frames, sigma = 15, 6, 0.02
    centres = rng.uniform(100, 500, (poses, 1, 2))
    uv = centres + sigma * rng.standard_normal((poses, frames, 2))
    uv[2] += rng.uniform(-3, 3, (frames, 2))  # a pose where the other marker crossed
    uv[4, 1:] = np.nan  # a pose seen once: unusable
    est, per_pose = pooled_noise(uv)
    assert est == pytest.approx(sigma, rel=0.25)
    assert math.isnan(per_pose[4])
    with pytest.raises(ValueError):
        pooled_noise(np.zeros((3, 4)))


def test_identify_noise_fits_the_size_law_and_leaves_an_unseen_ring_out():
    rng = np.random.default_rng(4)
    cams, poses, frames = 2, 30, 30
    area = rng.uniform(20, 80, (cams, poses, 1)) * np.ones((1, 1, frames))
    sigma = 0.3 / np.sqrt(area[..., :1])  # σ ∝ area^-0.5
    disc = 300 + sigma[..., None] * rng.standard_normal((cams, poses, frames, 2))
    ring = np.full_like(disc, np.nan)
    ring[0] = 200 + 0.03 * rng.standard_normal((poses, frames, 2))
    model = identify_noise(disc, area, ring, np.where(np.isfinite(ring[..., 0]), 250.0, np.nan))
    assert model is not None
    assert model.disc[0].size_exponent == pytest.approx(-0.5, abs=0.15)
    assert model.ring[0] is not None and model.ring[0].sigma_px == pytest.approx(0.03, rel=0.25)
    assert model.ring[1] is None and model.ring_sigma_px() is None
    again = type(model).from_dict(model.to_dict())
    assert again == model
