"""Target velocity estimation in camera space (paper Appendix A; docs/math.md §5).

One Kalman filter per image coordinate (four for two cameras), with filterpy's
discrete white-noise process model. State x = [u*, u̇*] (constant velocity) or
[u*, u̇*, ü*] (constant acceleration, optional). Δt is the measured time between
frames, so late or dropped frames are handled by the model instead of being assumed
away; a camera that loses the target leaves its coordinates predicted while the
others go on fusing their measurements. The paper's B·u term with u = u̇* is
ill-posed (its input is the state itself), so the process model is driven by white
noise only. Beside the estimate, the filter tests whether its recent measurements show
any motion at all (:func:`motion_weight`): a still target's velocity estimate is its
measurement noise, which a controller should not feed forward. The consistency test of
its innovations, which moves its bands (``adapt``), is
:class:`csm_console.controller.math.consistency.BandAdapter`; the tremor's search,
:func:`csm_console.controller.math.tremor.follow_tremor`; the still mode that may run
beside the motion model (``stop_model``: a hand's dead stop without the third-order
model's ringing), :mod:`csm_console.controller.math.imm`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np
from filterpy.common import Q_discrete_white_noise
from numpy.typing import ArrayLike

from csm_console.controller.arrays import BoolArray, FloatArray
from csm_console.controller.math.consistency import BandAdapter
from csm_console.controller.math.imm import StillMode
from csm_console.controller.math.track_tests import (
    NIS_FAST,
    NIS_RANGE,
    NIS_WINDOW,
    STILL_MIN_FRAMES,
    STILL_WINDOW,
    TREMOR_NIS_RANGE,
    lag_test,
    motion_weight,
    nis_test,
)
from csm_console.controller.math.tremor import (
    TREMOR_EVERY,
    TREMOR_PEAK_RATIO,
    TREMOR_WINDOW,
    follow_tremor,
    tremor_amplitude,
    tremor_frequency,
    tremor_model,
)
from csm_console.controller.math.validation import require_numbers

# the filter's own names, and its tests and tremor model (csm_console.controller.math.track_tests,
# csm_console.controller.math.tremor), which it is read with
__all__ = [
    "NIS_FAST",
    "NIS_RANGE",
    "NIS_WINDOW",
    "STILL_MIN_FRAMES",
    "TREMOR_NIS_RANGE",
    "TREMOR_PEAK_RATIO",
    "TargetEstimate",
    "TargetFilterConfig",
    "TargetVelocityFilter",
    "lag_test",
    "motion_weight",
    "nis_test",
    "tremor_amplitude",
    "tremor_frequency",
    "tremor_model",
]

MotionModel = Literal["cv", "ca", "cj"]


@dataclass(frozen=True)
class TargetFilterConfig:
    """Tuning of the per-coordinate filters.

    Attributes:
        model: ``"cv"`` constant velocity (the paper's), ``"ca"`` constant acceleration
            or ``"cj"`` constant jerk (its acceleration lags a belt's ripple less at the
            same noise; docs/math.md §5).
        measurement_noise_px: standard deviation of a detected centroid, px.
        process_noise: variance of the white acceleration (cv, px²/s⁴), jerk (ca,
            px²/s⁶) or snap (cj, px²/s⁸) in ``Q_discrete_white_noise``, stated at
            ``measurement_noise_px``: a measurement noise identified for the rig
            (:meth:`TargetVelocityFilter.set_measurement_noise`) scales it by the same
            factor as the noise's variance, which keeps the ratio q/r and with it the
            filter's gains and bandwidth as configured (a Kalman filter's gains depend
            on that ratio only). Otherwise a ring identified at 0.008 px against the
            configured 0.2 would make the smooth band 600 times wider: a filter that
            passes everything up to the frame rate's Nyquist frequency, tremor
            included, whose acceleration the controller feeds forward.
        moving_process_noise: the smooth motion's process noise while the tremor search
            (``tremor_hz`` and ``tremor_band_hz``) has found no tremor, in proportion to
            the motion test's evidence that the target moves: q = process_noise +
            moving · (moving_process_noise − process_noise). A target that moves
            without a tremor (a belt, a robot-carried part) gets the wider band
            (docs/math.md §5); a still target, and a hand once its tremor is found, keep
            ``process_noise``. None (or no tremor search): ``process_noise`` throughout.
        initial_velocity_std: prior standard deviation of u̇* at the first frame, px/s.
        initial_acceleration_std: prior standard deviation of ü* (ca, cj), px/s².
        initial_jerk_std: prior standard deviation of the jerk (cj only), px/s³.
        max_gap_s: a gap between frames longer than this resets the filter.
        tremor_hz: the hand's tremor frequency, Hz (0: no tremor model). Each coordinate
            is then the sum of the smooth motion above and a narrow-band oscillation, a
            damped oscillator driven by white noise (docs/math.md §5); the estimate is
            the smooth motion, so that a controller follows the hand, not its tremor
            (with ~100 ms of loop delay, chasing a 6 Hz tremor adds error).
        tremor_damping: the oscillator's damping ratio ζ (its band: ±ζ·tremor_hz).
        tremor_px: the tremor's expected amplitude, px (its steady-state variance is
            tremor_px²/2).
        tremor_band_hz: (low, high): where to look for the tremor, Hz. While the
            target is tracked, the filter looks for the tremor in this band in its
            recent measurements (:func:`tremor_frequency`); until a clear peak stands
            out it assumes none (the oscillator's amplitude a hundredth of
            ``tremor_px``: a belt does not tremble), then moves the oscillator to the
            peak's frequency at ``tremor_px``; ``tremor_hz`` is where it starts.
            None: the tremor is always there, at ``tremor_hz``.
        motion_test: test the last :data:`STILL_WINDOW` fully measured frames for any
            motion at all (:func:`motion_weight`), reported as the estimate's
            ``moving``; off, ``moving`` stays 1. A still target's velocity estimate is
            only its noise, which a controller should not feed forward.
        adapt: check the filter's consistency from its innovations and move the smooth
            motion's process noise only when they say it is wrong (:func:`nis_test`,
            docs/math.md §5): every :data:`NIS_WINDOW` fully measured frames, a mean
            normalised innovation squared outside its 99 % band multiplies the process
            noise by :data:`NIS_STEP` (too large innovations) or divides it (too small),
            within :data:`NIS_RANGE` of ``process_noise``. A belt's smooth motion narrows
            the band, a hand that turns widens it. Once a tremor is found, its band
            (``tremor_damping``) takes part too, within :data:`TREMOR_NIS_RANGE` of
            it: small innovations narrow both bands, large white ones widen the
            tremor's (the oscillation lost its coherence), large ones that a fast
            window or the whiteness test sees widen the smooth band (a turn).
    """

    model: MotionModel = "cv"
    measurement_noise_px: float = 0.2
    process_noise: float = 10.0
    moving_process_noise: float | None = None
    initial_velocity_std: float = 300.0
    initial_acceleration_std: float = 300.0
    initial_jerk_std: float = 3000.0
    max_gap_s: float = 1.0
    tremor_hz: float = 0.0
    tremor_damping: float = 0.02
    tremor_px: float = 1.0
    tremor_band_hz: tuple[float, float] | None = None
    motion_test: bool = False
    adapt: bool = False
    stop_model: bool = False
    mode_switch_per_s: float = 1.0

    def __post_init__(self) -> None:
        if self.model not in ("cv", "ca", "cj"):
            raise ValueError(
                f"TargetFilterConfig.model must be 'cv', 'ca' or 'cj'; got {self.model!r}"
            )
        require_numbers(
            self,
            positive=(
                "measurement_noise_px",
                "process_noise",
                "initial_velocity_std",
                "initial_acceleration_std",
                "initial_jerk_std",
                "max_gap_s",
                "tremor_px",
            ),
            non_negative=("tremor_hz",),
        )
        require_numbers(self, positive=("mode_switch_per_s",))
        if self.moving_process_noise is not None:
            require_numbers(self, positive=("moving_process_noise",))
        band = self.tremor_band_hz
        if band is not None and not (
            len(band) == 2 and all(math.isfinite(f) for f in band) and 0.0 < band[0] < band[1]
        ):
            raise ValueError(
                f"TargetFilterConfig.tremor_band_hz must be (low, high) Hz; got {band!r}"
            )
        if not 0.0 < self.tremor_damping < 1.0:
            raise ValueError(
                f"TargetFilterConfig.tremor_damping must be in (0, 1); got {self.tremor_damping}"
            )

    @property
    def dim_smooth(self) -> int:
        """States of the smooth motion: [u, u̇] (cv), [u, u̇, ü] (ca) or [u, u̇, ü, u⃛] (cj)."""
        return {"cv": 2, "ca": 3, "cj": 4}[self.model]

    @property
    def dim_x(self) -> int:
        """States per coordinate: the smooth motion's, and the tremor's [c, ċ] if modelled."""
        return self.dim_smooth + (2 if self.tremor_hz > 0 else 0)


@dataclass(frozen=True)
class TargetEstimate:
    """Filtered target state at time ``t``.

    Attributes:
        t: time of the estimate, s (the caller's clock).
        position: s*, shape (n,), px.
        velocity: ṡ*, shape (n,), px/s.
        acceleration: s̈*, shape (n,), px/s² (zero for the constant-velocity model).
        position_std: 1σ of each position, shape (n,), px.
        frames: measurements fused since the last reset (frames with at least one
            coordinate measured).
        tremor: the tremor's displacement (measured = smooth + tremor), shape (n,), px
            (zero without a tremor model).
        coasting_s: time since the stalest coordinate's last measurement, s (0 right
            after an update of every coordinate).
        moving: the evidence that the target moves, in [0, 1] (:func:`motion_weight`
            of the last :data:`STILL_WINDOW` fully measured frames; 1 until
            :data:`STILL_MIN_FRAMES` of them are in, and without ``motion_test``).
        motion_known: the motion test has decided: :data:`STILL_MIN_FRAMES` fully
            measured frames are in (always, without ``motion_test``: ``moving`` is 1).
        acceleration_std: 1σ of each acceleration, shape (n,), px/s² (zero for the
            constant-velocity model, whose acceleration is not estimated).
    """

    t: float
    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    position_std: FloatArray
    frames: int
    coasting_s: float
    tremor: FloatArray
    moving: float = 1.0
    acceleration_std: FloatArray | None = None
    motion_known: bool = True


def _transition(dim_x: int, dt: float) -> FloatArray:
    """The smooth motion's transition over dt (s): constant velocity, acceleration or jerk."""
    if dim_x == 2:
        return np.array([[1.0, dt], [0.0, 1.0]])
    if dim_x == 3:
        return np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    h2, h3 = 0.5 * dt * dt, dt * dt * dt / 6.0
    return np.array(
        [[1.0, dt, h2, h3], [0.0, 1.0, dt, h2], [0.0, 0.0, 1.0, dt], [0.0, 0.0, 0.0, 1.0]]
    )


def _model_matrices(
    cfg: TargetFilterConfig, tremor: tuple[float, float, float], dt: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """F, the smooth motion's Q for a unit process noise and the tremor's Q over dt (s),
    shape (d, d) each, with the tremor oscillator at (Hz, damping ratio, amplitude px)."""
    d, ds = cfg.dim_x, cfg.dim_smooth
    F, Q_tremor = np.zeros((d, d)), np.zeros((d, d))
    F[:ds, :ds] = _transition(ds, dt)
    if cfg.tremor_hz > 0:
        F[ds:, ds:], Q_tremor[ds:, ds:] = tremor_model(*tremor, dt)
    return F, Q_discrete_white_noise(ds, dt=dt, var=1.0), Q_tremor


def _prior(
    cfg: TargetFilterConfig, r_max: float, tremor_px: float, tremor_hz: float
) -> list[float]:
    """The prior variances of one coordinate's states at its first frame (the position at
    the largest measurement noise r_max, px²)."""
    prior = [
        r_max,
        cfg.initial_velocity_std**2,
        cfg.initial_acceleration_std**2,
        cfg.initial_jerk_std**2,
    ][: cfg.dim_smooth]
    if cfg.tremor_hz > 0:
        a = tremor_px
        prior += [0.5 * a * a, 0.5 * (a * 2.0 * math.pi * tremor_hz) ** 2]
    return prior


def _carried(
    X: FloatArray, P: FloatArray, dt: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The smooth motion's states (shape (ds, n)) and covariances (shape (n, ds, ds))
    carried dt (s) forward (the tremor's phase is not predicted): the states, shape
    (ds, n), each position's variance, and each acceleration with its 1σ, shape (n,)
    each (zero for the constant-velocity model)."""
    ds, n = X.shape
    F = _transition(ds, dt)
    x = F @ X
    var = np.einsum("i,nij,j->n", F[0], P, F[0])
    if ds < 3:
        return x, var, np.zeros(n), np.zeros(n)
    Fa = F[2]  # the acceleration's row of the transition
    accel_std = np.sqrt(np.einsum("i,nij,j->n", Fa, P, Fa))
    return x, var, x[2].copy(), accel_std


def joseph_update(
    X: FloatArray, P: FloatArray, z: FloatArray, mask: BoolArray, H: FloatArray, r: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Fuse the coordinates ``mask`` measures (z, px, shape (n,)) into predicted states
    and covariances X, P (shapes (d, n) and (n, d, d); updated copies are returned) with
    the measurement row H (shape (d,)) and noise variances r (px², shape (n,)):
    K = PH'/(HPH' + R), x += K(z − Hx), P = (I−KH)P(I−KH)' + KRK' (Joseph form).
    Returns (X, P, the innovations ν, px, and their variances S, px², shape (m,) each)."""
    X, P = X.copy(), P.copy()
    rm = r[mask]
    Pm = P[mask]  # (m, d, d)
    PH = Pm @ H  # (m, d)
    S = PH @ H + rm  # (m,)
    K = PH / S[:, None]  # (m, d)
    nu = z[mask] - H @ X[:, mask]  # the innovations, px
    X[:, mask] += K.T * nu
    A = np.eye(H.size) - K[:, :, None] * H[None, None, :]
    P[mask] = A @ Pm @ A.transpose(0, 2, 1) + rm[:, None, None] * K[:, :, None] * K[:, None, :]
    return X, P, nu, S


class TargetVelocityFilter:
    """Kalman filters for the n camera coordinates of a target (n = 2 per camera).

    The coordinates' filters have the same model (F, Q, H, R), each its own covariance
    (a camera may miss the target while the others see it); the n filters are stepped
    together, as arrays — the arithmetic of n separate ``KalmanFilter`` objects at a
    fraction of the cost in the control cycle.

    ``update(s_star, t)`` fuses a measurement taken at time t (s); ``update(None, t)``
    is a predict-only step for a frame where the target was not detected, and
    ``update(s_star, t, measured)`` fuses only the coordinates ``measured`` flags.
    Times must increase strictly.
    """

    def __init__(self, n_coords: int = 4, config: TargetFilterConfig | None = None) -> None:
        if not (isinstance(n_coords, int) and n_coords >= 1):
            raise ValueError(f"n_coords must be a positive integer; got {n_coords!r}")
        self.n_coords = n_coords
        self.config = config or TargetFilterConfig()
        d = self.config.dim_x
        # the measured coordinate: the smooth position, plus the tremor if modelled
        self._H = np.zeros(d)
        self._H[0] = 1.0
        if self.config.tremor_hz > 0:
            self._H[self.config.dim_smooth] = 1.0
        self._r = np.full(n_coords, self.config.measurement_noise_px**2)  # px², per coordinate
        self._noise_scale = 1.0  # the process noise's factor (set_measurement_noise)
        # the consistency test's windows, and its multiples of the smooth motion's q and
        # of the tremor's damping (its band)
        self._bands = BandAdapter(n_coords)
        self._X: FloatArray | None = None  # states, shape (dim_x, n): one column each
        self._P = np.zeros((n_coords, d, d))  # covariances, one per coordinate
        c = self.config  # stop_model: the still mode beside the motion model (_X, _P)
        self._still = StillMode(d, c.dim_smooth, c.mode_switch_per_s) if c.stop_model else None
        self._t: float | None = None
        self._t_measured: FloatArray | None = None  # last measurement, s, shape (n,)
        self._frames = 0
        # per step length: F, the smooth motion's Q for a unit process noise, the tremor's Q
        self._model_cache: tuple[float, FloatArray, FloatArray, FloatArray] | None = None
        self._q_cache: tuple[float, FloatArray] | None = None  # (q, Q) for that step length
        # the tremor's current frequency, Hz, and the fully measured frames it comes from
        self.tremor_hz = self.config.tremor_hz
        self.tremor_px = self._assumed_tremor_px()
        self.tremor_found = False  # the tremor search found one
        self._history: deque[tuple[float, FloatArray]] = deque(maxlen=TREMOR_WINDOW)
        self._moving = 1.0  # the motion test's weight (motion_weight)

    def _model(self, dt: float) -> tuple[FloatArray, FloatArray]:
        """F and Q for a step of dt (s); the last ones are kept (frames mostly come at the
        same interval, to the µs, and the process noise changes only with the motion
        test's weight)."""
        key = round(dt, 6)
        cfg = self.config
        ds = cfg.dim_smooth
        if self._model_cache is None or self._model_cache[0] != key:
            tremor = (self.tremor_hz, self.tremor_damping, self.tremor_px)
            self._model_cache = (key, *_model_matrices(cfg, tremor, key))
            self._q_cache = None
        _, F, Q_unit, Q_tremor = self._model_cache
        q = self.process_noise
        if self._q_cache is None or self._q_cache[0] != q:
            Q = Q_tremor.copy()
            Q[:ds, :ds] = Q_unit * q  # Q_discrete_white_noise is linear in its variance
            self._q_cache = (q, Q)
        return F, self._q_cache[1]

    @property
    def process_noise(self) -> float:
        """The smooth motion's process noise now: the configured one, times the
        consistency test's factor (``adapt``) and the identified noise's (eq. Q1,
        :meth:`set_measurement_noise`), widened while moving (``moving_process_noise``)."""
        cfg = self.config
        q = cfg.process_noise * self._bands.q_scale * self._noise_scale
        searching = cfg.tremor_hz > 0 and cfg.tremor_band_hz is not None
        if cfg.moving_process_noise is None or not searching or self.tremor_found:
            return q
        widened = (cfg.moving_process_noise - cfg.process_noise) * self._noise_scale
        return q + self._moving * widened

    @property
    def tremor_damping(self) -> float:
        """The tremor oscillator's damping ratio now: the configured one times the
        consistency test's factor (``adapt``, once a tremor is found)."""
        return self.config.tremor_damping * self._bands.zeta_scale

    @property
    def measurement_noise_px(self) -> FloatArray:
        """The measurement noise of each coordinate, 1σ, shape (n,), px."""
        out: FloatArray = np.sqrt(self._r)
        return out

    def set_measurement_noise(self, sigma_px: ArrayLike) -> None:
        """Use identified measurement noise (1σ per coordinate, shape (n,), or one value
        for all, px, each > 0) from the next update on; bad input changes nothing."""
        sigma = np.broadcast_to(np.asarray(sigma_px, dtype=np.float64), (self.n_coords,))
        if not (np.all(np.isfinite(sigma)) and np.all(sigma > 0)):
            raise ValueError(f"measurement noise must be positive and finite; got {sigma_px!r}")
        self._r = sigma * sigma
        # the process noise's factor: the variance's, identified over configured (Q1)
        self._noise_scale = float(np.mean(self._r)) / self.config.measurement_noise_px**2

    @property
    def t(self) -> float | None:
        """Time of the last update, s (None before the first measurement)."""
        return self._t

    @property
    def initialized(self) -> bool:
        return self._X is not None

    def reset(self) -> None:
        """Forget the state; the next measurement re-initialises the filters."""
        self._X = None
        if self._still is not None:
            self._still.reset()
        self._t = None
        self._t_measured = None
        self._frames = 0
        self._history.clear()
        self._moving = 1.0
        self.tremor_hz = self.config.tremor_hz
        self.tremor_px = self._assumed_tremor_px()
        self.tremor_found = False
        self._model_cache = None
        self._bands.reset()

    def _init_filters(self, z: FloatArray, t: float) -> None:
        cfg = self.config
        self._X = np.zeros((cfg.dim_x, self.n_coords))
        self._X[0] = z
        prior = _prior(cfg, float(np.max(self._r)), self.tremor_px, self.tremor_hz)
        self._P = np.broadcast_to(np.diag(prior), (self.n_coords, cfg.dim_x, cfg.dim_x)).copy()
        if self._still is not None:
            self._still.start(self._X, self._P)
        self._t = t
        self._t_measured = np.full(self.n_coords, t)
        self._frames = 1

    def update(
        self, s_star: ArrayLike | None, t: float, measured: ArrayLike | None = None
    ) -> TargetEstimate | None:
        """Advance to time ``t`` (s) and fuse ``s_star`` (shape (n,), px) if given.

        Args:
            s_star: the measurement, shape (n,), px, or None (predict only).
            t: its time, s.
            measured: which coordinates of ``s_star`` to fuse, shape (n,), bool (None:
                all); the others (a camera that lost the target) are predicted only and
                may hold anything. The filters start on a frame that measures all.
        Returns the estimate, or None while no measurement has ever been fused.
        Raises:
            ValueError: NaN / Inf in a fused coordinate, wrong shapes, or a time that
                does not increase.
        """
        if not math.isfinite(t):
            raise ValueError(f"time must be finite; got {t!r}")
        z = mask = None
        if s_star is not None:
            z = np.asarray(s_star, dtype=np.float64)
            if z.shape != (self.n_coords,):
                raise ValueError(f"s_star must have shape ({self.n_coords},); got {z.shape}")
            mask = np.ones(self.n_coords, bool)
            if measured is not None:
                mask = np.asarray(measured)
                if mask.shape != (self.n_coords,) or mask.dtype != np.bool_:
                    raise ValueError(f"measured must be {self.n_coords} booleans; got {mask!r}")
            if not np.all(np.isfinite(z[mask])):
                raise ValueError(f"s_star contains NaN or Inf: {z!r}")
            if not mask.any():
                z = mask = None
        if self._t is not None and t <= self._t:
            raise ValueError(f"time must increase: got t={t} after t={self._t}")
        if self._t_measured is not None and t - self._t_measured.max() > self.config.max_gap_s:
            self.reset()
        if self._X is None:
            if z is None or mask is None or not mask.all():
                return None
            self._init_filters(z, t)
            return self.estimate()
        assert self._t is not None and self._t_measured is not None
        dt = t - self._t
        F, Q = self._model(dt)
        X, P = self._X, self._P
        if self._still is not None:  # the still mode restarts from its mixture (I1–I2)
            self._still.predict(X, P, F, Q, dt)
        # x = Fx; P = FPF' + Q, every coordinate (the measured Δt, not the nominal period)
        X = F @ X
        P = F @ P @ F.T + Q
        self._t = t
        if z is not None and mask is not None:
            measured = z, mask, self._H, self._r
            X, P, nu, S = joseph_update(X, P, *measured)
            self._bands.add(nu, S, mask)  # the consistency test's windows
            if self._still is not None:  # (I3–I4)
                self._still.fuse(lambda Xs, Ps: joseph_update(Xs, Ps, *measured), nu, S)
            self._t_measured = np.where(mask, t, self._t_measured)
            self._frames += 1
        elif self._still is not None:
            self._still.coast()
        self._X, self._P = X, P
        if z is not None and mask is not None and mask.all():
            cfg = self.config
            if cfg.motion_test or (cfg.tremor_hz > 0 and cfg.tremor_band_hz is not None):
                # the fully measured frames: the motion test's and the tremor's history
                self._history.append((t, z.copy()))
            if cfg.motion_test:
                self._test_motion()
            self._follow_tremor()
            if cfg.adapt:
                self._adapt()
        return self.estimate()

    @property
    def still_probability(self) -> float:
        """The still mode's probability (``stop_model``; 0 without it)."""
        return self._still.probability if self._still is not None else 0.0

    def _adapt(self) -> None:
        """The consistency tests (:meth:`BandAdapter.step`), and the model's F and Q
        again where a band moved."""
        cfg = self.config
        still = cfg.motion_test and self._moving < 0.5
        # the tremor search runs once TREMOR_WINDOW // 2 frames are in (_follow_tremor)
        pending = (
            cfg.tremor_hz > 0
            and cfg.tremor_band_hz is not None
            and not self.tremor_found
            and len(self._history) < TREMOR_WINDOW // 2
        )
        zeta_moved, q_moved = self._bands.step(self.tremor_found, still, pending)
        if zeta_moved:
            self._model_cache = None  # the oscillator's F and Q change with it
        if q_moved:
            self._q_cache = None

    def _test_motion(self) -> None:
        """The motion test on the last STILL_WINDOW fully measured frames."""
        if len(self._history) < STILL_MIN_FRAMES:
            self._moving = 1.0
            return
        recent = list(self._history)[-STILL_WINDOW:]
        self._moving = motion_weight([h[0] for h in recent], np.stack([h[1] for h in recent]))

    def _follow_tremor(self) -> None:
        """Every TREMOR_EVERY fully measured frames, move the oscillator to the tremor's
        frequency (and amplitude) when a clear peak stands out in the band."""
        band = self.config.tremor_band_hz
        if self.config.tremor_hz <= 0 or band is None:
            return
        if len(self._history) < TREMOR_WINDOW // 2 or self._frames % TREMOR_EVERY:
            return
        times = np.array([h[0] for h in self._history])
        z = np.stack([h[1] for h in self._history])
        # with adapt, the tremor's size is measured too, as the rest of the model
        size = None if self.config.adapt else self.config.tremor_px
        found = follow_tremor(
            times, z, band, self.tremor_hz, self.tremor_px, self.tremor_found, size
        )
        if found is not None:
            self.tremor_hz, self.tremor_px = found
            self.tremor_found = True
            self._bands.zeta_scale = 1.0  # a new tremor: its band as configured until tested
            self._model_cache = None  # the oscillator's F and Q change with it
            self._bands.restart()  # a new model: new windows

    def _assumed_tremor_px(self) -> float:
        """The oscillator's amplitude before any tremor was found, px."""
        cfg = self.config
        return cfg.tremor_px if cfg.tremor_band_hz is None else 0.01 * cfg.tremor_px

    def estimate(self, t: float | None = None) -> TargetEstimate | None:
        """The current estimate, or its extrapolation to a later time ``t`` (s) without
        changing the filter (used to compensate for latency)."""
        if self._X is None:
            return None
        assert self._t is not None and self._t_measured is not None
        t_eval = self._t if t is None else float(t)
        if not math.isfinite(t_eval) or t_eval < self._t:
            raise ValueError(f"can only extrapolate forward from t={self._t}; got {t!r}")
        cfg = self.config
        ds = cfg.dim_smooth
        X, P = self._X, self._P
        if self._still is not None:  # the modes' mixture (I5)
            X, P = self._still.combined(X, P)
        x, var, accel, accel_std = _carried(X[:ds], P[:, :ds, :ds], t_eval - self._t)
        tremor = X[ds].copy() if cfg.tremor_hz > 0 else np.zeros(self.n_coords)
        return TargetEstimate(
            t=t_eval,
            position=x[0].copy(),
            velocity=x[1].copy(),
            acceleration=accel,
            position_std=np.sqrt(var),
            frames=self._frames,
            coasting_s=t_eval - float(self._t_measured.min()),
            tremor=tremor,
            moving=self._moving,
            acceleration_std=accel_std,
            motion_known=not cfg.motion_test or len(self._history) >= STILL_MIN_FRAMES,
        )
