"""The target filter's consistency test and band adaptation (docs/math.md §5): the sums of
its innovations over the test's windows, and the factors by which the verdicts have moved
the smooth motion's process noise and the tremor oscillator's damping (its band).

The tests themselves are :func:`csm_console.controller.math.track_tests.nis_test` (are the
innovations as large as the covariance says) and
:func:`csm_console.controller.math.track_tests.lag_test` (are they white);
:class:`csm_console.controller.math.target_filter.TargetVelocityFilter` keeps one
:class:`BandAdapter`, feeds it each measured frame's innovations and applies its factors.
"""

from __future__ import annotations

import math

import numpy as np

from csm_console.controller.arrays import BoolArray, FloatArray
from csm_console.controller.math.track_tests import (
    NIS_FAST,
    NIS_RANGE,
    NIS_STEP,
    NIS_WINDOW,
    TREMOR_NIS_RANGE,
    lag_test,
    nis_test,
)

__all__ = ["BandAdapter"]


class BandAdapter:
    """The consistency test of n coordinates' filters: its windows and the bands it moved.

    Attributes:
        q_scale: the smooth motion's process noise, as a multiple of the configured one
            (within :data:`NIS_RANGE`).
        zeta_scale: the tremor oscillator's damping ratio, as a multiple of the
            configured one (within :data:`TREMOR_NIS_RANGE`).
    """

    def __init__(self, n_coords: int) -> None:
        self.q_scale = 1.0  # the consistency test's multiple of the smooth motion's q
        self.zeta_scale = 1.0  # … and of the tremor's damping (its band)
        # Σ ν²/S and its count over the current long and fast windows, and the fully
        # measured frames in each
        self._nis = np.zeros(2)
        self._nis_fast = np.zeros(2)
        self._nis_frames = 0
        # the whiteness test: each coordinate's last normalised innovation (NaN: none
        # yet), and Σ ν̃_k ν̃_{k−1} with its count over the long window
        self._last_nu = np.full(n_coords, math.nan)
        self._lag = np.zeros(2)

    def reset(self) -> None:
        """The configured bands again, and new windows (the filter was reset; the
        coordinates' last innovations are kept)."""
        self.q_scale = 1.0
        self.zeta_scale = 1.0
        self.restart()

    def restart(self) -> None:
        """New windows (a band moved, or the model changed)."""
        self._nis, self._nis_fast, self._nis_frames = np.zeros(2), np.zeros(2), 0
        self._lag = np.zeros(2)

    def add(self, nu: FloatArray, S: FloatArray, mask: BoolArray) -> None:
        """One frame's innovations.

        Args:
            nu: the measured coordinates' innovations ν = z − Hx⁻, shape (m,), px.
            S: their variances HP⁻Hᵀ + r, shape (m,), px².
            mask: which coordinates were measured, shape (n,), bool (m of them); the
                others' last innovation is forgotten (no pair across a gap).
        """
        terms = np.array([float(np.sum(nu * nu / S)), nu.size])  # Σ ν²/S (N1)
        self._nis += terms
        self._nis_fast += terms
        normalised = nu / np.sqrt(S)  # ν̃
        before = self._last_nu[mask]
        paired = np.isfinite(before)
        # Σ ν̃_k ν̃_{k−1} (N3)
        self._lag += [float(np.sum(normalised[paired] * before[paired])), paired.sum()]
        self._last_nu[mask] = normalised
        self._last_nu[~mask] = math.nan

    def step(
        self, tremor_found: bool, still: bool, tremor_pending: bool = False
    ) -> tuple[bool, bool]:
        """The consistency tests after a fully measured frame: every NIS_FAST of them for
        innovations too large (the motion changed: widen at once), every NIS_WINDOW both
        ways (narrow only on a whole window's evidence). A step restarts both windows.

        Which band moves (docs/math.md §5): a turn — a fast window's large innovations,
        or innovations that keep their sign — widens the smooth band; small innovations
        narrow it, and the tremor's band with it once a tremor is found (a tremor's
        oscillator that is wider than the tremor makes S large whatever the smooth
        band: narrowing the smooth band alone would not end the verdict, and would
        run to its bound); large white innovations widen a narrowed tremor band first.

        While a tremor search has not yet had the frames to find one
        (``tremor_pending``), innovations too large only are no evidence of a turn: an
        unmodelled tremor makes them so, and a smooth band widened for it chases the
        tremor — its acceleration, fed forward, reverses the command every cycle. Only
        innovations that keep their sign widen the band then.

        Args:
            tremor_found: the filter models a tremor it found (its band takes part).
            still: the target is still (a verdict to narrow is then ignored).
            tremor_pending: the filter's tremor search has not yet run.
        Returns:
            Whether the tremor's band moved (:attr:`zeta_scale`), and whether the
            smooth band did (:attr:`q_scale`).
        """
        self._nis_frames += 1
        verdict, turn = 0, False
        if self._nis_frames % NIS_FAST == 0:
            if not tremor_pending:
                verdict = max(0, nis_test(float(self._nis_fast[0]), int(self._nis_fast[1])))  # (N2)
                turn = verdict > 0
            self._nis_fast = np.zeros(2)
        if verdict == 0 and self._nis_frames >= NIS_WINDOW:
            verdict = nis_test(float(self._nis[0]), int(self._nis[1]))  # (N2)
            if tremor_pending:
                verdict = min(verdict, 0)
            # innovations that keep their sign from frame to frame: the filter lags the
            # motion, whatever their size says — widen, and never narrow then
            if lag_test(float(self._lag[0]), int(self._lag[1])):  # (N4)
                verdict, turn = 1, True
            self.restart()
        if verdict < 0 and still:
            # a still target: its velocity is not fed forward, and a band narrowed on
            # it would be slow to open when it starts to move
            verdict = 0
        if verdict == 0:
            return False, False
        self.restart()
        zeta_moved = False
        if tremor_found and (verdict < 0 or not turn):
            lo, hi = TREMOR_NIS_RANGE
            zeta = min(hi, max(lo, self.zeta_scale * NIS_STEP**verdict))
            if zeta != self.zeta_scale:
                self.zeta_scale = zeta
                zeta_moved = True
                if verdict > 0:
                    return True, False
        lo, hi = NIS_RANGE
        scale = min(hi, max(lo, self.q_scale * NIS_STEP**verdict))
        if scale != self.q_scale:
            self.q_scale = scale
            return zeta_moved, True
        return zeta_moved, False
