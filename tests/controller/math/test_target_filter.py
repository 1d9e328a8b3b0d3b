"""Kalman target-velocity estimation in camera space (Appendix A)."""

import math

import numpy as np
import pytest

from csm_console.controller.math.target_filter import (
    STILL_MIN_FRAMES,
    TargetFilterConfig,
    TargetVelocityFilter,
    motion_weight,
)

V_TRUE = np.array([75.0, -20.0, 72.0, -18.0])  # px/s: a 70 mm/s conveyor in the two cameras
S0 = np.array([250.0, 260.0, 380.0, 255.0])


def track(filt, n, rng, noise=0.2, period=0.048, jitter=0.003, t0=0.0):
    t, est = t0, None
    for _ in range(n):
        t += period + rng.uniform(-jitter, jitter)
        est = filt.update(S0 + V_TRUE * t + rng.normal(0.0, noise, 4), t)
    return t, est


@pytest.mark.parametrize("seed", range(5))
def test_velocity_of_a_constant_speed_track_within_2_percent_after_20_frames(seed):
    filt = TargetVelocityFilter(4)
    _, est = track(filt, 20, np.random.default_rng(seed))
    rel = np.linalg.norm(est.velocity - V_TRUE) / np.linalg.norm(V_TRUE)
    print(f"seed {seed}: relative velocity error {rel:.4f}")
    assert rel < 0.02


def test_constant_acceleration_model_tracks_an_accelerating_target():
    accel = np.array([40.0, 0.0, 38.0, 0.0])
    rng = np.random.default_rng(1)
    cv = TargetVelocityFilter(4)
    ca = TargetVelocityFilter(4, TargetFilterConfig(model="ca", process_noise=100.0))
    t = 0.0
    for _ in range(40):
        t += 0.048
        z = S0 + V_TRUE * t + 0.5 * accel * t * t + rng.normal(0, 0.2, 4)
        e_cv, e_ca = cv.update(z, t), ca.update(z, t)
    v_true = V_TRUE + accel * t
    assert np.linalg.norm(e_ca.velocity - v_true) < 0.5 * np.linalg.norm(e_cv.velocity - v_true)


def test_missing_measurements_are_predicted_and_coast():
    rng = np.random.default_rng(2)
    filt = TargetVelocityFilter(4)
    t, est = track(filt, 30, rng)
    coast = filt.update(None, t + 0.048)
    assert coast.coasting_s == pytest.approx(0.048)
    assert coast.frames == est.frames
    np.testing.assert_allclose(coast.position, est.position + est.velocity * 0.048, atol=1e-9)
    assert np.all(coast.position_std > est.position_std)


def test_measured_dt_is_used_for_irregular_frames():
    """Frames at irregular times (dropped frames) still give the right velocity."""
    rng = np.random.default_rng(3)
    filt = TargetVelocityFilter(4)
    t = 0.0
    for k in range(40):
        t += 0.048 * (1 + (k % 3))
        est = filt.update(S0 + V_TRUE * t + rng.normal(0, 0.2, 4), t)
    assert np.linalg.norm(est.velocity - V_TRUE) / np.linalg.norm(V_TRUE) < 0.02


def test_extrapolation_does_not_change_the_filter():
    rng = np.random.default_rng(4)
    filt = TargetVelocityFilter(4)
    t, est = track(filt, 10, rng)
    ahead = filt.estimate(t + 0.1)
    np.testing.assert_allclose(ahead.position, est.position + 0.1 * est.velocity)
    np.testing.assert_array_equal(filt.estimate().position, est.position)


def test_reset_and_long_gaps_reinitialise():
    rng = np.random.default_rng(5)
    filt = TargetVelocityFilter(4)
    t, _ = track(filt, 10, rng)
    est = filt.update(S0, t + 5.0)  # longer than max_gap_s
    assert est.frames == 1
    np.testing.assert_array_equal(est.velocity, 0.0)
    filt.reset()
    assert not filt.initialized
    assert filt.update(None, t + 6.0) is None


def test_bad_input_is_refused():
    filt = TargetVelocityFilter(4)
    with pytest.raises(ValueError, match="NaN or Inf"):
        filt.update(np.array([1.0, np.nan, 2.0, 3.0]), 0.0)
    with pytest.raises(ValueError, match="shape"):
        filt.update(np.zeros(3), 0.0)
    filt.update(S0, 1.0)
    with pytest.raises(ValueError, match="time must increase"):
        filt.update(S0, 1.0)
    with pytest.raises(ValueError, match="finite"):
        filt.update(S0, float("nan"))
    with pytest.raises(ValueError):
        TargetFilterConfig(model="ukf")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        TargetFilterConfig(measurement_noise_px=-0.1)


@pytest.mark.parametrize("model", ["cv", "ca"])
def test_partial_updates_match_filterpy_kalman_filters_one_per_coordinate(model):
    """A camera that loses the target (its two coordinates unmeasured) leaves the others
    fusing: the same states and variances as four filterpy ``KalmanFilter`` objects, each
    updated only on its own measured frames."""
    from filterpy.common import Q_discrete_white_noise
    from filterpy.kalman import KalmanFilter

    cfg = TargetFilterConfig(model=model, process_noise=300.0)
    d = cfg.dim_x
    filt = TargetVelocityFilter(4, cfg)
    refs = []
    for _ in range(4):
        kf = KalmanFilter(dim_x=d, dim_z=1)
        kf.H = np.eye(1, d)
        kf.R = np.array([[cfg.measurement_noise_px**2]])
        refs.append(kf)
    rng = np.random.default_rng(5)
    t = 0.0
    for k in range(60):
        t += 0.048 + rng.uniform(-0.003, 0.003)
        z = S0 + V_TRUE * t + rng.normal(0.0, 0.2, 4)
        seen = np.array([True, True, k % 7 not in (3, 4, 5), k % 7 not in (3, 4, 5)])
        est = filt.update(z, t, seen)
        for i, kf in enumerate(refs):
            if k == 0:
                kf.x = np.zeros((d, 1))
                kf.x[0, 0] = z[i]
                stds = [cfg.measurement_noise_px, cfg.initial_velocity_std]
                kf.P = np.diag(np.square(stds + [cfg.initial_acceleration_std])[:d])
                kf.t = t
                continue
            dt = round(t - kf.t, 6)  # the filter keys its model on Δt to the µs
            kf.F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])[:d, :d]
            kf.Q = Q_discrete_white_noise(d, dt=dt, var=cfg.process_noise)
            kf.predict()
            if seen[i]:
                kf.update(np.array([[z[i]]]))
            kf.t = t
        np.testing.assert_allclose(est.position, [kf.x[0, 0] for kf in refs], atol=1e-9)
        np.testing.assert_allclose(est.velocity, [kf.x[1, 0] for kf in refs], atol=1e-7)
        np.testing.assert_allclose(
            est.position_std, [np.sqrt(kf.P[0, 0]) for kf in refs], rtol=1e-9
        )


def test_one_camera_losing_the_target_leaves_the_other_measured():
    rng = np.random.default_rng(6)
    filt = TargetVelocityFilter(4)
    t, _ = track(filt, 30, rng)
    for _ in range(5):
        t += 0.048
        z = S0 + V_TRUE * t
        est = filt.update(np.r_[z[:2], np.nan, np.nan], t, np.array([True, True, False, False]))
    assert est.coasting_s == pytest.approx(5 * 0.048)  # the stalest coordinate's age
    np.testing.assert_allclose(est.position[:2], z[:2], atol=0.1)  # measured: on the track
    assert np.all(est.position_std[2:] > 1.5 * est.position_std[:2])  # predicted: growing
    with pytest.raises(ValueError, match="booleans"):
        filt.update(z, t + 0.048, [1, 1, 0, 0])
    # the filters start only on a frame that measures every coordinate
    fresh = TargetVelocityFilter(4)
    assert fresh.update(np.r_[S0[:2], 0.0, 0.0], 0.0, np.array([True, True, False, False])) is None


def test_tremor_model_discretisation_has_the_stated_steady_state_variance():
    """Iterating P = FPF' + Q over 48 ms steps settles on c's variance ½A² (A = 1.5 px)."""
    from csm_console.controller.math.target_filter import tremor_model

    F, Q = tremor_model(6.0, 0.05, 1.5, 0.048)
    P = np.zeros((2, 2))
    for _ in range(5000):
        P = F @ P @ F.T + Q
    assert P[0, 0] == pytest.approx(0.5 * 1.5**2, rel=1e-3)
    # and F is the oscillator's exact flow: one period of an undamped one is the identity
    F0, _ = tremor_model(6.0, 1e-9, 1.0, 1.0 / 6.0)
    np.testing.assert_allclose(F0, np.eye(2), atol=1e-6)


def test_tremor_model_separates_the_hand_from_its_tremor():
    """A track at 75 px/s with a 1 px, 6 Hz tremor: with the tremor modelled, the estimate
    stays on the smooth track (the tremor goes into ``tremor``); without, the estimate
    chases the tremor."""
    rng = np.random.default_rng(7)
    cfg = TargetFilterConfig(model="ca", process_noise=3e5)
    plain = TargetVelocityFilter(1, cfg)
    modelled = TargetVelocityFilter(
        1, TargetFilterConfig(model="ca", process_noise=3e5, tremor_hz=6.0)
    )
    t, err_plain, err_model, tremor_err = 0.0, [], [], []
    for k in range(200):
        t += 0.048 + rng.uniform(-0.002, 0.002)
        smooth = 100.0 + 75.0 * t
        tremor = math.sin(2 * math.pi * 6.0 * t + 0.3)
        z = np.array([smooth + tremor + rng.normal(0.0, 0.2)])
        a, b = plain.update(z, t), modelled.update(z, t)
        if k >= 100:  # settled
            err_plain.append(a.position[0] - smooth)
            err_model.append(b.position[0] - smooth)
            tremor_err.append(b.tremor[0] - tremor)
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    print(f"smooth-track error: plain {rms(err_plain):.3f} px, modelled {rms(err_model):.3f} px")
    assert rms(err_model) < 0.3 < 0.6 < rms(err_plain)
    assert rms(tremor_err) < 0.3
    assert np.all(plain.estimate().tremor == 0.0)
    with pytest.raises(ValueError, match="tremor_damping"):
        TargetFilterConfig(tremor_hz=6.0, tremor_damping=1.5)
    with pytest.raises(ValueError):
        TargetFilterConfig(tremor_hz=-1.0)


@pytest.mark.parametrize("hz", [3.5, 4.5, 8.0, 9.0])
def test_tremor_frequency_found_in_the_band(hz):
    """A circling hand (60 px, 5 s a turn) with a 1 px tremor, 64 frames at ~20.8 Hz: the
    peak is at the tremor's frequency and clear; without a tremor there is no clear one."""
    from csm_console.controller.math.target_filter import TREMOR_PEAK_RATIO, tremor_frequency

    rng = np.random.default_rng(int(10 * hz))
    t = np.cumsum(0.048 + rng.uniform(-0.002, 0.002, 64))
    turn = 2 * np.pi * t / 5.0
    smooth = np.stack(
        [60 * np.cos(turn), 60 * np.sin(turn), 50 * np.cos(turn), 40 * np.sin(turn)], 1
    )
    tremor = np.sin(2 * np.pi * hz * t)[:, None] * np.array([0.8, -0.5, 0.9, 0.3])
    noise = rng.normal(0.0, 0.2, smooth.shape)
    found, ratio = tremor_frequency(t, smooth + tremor + noise, (3.0, 10.0))
    assert found == pytest.approx(hz, abs=0.15)
    assert ratio > 2 * TREMOR_PEAK_RATIO
    _, ratio = tremor_frequency(t, smooth + noise, (3.0, 10.0))
    assert ratio < TREMOR_PEAK_RATIO
    assert tremor_frequency(t[:10], smooth[:10], (3.0, 10.0)) == (
        pytest.approx(np.nan, nan_ok=True),
        0.0,
    )


def test_the_filter_moves_its_oscillator_to_the_tremor():
    """Started at 6 Hz, a filter watching the band finds a 4.5 Hz tremor within ~3 s and
    then keeps the smooth track; one that does not watch keeps chasing it; on a belt's
    track (no tremor) the watching filter finds none and keeps its oscillator quiet."""
    rng = np.random.default_rng(8)
    base = dict(model="ca", process_noise=3e5, tremor_hz=6.0)
    fixed = TargetVelocityFilter(2, TargetFilterConfig(**base))
    watching = TargetVelocityFilter(2, TargetFilterConfig(**base, tremor_band_hz=(3.0, 10.0)))
    t, err_fixed, err_watching = 0.0, [], []
    for k in range(250):
        t += 0.048 + rng.uniform(-0.002, 0.002)
        smooth = np.array([100.0 + 75.0 * t, 200.0 - 30.0 * t])
        z = smooth + np.sin(2 * np.pi * 4.5 * t) * np.array([1.0, 0.6]) + rng.normal(0, 0.2, 2)
        a, b = fixed.update(z, t), watching.update(z, t)
        if k >= 120:
            err_fixed.append(a.position - smooth)
            err_watching.append(b.position - smooth)
    assert watching.tremor_hz == pytest.approx(4.5, abs=0.15)
    assert fixed.tremor_hz == 6.0
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    print(
        f"smooth-track error: fixed at 6 Hz {rms(err_fixed):.3f} px, "
        f"watching {rms(err_watching):.3f} px"
    )
    assert rms(err_watching) < 0.5 * rms(err_fixed)
    assert watching.tremor_px == 1.0  # found: the configured amplitude
    watching.reset()
    assert watching.tremor_hz == 6.0 and watching.tremor_px == 0.01
    # a belt does not tremble: no peak, and the oscillator stays at a hundredth
    belt = TargetVelocityFilter(2, TargetFilterConfig(**base, tremor_band_hz=(3.0, 10.0)))
    t = 0.0
    for _ in range(200):
        t += 0.048 + rng.uniform(-0.002, 0.002)
        ripple = 0.05 * 75.0 / (2 * np.pi * 1.5) * np.sin(2 * np.pi * 1.5 * t)
        belt.update(np.array([100.0 + 75.0 * t + ripple, 200.0]) + rng.normal(0, 0.2, 2), t)
    assert belt.tremor_px == 0.01 and belt.tremor_hz == 6.0
    with pytest.raises(ValueError, match="tremor_band_hz"):
        TargetFilterConfig(tremor_hz=6.0, tremor_band_hz=(8.0, 3.0))


def _belt_acceleration_lag_deg(filt, rng, frames=300):
    """Run a 75 px/s belt with a ±5 % speed ripple at 1.5 Hz through ``filt``; the phase
    lag of its acceleration estimate behind the ripple's, degrees (least squares over the
    last 200 frames)."""
    w, t, rows, acc = 2 * np.pi * 1.5, 0.0, [], []
    amp = 0.05 * 75.0 / w
    for k in range(frames):
        t += 0.048 + rng.uniform(-0.002, 0.002)
        z = np.array([100.0 + 75.0 * t + amp * np.sin(w * t), 200.0]) + rng.normal(0, 0.2, 2)
        est = filt.update(z, t)
        if k >= frames - 200:
            rows.append([np.sin(w * t), np.cos(w * t)])
            acc.append(est.acceleration[0])
    (s_, c_), *_ = np.linalg.lstsq(np.array(rows), np.array(acc), rcond=None)
    # a·sin(wt + φ) = a·cos φ·sin(wt) + a·sin φ·cos(wt); the true acceleration is
    # −amp·w²·sin(wt), so the estimate's phase is that of (−s_, −c_); a lag is φ < 0
    return -float(np.degrees(np.angle(complex(-s_, -c_))))


def test_a_target_moving_without_tremor_gets_the_wider_band():
    """The moving process noise: on a belt (moving, no tremor) the filter runs with it,
    and its acceleration lags the belt's ripple less; on a still target and on a hand once
    its tremor is found it runs with the process noise; None keeps it throughout."""
    base = dict(model="ca", process_noise=3e5, tremor_hz=6.0, tremor_band_hz=(3.0, 10.0))
    narrow = TargetVelocityFilter(2, TargetFilterConfig(**base, motion_test=True))
    wide = TargetVelocityFilter(
        2, TargetFilterConfig(**base, motion_test=True, moving_process_noise=1e6)
    )
    lag_narrow = _belt_acceleration_lag_deg(narrow, np.random.default_rng(4))
    lag_wide = _belt_acceleration_lag_deg(wide, np.random.default_rng(4))
    print(f"acceleration lag at 1.5 Hz: {lag_narrow:.1f}° narrow, {lag_wide:.1f}° wide")
    assert narrow.process_noise == 3e5 and wide.process_noise == pytest.approx(1e6)
    assert 0.0 < lag_wide < lag_narrow - 2.0  # 25° → 22°: the band grows as q^(1/6)
    # a still target: the motion test's weight falls to 0, and with it the band
    rng = np.random.default_rng(5)
    still = TargetVelocityFilter(
        2, TargetFilterConfig(**base, motion_test=True, moving_process_noise=1e6)
    )
    for k in range(40):
        still.update(np.array([100.0, 200.0]) + rng.normal(0, 0.2, 2), 0.048 * (k + 1))
    assert still.estimate().moving < 0.05
    assert still.process_noise < 3e5 + 0.05 * (1e6 - 3e5)
    # a hand: once the tremor is found, the band narrows to the process noise
    hand = TargetVelocityFilter(
        2, TargetFilterConfig(**base, motion_test=True, moving_process_noise=1e6)
    )
    t = 0.0
    for _ in range(120):
        t += 0.048 + rng.uniform(-0.002, 0.002)
        z = np.array([100.0 + 75.0 * t, 200.0]) + np.sin(2 * np.pi * 4.5 * t) * 1.0
        hand.update(z + rng.normal(0, 0.2, 2), t)
    assert hand.tremor_px == 1.0 and hand.process_noise == 3e5
    with pytest.raises(ValueError, match="moving_process_noise"):
        TargetFilterConfig(moving_process_noise=-1.0)


def test_the_constant_jerk_model_follows_a_jerk_and_lags_the_belt_less():
    """model "cj": a cubic track is followed without a lag in its acceleration (a CA filter
    lags it), and on the belt's 1.5 Hz ripple its acceleration lags less than the CA's at
    the same noise."""
    rng = np.random.default_rng(2)
    cj = TargetVelocityFilter(1, TargetFilterConfig(model="cj", process_noise=1e8))
    ca = TargetVelocityFilter(1, TargetFilterConfig(model="ca", process_noise=1e6))
    t, err_cj, err_ca = 0.0, [], []
    for k in range(120):
        t += 0.048 + rng.uniform(-0.002, 0.002)
        z = np.array([100.0 + 20.0 * t + 200.0 * t**3 + rng.normal(0.0, 0.2)])
        a, b = cj.update(z, t), ca.update(z, t)
        if k >= 60:
            err_cj.append(a.acceleration[0] - 1200.0 * t)
            err_ca.append(b.acceleration[0] - 1200.0 * t)
    print(f"cubic track, acceleration bias: cj {np.mean(err_cj):.1f}, ca {np.mean(err_ca):.1f}")
    assert abs(np.mean(err_cj)) < 0.2 * abs(np.mean(err_ca))
    base = dict(tremor_hz=6.0, tremor_band_hz=(3.0, 10.0), motion_test=True)
    lag_ca = _belt_acceleration_lag_deg(
        TargetVelocityFilter(2, TargetFilterConfig(model="ca", process_noise=1e6, **base)),
        np.random.default_rng(4),
    )
    lag_cj = _belt_acceleration_lag_deg(
        TargetVelocityFilter(2, TargetFilterConfig(model="cj", process_noise=1e8, **base)),
        np.random.default_rng(4),
    )
    print(f"belt, acceleration lag at 1.5 Hz: cj {lag_cj:.1f}°, ca {lag_ca:.1f}°")
    assert lag_cj < 0.5 * lag_ca
    assert TargetFilterConfig(model="cj").dim_x == 4
    with pytest.raises(ValueError, match="'cv', 'ca' or 'cj'"):
        TargetFilterConfig(model="cs")
    with pytest.raises(ValueError, match="initial_jerk_std"):
        TargetFilterConfig(model="cj", initial_jerk_std=0.0)


# --- the motion test --------------------------------------------------------------------


@pytest.mark.parametrize("noise", [0.01, 0.3])
def test_motion_weight_of_a_still_target_is_zero_whatever_its_noise(noise):
    rng = np.random.default_rng(7)
    t = 0.048 * np.arange(16) + rng.uniform(-0.003, 0.003, 16)
    weights = [motion_weight(t, S0 + rng.normal(0.0, noise, (16, 4))) for _ in range(400)]
    print(
        f"noise {noise} px: mean weight {np.mean(weights):.3f}, > 0.5 in "
        f"{np.mean(np.array(weights) > 0.5):.3f}"
    )
    assert np.mean(weights) < 0.03  # the test's 95 % quantile: ≤ 5 % of windows above it
    assert np.mean(np.array(weights) > 0.5) < 0.02


def test_motion_weight_sees_slow_motion_and_a_reversal_in_its_window():
    rng = np.random.default_rng(3)
    t = 0.048 * np.arange(16)
    slow = S0 + np.outer(t, [3.0, 0.0, 3.0, 0.0]) + rng.normal(0.0, 0.05, (16, 4))
    assert motion_weight(t, slow) == 1.0  # 3 px/s (~3 mm/s) against 0.05 px of noise
    # a zig-zag's corner in the middle of the window: no net slope, but motion
    tc = t - t.mean()
    corner = S0 + np.outer(np.abs(tc), [40.0, 0.0, 40.0, 0.0]) + rng.normal(0.0, 0.2, (16, 4))
    line_slope = np.polyfit(tc, corner[:, 0], 1)[0]
    assert abs(line_slope) < 1.0  # a line fit would call it still
    assert motion_weight(t, corner) == 1.0


def test_motion_weight_is_the_quadratic_fits_f_test_combined_by_fisher():
    """The closed-form 2 × 2 solve against a plain least-squares fit of a + bτ + cτ²."""
    from scipy.special import fdtrc
    from scipy.stats import chi2

    rng = np.random.default_rng(11)
    checked = 0
    for speed in np.linspace(0.0, 1.2, 40):
        t = 0.048 * np.arange(16) + rng.uniform(-0.003, 0.003, 16)
        z = S0 + np.outer(t, speed * np.array([1.0, 0.3, 0.9, -0.2]))
        z = z + rng.normal(0.0, 0.2, z.shape)
        tau = t - t.mean()
        A = np.column_stack([np.ones(16), tau, tau * tau])
        _, res, _, _ = np.linalg.lstsq(A, z, rcond=None)
        total = np.sum((z - z.mean(axis=0)) ** 2, axis=0)
        f_stat = (total - res) / 2.0 / (res / 13.0)  # (M1)
        d = -2.0 * np.sum(np.log(fdtrc(2, 13, f_stat)))  # (M2)
        lo, hi = chi2.ppf([0.95, 0.999], 8)
        u = min(1.0, max(0.0, (d - lo) / (hi - lo)))
        expected = u * u * (3.0 - 2.0 * u)  # (M3)
        assert motion_weight(t, z) == pytest.approx(expected, abs=1e-9)
        checked += 0.0 < expected < 1.0
    assert checked >= 3  # the ramp between still and moving was crossed, not only its ends


def test_motion_weight_refuses_short_or_unordered_windows():
    with pytest.raises(ValueError, match="4 frames"):
        motion_weight([0.0, 0.1, 0.2], np.zeros((3, 4)))
    with pytest.raises(ValueError, match="increasing"):
        motion_weight([0.0, 0.2, 0.1, 0.3], np.zeros((4, 4)))


def test_the_filter_reports_a_still_target_still_and_a_start_within_three_frames():
    rng = np.random.default_rng(5)
    config = TargetFilterConfig(model="ca", process_noise=3e5, motion_test=True)
    filt = TargetVelocityFilter(4, config)
    t, est = 0.0, None
    for i in range(30):
        t += 0.048
        est = filt.update(S0 + rng.normal(0.0, 0.05, 4), t)
        if i < STILL_MIN_FRAMES - 1:
            assert est.moving == 1.0  # too few frames to tell: the filter's velocity stands
    assert est.moving < 0.5
    # the responsive filter's velocity at a still target: noise the gate keeps out
    print(f"still: |velocity| {np.abs(est.velocity).max():.2f} px/s, moving {est.moving:.2f}")
    start = t
    for _ in range(3):  # the target starts at 70 mm/s
        t += 0.048
        est = filt.update(S0 + V_TRUE * (t - start) + rng.normal(0.0, 0.05, 4), t)
    assert est.moving == 1.0
    filt.reset()
    assert filt.update(S0, 0.0).moving == 1.0
