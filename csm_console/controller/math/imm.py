"""Two motion modes of one target, moving and still, in an interacting-multiple-model
filter (docs/math.md §5, eqs. I1–I5).

A constant-acceleration filter meets a hand's dead stop as a step of its velocity: a
third-order model's estimate overshoots it, swinging through zero to the opposite sign
before it settles (on the default rig, +64 mm/s to −61 mm/s within 0.1 s of the stop),
and a controller that feeds that velocity forward rings with it. A second model of the
same state in which the target does not move (velocity and acceleration zero) explains
the frames after a stop at once; the interacting-multiple-model filter (Blom and
Bar-Shalom 1988) weighs the two by how well each predicted the frames, and the estimate
is their mixture, so that the moving model's ringing is weighed out. The still mode
restarts each frame from its mixture of both modes' states (I2); the moving mode keeps
its own (the caller's choice, docs/math.md §5: restarted from the still mode at a
zig-zag's corner, where the hand passes through rest, it lost the acceleration that the
turn needed).

Pure functions on the per-coordinate arrays of
:class:`csm_console.controller.math.target_filter.TargetVelocityFilter` — states X of
shape (d, n) (one column per image coordinate), covariances P of shape (n, d, d) — and
:class:`StillMode`, the still mode's state and the modes' probabilities μ, which the
filter keeps beside its motion model. μ is shared by the n coordinates: a target stops
as a whole.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from csm_console.controller.arrays import FloatArray

__all__ = [
    "CONSISTENCY_FRAMES",
    "StillMode",
    "combine",
    "consistency",
    "log_likelihood",
    "mix",
    "mode_probabilities",
    "switch_matrix",
]

CONSISTENCY_FRAMES = 8
"""The frames over which the motion model's consistency κ is averaged (I3')."""


def switch_matrix(rate_per_s: float, dt: float) -> FloatArray:
    """The modes' transition matrix over a frame of dt (s): Π_ij, the probability of mode
    j after a frame in mode i, for switches that come at ``rate_per_s`` (1/s) either
    way (a Poisson process: 1 − exp(−rate·dt)), shape (2, 2)."""
    p = 1.0 - math.exp(-rate_per_s * max(dt, 0.0))
    return np.array([[1.0 - p, p], [p, 1.0 - p]])


def mix(
    mu: FloatArray, switch: FloatArray, X: list[FloatArray], P: list[FloatArray], j: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The IMM's interaction for mode ``j``: the mixture of every mode's state that its
    filter restarts from.

    Args:
        mu: the modes' probabilities after the last frame, shape (m,).
        switch: Π, shape (m, m) (:func:`switch_matrix`).
        X: each mode's states, shape (d, n) each.
        P: each mode's covariances, shape (n, d, d) each.
        j: the mode to mix for.
    Returns:
        (mode j's mixed states, its mixed covariances, the predicted mode probabilities
        c, shape (m,)).
    """
    c = switch.T @ mu  # c_j = Σ_i Π_ij μ_i                                  (I1)
    weights = switch[:, j] * mu / max(float(c[j]), 1e-300)  # μ_i|j            (I1)
    x = sum(w * xi for w, xi in zip(weights, X, strict=True))  # x0_j         (I2)
    p = np.zeros_like(P[j])
    for w, xi, pi in zip(weights, X, P, strict=True):
        dx = (xi - x).T  # (n, d)
        p += w * (pi + dx[:, :, None] * dx[:, None, :])  #                     (I2)
    return x, p, c


def log_likelihood(nu: FloatArray, S: FloatArray, kappa: float = 1.0) -> float:
    """log N(ν; 0, κS) of one frame's innovations: the measured coordinates' ν (px) with
    their variances S (px²), shape (m,) each, independent, S scaled by the filter's
    measured consistency κ ≥ 1 (:func:`consistency`).                        (I3, I3')"""
    s = kappa * S
    return float(-0.5 * np.sum(nu * nu / s + np.log(2.0 * math.pi * s)))


def consistency(kappa: float, nu: FloatArray, S: FloatArray) -> float:
    """The motion model's consistency after a frame: the running mean, over about
    :data:`CONSISTENCY_FRAMES` frames, of its normalised innovation squared per
    coordinate, Σ ν²/S / m, at least 1.                                          (I3')

    The modes' likelihoods are ratios of how well each predicted a frame, and with a
    motion model whose innovations run ten times its σ (a hand's tremor not yet found)
    one frame in which "the hand stands still" was less wrong gave the still mode a
    ratio of e⁶⁷: it took over a moving hand every few frames, the feed-forward went to
    zero, and the arm shook at the drives' acceleration limit. Measured against the
    innovations' actual size, κS, such a frame moves μ by a little, while a stop after
    consistent tracking (κ ≈ 1) still decides within a frame or two. The caller uses the
    κ from before the frame, so that a stop's own innovations do not blunt its test."""
    beta = 1.0 / CONSISTENCY_FRAMES
    nis = float(np.sum(nu * nu / S)) / max(nu.size, 1)
    return max(1.0, (1.0 - beta) * kappa + beta * nis)


def mode_probabilities(c: FloatArray, log_l: FloatArray, floor: float = 1e-6) -> FloatArray:
    """The modes' probabilities after a frame: μ_j ∝ Λ_j c_j (I4), in log space (the
    identified noise is a hundredth of a pixel, so a likelihood under- or overflows),
    each kept at least ``floor`` so that a mode can always come back."""
    log_post = np.log(np.maximum(c, 1e-300)) + log_l
    w = np.exp(log_post - np.max(log_post))
    out: FloatArray = floor + (1.0 - floor * w.size) * w / np.sum(w)
    return out


def combine(
    mu: FloatArray, X: list[FloatArray], P: list[FloatArray]
) -> tuple[FloatArray, FloatArray]:
    """The target's estimate: the modes' states weighed by their probabilities, and the
    covariance with their spread, shapes (d, n) and (n, d, d).                  (I5)"""
    x = sum(m * xi for m, xi in zip(mu, X, strict=True))
    p = np.zeros_like(P[0])
    for m, xi, pi in zip(mu, X, P, strict=True):
        dx = (xi - x).T
        p += m * (pi + dx[:, :, None] * dx[:, None, :])
    return x, p


Update = Callable[[FloatArray, FloatArray], tuple[FloatArray, FloatArray, FloatArray, FloatArray]]
"""Fuses a frame into predicted (X, P); returns (X, P, the innovations ν, their S)."""


class StillMode:
    """The still mode beside a target filter's motion model, and the modes'
    probabilities μ = (moving, still).

    Args:
        dim_x: states per coordinate.
        dim_smooth: of them, the smooth motion's (position first); the rest, the
            tremor's, evolve in the still mode as in the motion model.
        rate_per_s: how often the target switches between moving and still, 1/s (I1).
    """

    def __init__(self, dim_x: int, dim_smooth: int, rate_per_s: float) -> None:
        keep = np.ones(dim_x)
        keep[1:dim_smooth] = 0.0  # of the smooth motion, only the position stays
        self.keep: FloatArray = np.outer(keep, keep)  # (d, d)
        self.rate_per_s = rate_per_s
        self.X: FloatArray | None = None  # states, shape (d, n)
        self.P: FloatArray | None = None  # covariances, shape (n, d, d)
        self.mu = np.array([0.5, 0.5])
        self.kappa = 1.0  # the motion model's consistency (:func:`consistency`)
        self._c = self.mu  # μ predicted for the coming frame (I1)

    def reset(self) -> None:
        self.X = self.P = None
        self.mu, self.kappa = np.array([0.5, 0.5]), 1.0

    def start(self, X: FloatArray, P: FloatArray) -> None:
        """Start from the motion model's first state (its velocity dropped)."""
        self.X, self.P = X * self.keep[0][:, None], P * self.keep

    @property
    def probability(self) -> float:
        """The still mode's probability now."""
        return float(self.mu[1])

    def predict(
        self, X: FloatArray, P: FloatArray, F: FloatArray, Q: FloatArray, dt: float
    ) -> None:
        """Restart from the mixture of both modes (I1–I2; the motion model, X and P,
        keeps its own state) and predict over dt (s) with the motion model's F and Q
        less the smooth motion's velocity and higher terms."""
        assert self.X is not None and self.P is not None
        Xs, Ps, self._c = mix(
            self.mu, switch_matrix(self.rate_per_s, dt), [X, self.X], [P, self.P], 1
        )
        Fs, Qs = F * self.keep, Q * self.keep
        self.X, self.P = Fs @ Xs, Fs @ Ps @ Fs.T + Qs

    def fuse(self, update: Update, nu: FloatArray, S: FloatArray) -> None:
        """Fuse the frame (``update``) and weigh the modes by it (I3–I4): ``nu`` and
        ``S`` are the motion model's innovations and their variances, px and px²."""
        assert self.X is not None and self.P is not None
        self.X, self.P, nu_s, S_s = update(self.X, self.P)
        k = self.kappa
        log_l = np.array([log_likelihood(nu, S, k), log_likelihood(nu_s, S_s, k)])
        self.mu = mode_probabilities(self._c, log_l)
        self.kappa = consistency(k, nu, S)

    def coast(self) -> None:
        """A frame without a measurement: μ as predicted."""
        self.mu = self._c

    def combined(self, X: FloatArray, P: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The estimate of both modes, with the motion model's X and P (I5)."""
        assert self.X is not None and self.P is not None
        return combine(self.mu, [X, self.X], [P, self.P])
