"""The statistical tests a target filter runs on its own track (docs/math.md §5): is the
target moving at all (:func:`motion_weight`), are the filter's innovations as large as
its covariance says (:func:`nis_test`) and are they white (:func:`lag_test`).

Pure functions on plain arrays;
:class:`csm_console.controller.math.target_filter.TargetVelocityFilter` calls them and keeps their
windows (the consistency test's in :class:`csm_console.controller.math.consistency.BandAdapter`).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import fdtrc
from scipy.stats import chi2

__all__ = [
    "LAG_Z",
    "NIS_FAST",
    "NIS_QUANTILES",
    "NIS_RANGE",
    "NIS_STEP",
    "NIS_WINDOW",
    "STILL_MIN_FRAMES",
    "STILL_QUANTILES",
    "STILL_WINDOW",
    "TREMOR_NIS_RANGE",
    "lag_test",
    "motion_weight",
    "nis_test",
]


STILL_WINDOW = 16  # frames the motion test looks at (0.77 s at 20.8 Hz)
STILL_MIN_FRAMES = 8  # … and the fewest it decides on
STILL_QUANTILES = (0.95, 0.999)  # the test's statistic: still below the first, moving above


@lru_cache(maxsize=8)
def _chi2_quantiles(dof: int) -> tuple[float, float]:
    lo, hi = STILL_QUANTILES
    return float(chi2.ppf(lo, dof)), float(chi2.ppf(hi, dof))


def motion_weight(t: ArrayLike, z: ArrayLike) -> float:
    """The evidence that a track moves: 0 when its frames are what a still target's
    noise gives, 1 when they show motion, a smooth step between.

    Each coordinate is fitted by a quadratic in time, z_j ≈ a_j + b_j·τ + c_j·τ²
    (τ = t − t̄, least squares; the quadratic also sees a reversal within the window),
    and its motion terms β_j = (b_j, c_j) are tested against zero with the fit's own
    residual variance s_j² = Σ r² / (m − 3), whatever the noise's level (eq. M1):

        F_j = β_jᵀ (XᵀX) β_j / (2 s_j²)  ~  F(2, m − 3) for a still target,

    X = [τ, τ²] centred. The coordinates' p-values p_j are combined by Fisher's method,
    D = −2 Σ ln p_j ~ χ² with 2n degrees of freedom (eq. M2), and the weight rises from
    0 at that χ²'s 95 % quantile to 1 at its 99.9 % quantile (smoothstep, eq. M3).

    Args:
        t: frame times, shape (m,), s, increasing, m ≥ 4.
        z: the measured positions, shape (m, n), px.
    Returns:
        The weight in [0, 1].
    Raises:
        ValueError: fewer than 4 frames, or times that do not increase.
    """
    tt = np.asarray(t, dtype=np.float64)
    zz = np.asarray(z, dtype=np.float64).reshape(len(tt), -1)
    m, n = zz.shape
    if m < 4 or not (tt[1:] > tt[:-1]).all():
        raise ValueError(f"motion_weight needs ≥ 4 frames at increasing times; got {m}")
    X = np.empty((m, 2))
    X[:, 0] = tt - tt.sum() / m
    X[:, 1] = X[:, 0] * X[:, 0]
    X[:, 1] -= X[:, 1].sum() / m  # the intercept is fitted apart: centred regressors
    zc = zz - zz.sum(axis=0) / m
    XtZ = X.T @ zc  # (2, n)
    (sxx, sxy), (_, syy) = (X.T @ X).tolist()
    det = sxx * syy - sxy * sxy  # > 0: m ≥ 4 distinct times
    beta = np.array([syy * XtZ[0] - sxy * XtZ[1], sxx * XtZ[1] - sxy * XtZ[0]]) / det
    explained = (beta * XtZ).sum(axis=0)  # β_jᵀ (XᵀX) β_j
    s2 = np.maximum(np.sum(zc * zc, axis=0) - explained, 1e-24) / (m - 3)
    f_stat = explained / (2.0 * s2)  # (M1)
    p = np.maximum(fdtrc(2, m - 3, f_stat), 1e-300)
    d = float(-2.0 * np.sum(np.log(p)))  # (M2)
    lo, hi = _chi2_quantiles(2 * n)
    u = min(1.0, max(0.0, (d - lo) / (hi - lo)))
    return u * u * (3.0 - 2.0 * u)  # (M3)


NIS_WINDOW = 16  # fully measured frames per consistency test (0.77 s at 20.8 Hz)
NIS_FAST = 4  # … and per test for innovations too large only (a turn, a start)
NIS_QUANTILES = (0.005, 0.995)  # the band a consistent filter's mean NIS stays in
NIS_STEP = 4.0  # the process noise's factor per inconsistent window
NIS_RANGE = (1e-4, 1e2)  # … and its bounds, as multiples of the configured process noise
# … and the tremor band's (its damping's), as multiples of the configured one: two steps
# narrower at most, since a hand's tremor drifts in phase and an oscillator much narrower
# than the tremor would hand its drift to the smooth motion
TREMOR_NIS_RANGE = (NIS_STEP**-2, 1.0)


@lru_cache(maxsize=64)
def _nis_band(count: int) -> tuple[float, float]:
    lo, hi = NIS_QUANTILES
    return float(chi2.ppf(lo, count)) / count, float(chi2.ppf(hi, count)) / count


def nis_test(nis_sum: float, count: int) -> int:
    """The consistency test of a Kalman filter's innovations: -1 when they are smaller
    than its covariance says, +1 when larger, 0 when consistent.

    For a consistent filter each normalised innovation squared ν²/S (ν = z − Hx⁻,
    S = HP⁻Hᵀ + r, per coordinate and frame) is χ²(1), so their sum over ``count``
    of them is χ²(count) (eq. N1); the test compares the mean with that distribution's
    :data:`NIS_QUANTILES` (eq. N2).

    Args:
        nis_sum: Σ ν²/S over the window.
        count: how many terms, ≥ 1.
    """
    if count < 1:
        raise ValueError(f"nis_test needs at least one innovation; got {count}")
    lo, hi = _nis_band(count)  # (N1)
    mean = nis_sum / count
    return 1 if mean > hi else -1 if mean < lo else 0  # (N2)


LAG_Z = 2.576  # the whiteness test's one-sided 0.5 % point of N(0, 1)


def lag_test(lag_sum: float, count: int) -> bool:
    """The whiteness test of a Kalman filter's normalised innovations ν̃ = ν/√S: True
    when successive ones are positively correlated beyond chance — the filter lags.

    For a consistent filter the ν̃ are white N(0, 1), so Σ ν̃_k ν̃_{k−1} over ``count``
    pairs has mean 0 and variance ``count`` (eq. N3); the test is that sum over
    √count against :data:`LAG_Z` (N4). A filter whose band is too narrow for the
    motion leaves innovations of one sign for several frames (a hand's corner), which
    the NIS test misses when a tremor's variance is in S.

    Args:
        lag_sum: Σ ν̃_k ν̃_{k−1}.
        count: how many pairs (0: no evidence, False).
    """
    if count < 1:
        return False
    return lag_sum / math.sqrt(count) > LAG_Z  # (N3, N4)
