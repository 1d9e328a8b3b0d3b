"""The hand's tremor in a target's track (docs/math.md §5): the oscillator the target
filter models it with, and its frequency and amplitude found in the track itself.

Pure functions on plain arrays;
:class:`csm_console.controller.math.target_filter.TargetVelocityFilter` calls them.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import expm

from csm_console.controller.arrays import FloatArray

__all__ = [
    "TREMOR_EVERY",
    "TREMOR_PEAK_RATIO",
    "TREMOR_WINDOW",
    "follow_tremor",
    "tremor_amplitude",
    "tremor_frequency",
    "tremor_model",
]


def tremor_model(
    hz: float, zeta: float, amplitude_px: float, dt: float
) -> tuple[FloatArray, FloatArray]:
    """F and Q (each 2 × 2) of the tremor oscillator c̈ = −ω²c − 2ζωċ + w over dt (s):
    ω = 2π·hz, w white with spectral density q = amplitude_px²/2 · 4ζω³ (px²/s³), which
    gives c a steady-state variance of amplitude_px²/2 (px²). Exact discretisation
    (Van Loan): F = e^{A·dt}, Q = ∫₀^dt e^{A·s} G e^{Aᵀ·s} ds."""
    w = 2.0 * math.pi * hz
    A = np.array([[0.0, 1.0], [-w * w, -2.0 * zeta * w]])
    G = np.diag([0.0, 0.5 * amplitude_px**2 * 4.0 * zeta * w**3])
    M = np.zeros((4, 4))
    M[:2, :2], M[:2, 2:], M[2:, 2:] = -A, G, A.T
    E = expm(M * dt)
    F = E[2:, 2:].T
    Q = F @ E[:2, 2:]
    return F, 0.5 * (Q + Q.T)


def tremor_amplitude(t: ArrayLike, z: ArrayLike, hz: float) -> float:
    """The RMS over the coordinates of a track's oscillation amplitude at ``hz``, px.

    The first differences (which leave a hand's smooth motion near a constant) are
    fitted by c_j + a_j cos ωτ + b_j sin ωτ at the differences' mid-times τ, least
    squares (eq. T1); a sinusoid of amplitude A differenced over Δt has amplitude
    2A·sin(ωΔt/2) (T2), Δt the mean frame interval.

    Args:
        t: frame times, shape (m,), s, increasing, m ≥ 8.
        z: positions, shape (m, n), px.
        hz: the oscillation's frequency, Hz, > 0.
    """
    tt = np.asarray(t, dtype=np.float64)
    zz = np.asarray(z, dtype=np.float64).reshape(len(tt), -1)
    if len(tt) < 8 or not hz > 0:
        raise ValueError(f"tremor_amplitude needs ≥ 8 frames and hz > 0; got {len(tt)}, {hz}")
    w = 2.0 * math.pi * hz
    mid = 0.5 * (tt[1:] + tt[:-1])
    basis = np.column_stack([np.ones_like(mid), np.cos(w * mid), np.sin(w * mid)])
    coef, *_ = np.linalg.lstsq(basis, np.diff(zz, axis=0), rcond=None)  # (T1)
    diff_amplitude = np.hypot(coef[1], coef[2])  # (n,)
    dt = float(np.mean(np.diff(tt)))
    gain = 2.0 * abs(math.sin(0.5 * w * dt))  # (T2)
    return float(np.sqrt(np.mean(diff_amplitude**2)) / max(gain, 1e-9))


# the tremor's frequency: a peak this many times the band's median power is clear
TREMOR_PEAK_RATIO = 15.0
TREMOR_WINDOW = 64  # frames of history it is estimated from (3 s at 20.8 Hz)
TREMOR_EVERY = 8  # … re-estimated every this many frames


def tremor_frequency(
    t: ArrayLike, z: ArrayLike, band_hz: tuple[float, float], step_hz: float = 0.1
) -> tuple[float, float]:
    """The strongest oscillation of a track within ``band_hz``: (frequency, Hz; its
    power over the band's median power, summed over the coordinates).

    The track's first differences (which leave the hand's smooth motion near zero
    frequency) are Fourier-transformed at each trial frequency on their own time stamps,
    and whitened back to the position's spectrum by |1 − e^{−iωΔt}|² (Δt the mean frame
    interval). Frequencies above 0.45 of the frame rate are not looked at.

    Args:
        t: frame times, shape (m,), s, increasing, m ≥ 16.
        z: positions, shape (m, n), px.
        band_hz: (low, high), Hz.
    Returns:
        (nan, 0.0) when the track is too short or the band lies above the frame rate's
        reach; a ratio of 0 when the power peaks at an edge of the band (the leakage of
        slower motion, or of faster, rather than an oscillation within it).
    """
    tt = np.asarray(t, dtype=np.float64)
    zz = np.asarray(z, dtype=np.float64).reshape(len(tt), -1)
    if len(tt) < 16:
        return math.nan, 0.0
    dt = float(np.mean(np.diff(tt)))
    hi = min(band_hz[1], 0.45 / dt)
    freqs = np.arange(band_hz[0], hi + 1e-9, step_hz)
    if len(freqs) < 3:
        return math.nan, 0.0
    dz = np.diff(zz, axis=0)  # (m − 1, n)
    dz = dz - dz.mean(axis=0)
    mid = 0.5 * (tt[1:] + tt[:-1])
    w = 2.0 * math.pi * freqs
    basis = np.exp(-1j * np.outer(w, mid))  # (nf, m − 1)
    power = np.sum(np.abs(basis @ dz) ** 2, axis=1) / np.abs(1.0 - np.exp(-1j * w * dt)) ** 2
    k = int(np.argmax(power))
    if k in (0, len(freqs) - 1):  # rising into an edge: leakage of slower motion, no peak
        return float(freqs[k]), 0.0
    return float(freqs[k]), float(power[k] / max(float(np.median(power)), 1e-300))


def follow_tremor(
    t: ArrayLike,
    z: ArrayLike,
    band_hz: tuple[float, float],
    hz: float,
    amplitude_px: float,
    found: bool,
    size_px: float | None = None,
) -> tuple[float, float] | None:
    """Where a filter's tremor oscillator should move: the tremor of a track's recent
    frames, when a clear peak (:data:`TREMOR_PEAK_RATIO`) stands out in ``band_hz``
    (:func:`tremor_frequency`) and it is a new one — no tremor was ``found`` yet, it is
    more than 0.05 Hz from the oscillator's, or its size is more than 1.25 times off.

    Args:
        t: frame times, shape (m,), s, increasing.
        z: positions, shape (m, n), px.
        band_hz: (low, high), Hz.
        hz, amplitude_px: the oscillator's frequency (Hz) and amplitude (px) now.
        found: the oscillator models a tremor found before.
        size_px: the amplitude to model a found tremor with, px; None: the track's own
            (:func:`tremor_amplitude` at the peak's frequency).
    Returns:
        (frequency, Hz; amplitude, px), or None: leave the oscillator as it is.
    """
    peak_hz, ratio = tremor_frequency(t, z, band_hz)
    if ratio < TREMOR_PEAK_RATIO:
        return None
    amplitude = tremor_amplitude(t, z, peak_hz) if size_px is None else size_px
    moved = abs(peak_hz - hz) > 0.05 or not found
    if moved or abs(math.log(amplitude / amplitude_px)) > math.log(1.25):
        return peak_hz, amplitude
    return None
