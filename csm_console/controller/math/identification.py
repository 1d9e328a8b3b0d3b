"""Identify the control loop from the pre-plan: joint servo delay, lag and limits, and
the cameras' latency (docs/loop-identification.md).

The pre-plan opens with planned joint steps (``identification_moves``): a small step in
the servo's linear range and a large one at the drives' rated speed, down and back up.
From the commanded speeds and the encoder readings this module fits, for each joint, the
model the simulator and most velocity-mode drives follow:

    ω̇ = clip((c(t − d) − ω) / τ, ±a_max),  c clipped to ±v_max,  θ̇ = ω

where c is the command (piecewise constant per cycle), d the delay from the cycle's
encoder latch to the command acting, τ the servo's time constant. Then it lines up the
disc's pixel motion with the motion the encoders predict through the fitted view
parameters to find how old a frame is when its stamp says it is new.

Everything here is a pure function on arrays; :class:`LoopModel` is the result saved
with the pre-plan.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import least_squares

from csm_console.controller.arrays import FloatArray
from csm_console.controller.math.camera_space import project
from csm_console.controller.math.kinematics import DeltaGeometry, forward_kinematics_batch
from csm_console.controller.math.prediction import servo_step, servo_step_batch
from csm_console.controller.math.validation import require_numbers

__all__ = [
    "JointModel",
    "LoopModel",
    "assumed_loop",
    "fit_camera_latency",
    "fit_joint",
    "identification_moves",
    "identify_loop",
    "simulate_joints",
]


@dataclass(frozen=True)
class JointModel:
    """One joint's identified servo, each value with its 1-σ uncertainty.

    Attributes:
        delay_s: from the encoder latch of the cycle that computed a command to the
            command acting, s (one control period on a rig whose drives add nothing).
        tau_s: first-order lag of the joint speed behind the command, s.
        max_speed: speed reached (rad/s): the drive's limit when ``speed_limited``,
            otherwise the highest commanded speed, which it followed.
        max_accel: acceleration reached, rad/s²: the limit when ``accel_limited``.
        speed_limited, accel_limited: whether the steps hit that limit (otherwise the
            value is a lower bound on it).
    """

    delay_s: float
    delay_sigma_s: float
    tau_s: float
    tau_sigma_s: float
    max_speed: float
    max_speed_sigma: float
    max_accel: float
    max_accel_sigma: float
    speed_limited: bool
    accel_limited: bool

    def __post_init__(self) -> None:
        require_numbers(
            self,
            positive=("tau_s", "max_speed", "max_accel"),
            non_negative=("delay_s", "delay_sigma_s", "tau_sigma_s", "max_speed_sigma")
            + ("max_accel_sigma",),
        )


@dataclass(frozen=True)
class LoopModel:
    """The identified loop (or, with ``identified`` False, the values assumed instead).

    Attributes:
        joints: one model per joint.
        camera_latency_s: how much older a frame is than its stamp says, s (one value
            for all cameras), with ``camera_latency_sigma_s``.
        frame_offset_s: mean of (frame stamp − encoder latch) during the pre-plan, s.
        identified: False for :func:`assumed_loop` (no pre-plan identification).
        cycles: control cycles the fit used.
    """

    joints: tuple[JointModel, ...]
    camera_latency_s: float
    camera_latency_sigma_s: float
    frame_offset_s: float
    identified: bool = True
    cycles: int = 0

    def __post_init__(self) -> None:
        if len(self.joints) != 3:
            raise ValueError(f"LoopModel needs 3 joint models; got {len(self.joints)}")
        require_numbers(self, non_negative=("camera_latency_sigma_s",))
        if not (math.isfinite(self.camera_latency_s) and math.isfinite(self.frame_offset_s)):
            raise ValueError("LoopModel latencies must be finite")

    # -- what the controller needs, conservative over the joints ------------------------
    # cached (the model is frozen): the control cycle reads them several times each
    @cached_property
    def delay_s(self) -> float:
        """Command delay, s (the joints' mean)."""
        return float(np.mean([j.delay_s for j in self.joints]))

    @cached_property
    def tau_s(self) -> float:
        """Servo lag, s (the slowest joint)."""
        return max(j.tau_s for j in self.joints)

    @cached_property
    def max_speed(self) -> float:
        """Speed every joint reaches, rad/s."""
        return min(j.max_speed for j in self.joints)

    @cached_property
    def max_accel(self) -> float:
        """Acceleration every joint reaches, rad/s²."""
        return min(j.max_accel for j in self.joints)

    def accel_limit(self, rated_accel: float = math.inf) -> float:
        """The acceleration limit of the servo model, rad/s² (the slowest joint's).

        A joint whose steps hit its limit has that limit identified. One whose steps
        were not seen to hit it (its lag, or a ramp of the commands, held it back: the
        fit cannot place a limit above 90 % of what the steps demanded) has no limit
        identified: the drive's rated limit ``rated_accel`` stands in for it, or what
        the steps demanded (its ``max_accel``) where that is more or none is rated
        (inf). Taking that demand for the limit made the planner brake and accelerate
        a quarter slower than a lag-bound drive can.
        """
        return min(
            j.max_accel
            if j.accel_limited or not math.isfinite(rated_accel)
            else max(j.max_accel, rated_accel)
            for j in self.joints
        )

    @property
    def frame_age_s(self) -> float:
        """How long before the encoder latch the frame's scene was, s (may be < 0 when
        the exposure starts at the latch)."""
        return self.camera_latency_s - self.frame_offset_s

    def to_dict(self) -> dict[str, Any]:
        return {
            "joints": [asdict(j) for j in self.joints],
            "camera_latency_s": self.camera_latency_s,
            "camera_latency_sigma_s": self.camera_latency_sigma_s,
            "frame_offset_s": self.frame_offset_s,
            "identified": self.identified,
            "cycles": self.cycles,
        }

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> LoopModel:
        try:
            joints = tuple(_joint_from_dict(dict(j)) for j in doc["joints"])
            return cls(
                joints=joints,
                camera_latency_s=float(doc["camera_latency_s"]),
                camera_latency_sigma_s=float(doc["camera_latency_sigma_s"]),
                frame_offset_s=float(doc["frame_offset_s"]),
                identified=bool(doc.get("identified", True)),
                cycles=int(doc.get("cycles", 0)),
            )
        except (KeyError, TypeError) as exc:
            raise ValueError(f"malformed loop identification: {exc}") from None


def _joint_from_dict(doc: dict[str, Any]) -> JointModel:
    def f(key: str) -> float:
        return float(doc[key])

    return JointModel(
        delay_s=f("delay_s"),
        delay_sigma_s=f("delay_sigma_s"),
        tau_s=f("tau_s"),
        tau_sigma_s=f("tau_sigma_s"),
        max_speed=f("max_speed"),
        max_speed_sigma=f("max_speed_sigma"),
        max_accel=f("max_accel"),
        max_accel_sigma=f("max_accel_sigma"),
        speed_limited=bool(doc["speed_limited"]),
        accel_limited=bool(doc["accel_limited"]),
    )


def assumed_loop(
    period_s: float, max_speed: float, max_accel: float, tau_s: float = 0.040
) -> LoopModel:
    """What a controller assumes without identification: the command acts one period
    after the encoder latch, a 40 ms servo, frames as new as their stamps, the drives'
    rated limits."""
    joint = JointModel(period_s, 0.0, tau_s, 0.0, max_speed, 0.0, max_accel, 0.0, False, False)
    return LoopModel((joint,) * 3, 0.0, 0.0, 0.0, identified=False)


def identification_moves(
    period_s: float,
    rated_speed: float,
    *,
    small_fraction: float = 0.15,
    amplitude_rad: float = 0.3,
    min_step_s: float = 0.3,
) -> FloatArray:
    """The commands of the identification steps, one row per cycle, shape (n, 3), rad/s.

    After a pause at rest (drives that are being enabled as the pre-plan starts drop the
    first commands: on the Dynamixel bus that lost motion biased the whole fit), all
    three joints move together, so the platform only moves vertically: first down
    (θ grows) then back up by the same amount, once at ``small_fraction`` of the rated
    speed (the servo's linear range: delay and lag) and once at the rated speed (its
    speed and acceleration limits), with pauses in between for the servo to settle.
    Each step lasts at least ``min_step_s`` and covers at least its amplitude
    (``amplitude_rad``, half of it for the small step), so the full-speed step travels
    about rated_speed × min_step_s: 0.6 rad at 2 rad/s, 0.9 rad at 3 rad/s — a platform
    move of 100-150 mm down from a home on the workspace's top face. On a console the
    safety filter's joint-limit margins still apply to these commands.
    """
    if not (period_s > 0 and rated_speed > 0 and 0 < small_fraction < 1 and amplitude_rad > 0):
        raise ValueError("identification_moves needs positive period, speed and amplitude")
    pause = max(3, math.ceil(0.2 / period_s))
    rows: list[float] = [0.0] * pause
    for speed, amplitude in (
        (small_fraction * rated_speed, 0.5 * amplitude_rad),
        (rated_speed, amplitude_rad),
    ):
        # long enough for a slow servo (τ up to ~80 ms) to settle on the commanded speed
        n = max(3, math.ceil(max(min_step_s, amplitude / speed) / period_s))
        rows += [speed] * n + [0.0] * pause + [-speed] * n + [0.0] * pause
    return np.repeat(np.asarray(rows, dtype=np.float64)[:, None], 3, axis=1)


def simulate_joints(
    t_cmd: ArrayLike,
    cmd: ArrayLike,
    t_out: ArrayLike,
    delay_s: ArrayLike,
    tau_s: ArrayLike,
    max_speed: ArrayLike,
    max_accel: ArrayLike,
) -> FloatArray:
    """Joint angle change (from the first output time) of candidate servo models.

    The model's exact solution (:func:`csm_console.controller.math.prediction.servo_step_batch`, eqs
    P1–P2) from event to event — a command starting to act (t_cmd + delay) or an output
    time — for all candidates at once.

    Args:
        t_cmd: the cycles' encoder-latch times, shape (n,), s (increasing).
        cmd: the command computed in each cycle, shape (n,), rad/s.
        t_out: times to report, shape (m,), s, increasing, within [t_cmd[0], t_cmd[-1]].
        delay_s, tau_s, max_speed, max_accel: candidate parameters, broadcastable to one
            shape (c,) — each candidate is simulated independently (max_accel may be inf).
    Returns:
        Shape (c, m), rad: θ(t_out) − θ(t_out[0]) for each candidate, starting at rest.
    """
    t_cmd_ = np.asarray(t_cmd, dtype=np.float64)
    cmd_ = np.asarray(cmd, dtype=np.float64)
    t_out_ = np.asarray(t_out, dtype=np.float64)
    d, tau, vmax, amax = np.broadcast_arrays(
        *(
            np.atleast_1d(np.asarray(x, dtype=np.float64))
            for x in (delay_s, tau_s, max_speed, max_accel)
        )
    )
    n_c, n, m = d.shape[0], t_cmd_.shape[0], t_out_.shape[0]
    # each candidate's events in time order: command k acts from t_cmd[k] + d (kind k),
    # output j is read at t_out[j] (kind −1 − j); θ is continuous, so ties need no rule
    times = np.concatenate([t_cmd_[None, :] + d[:, None], np.broadcast_to(t_out_, (n_c, m))], 1)
    kinds = np.concatenate([np.arange(n), -1 - np.arange(m)])
    order = np.argsort(times, axis=1, kind="stable")
    times = np.take_along_axis(times, order, axis=1)
    kinds = kinds[order]
    rows = np.arange(n_c)
    omega = np.zeros(n_c)
    theta = np.zeros(n_c)
    active = np.zeros(n_c)
    t_prev = np.full(n_c, float(t_out_[0]))  # at rest until the first output time
    out = np.empty((n_c, m))
    for e in range(n + m):
        te, kind = times[:, e], kinds[:, e]
        dt = np.maximum(te - t_prev, 0.0)
        t_prev = np.maximum(t_prev, te)
        theta, omega = servo_step_batch(
            theta, omega, np.clip(active, -vmax, vmax), dt, tau, amax
        )  # (P1), (P2)
        is_cmd = kind >= 0
        active = np.where(is_cmd, cmd_[np.where(is_cmd, kind, 0)], active)
        reading = ~is_cmd
        out[rows[reading], -1 - kind[reading]] = theta[reading]
    return out


def _parabola_min(x: FloatArray, y: FloatArray, i: int) -> tuple[float, float]:
    """Vertex of the parabola through the grid minimum and its neighbours, and the
    curvature y'' there (0 at the grid's edge)."""
    if i <= 0 or i >= len(x) - 1:
        return float(x[i]), 0.0
    a, b, _ = np.polyfit(x[i - 1 : i + 2], y[i - 1 : i + 2], 2)
    if a <= 0:
        return float(x[i]), 0.0
    return float(np.clip(-b / (2 * a), x[i - 1], x[i + 1])), float(2 * a)


def _sigma(curvature: float, sse_min: float, n: int, span: float) -> float:
    """1-σ of a least-squares parameter from the SSE's curvature: σ² = 2 s² / SSE''."""
    if curvature <= 0 or n < 3:
        return span
    s2 = sse_min / max(n - 3, 1)
    return float(min(span, math.sqrt(2.0 * s2 / curvature)))


def _peak_demand(t: FloatArray, cmd: FloatArray, tau_s: float) -> float:
    """max_k |c_k − ω_k| / τ, rad/s²: the acceleration the servo's unlimited lag
    (eq P2 with no limit) demands as each command starts to act, from rest; ``t`` and
    ``cmd`` shape (n,) (s, rad/s), each command held until the next."""
    omega, peak = 0.0, 0.0
    holds = np.diff(t, append=t[-1])
    for c_k, dt in zip(cmd, holds, strict=True):
        peak = max(peak, abs(float(c_k) - omega))
        _, omega = servo_step(0.0, omega, float(c_k), float(dt), tau_s, math.inf)  # (P2)
    return peak / tau_s


def fit_joint(
    t: ArrayLike,
    theta: ArrayLike,
    cmd: ArrayLike,
    period_s: float,
) -> JointModel:
    """Fit one joint's servo model to its identification steps.

    Args:
        t: encoder-latch times of the cycles, shape (n,), s.
        theta: the joint's encoder readings, shape (n,), rad.
        cmd: the command sent in each cycle, shape (n,), rad/s (as from
            :func:`identification_moves`, or as a safety filter ramped them; the robot
            at rest before the first).
        period_s: the control period, s.
    """
    t_ = np.asarray(t, dtype=np.float64)
    th = np.asarray(theta, dtype=np.float64)
    c = np.asarray(cmd, dtype=np.float64)
    if not (t_.shape == th.shape == c.shape and t_.ndim == 1 and t_.shape[0] >= 10):
        raise ValueError("fit_joint needs ≥ 10 cycles of times, angles and commands")
    if not (np.all(np.isfinite(t_)) and np.all(np.isfinite(th)) and np.all(np.isfinite(c))):
        raise ValueError("fit_joint: NaN or Inf in the identification log")
    y = th - th[0]
    peak = float(np.max(np.abs(c)))
    if peak <= 0:
        raise ValueError("fit_joint: the identification log has no motion")
    # the small steps (linear range) end where the first full-speed command starts
    big = np.flatnonzero(np.abs(c) > 0.6 * peak)
    split = int(big[0]) if big.size else len(c)
    lin = slice(0, split)
    inf = np.inf

    # 1. delay and lag on the small steps, where no limit acts
    d_grid = np.arange(0.0, 3.0 * period_s + 0.04, 0.002)
    tau_grid = np.geomspace(0.004, 0.25, 48)
    D, TAU = (g.ravel() for g in np.meshgrid(d_grid, tau_grid, indexing="ij"))
    sim = simulate_joints(t_[lin], c[lin], t_[lin], D, TAU, inf, inf)
    sse = np.sum((sim - y[lin][None, :]) ** 2, axis=1).reshape(d_grid.size, tau_grid.size)
    i, k = np.unravel_index(int(np.argmin(sse)), sse.shape)
    d_hat = _parabola_min(d_grid, sse[:, k], int(i))[0]
    tau_hat = _parabola_min(tau_grid, sse[i, :], int(k))[0]

    # 2. speed and acceleration limits on the full-speed steps
    full = slice(max(0, split - 1), len(c))
    speed_grid = peak * np.linspace(0.4, 1.04, 33)
    accel_grid = np.geomspace(2.0, 400.0, 48)
    V, A = (g.ravel() for g in np.meshgrid(speed_grid, accel_grid, indexing="ij"))
    yf = y[full] - y[full][0]
    sim = simulate_joints(t_[full], c[full], t_[full], d_hat, tau_hat, V, A)
    sse2 = np.sum((sim - yf[None, :]) ** 2, axis=1).reshape(speed_grid.size, accel_grid.size)
    iv, ia = np.unravel_index(int(np.argmin(sse2)), sse2.shape)
    speed_limited = bool(speed_grid[iv] < 0.97 * peak)
    v_hat = _parabola_min(speed_grid, sse2[:, ia], int(iv))[0] if speed_limited else peak
    # the largest acceleration the unlimited lag needed for these commands (peak / τ
    # for a step from rest; less where a safety filter ramped the steps): a limit that
    # fits above 90 % of it was not reached, and the fit cannot tell it
    demand = _peak_demand(t_, c, tau_hat)
    accel_limited = bool(accel_grid[ia] < 0.9 * demand)
    if accel_limited:
        a_hat = math.exp(_parabola_min(np.log(accel_grid), sse2[iv, :], int(ia))[0])
    else:
        a_hat = demand
    # 3. delay and lag again, on every step with those limits: where the acceleration
    # limit holds the speed rises at a_max whatever τ, which pins the delay
    sim = simulate_joints(t_, c, t_, D, TAU, speed_grid[iv], accel_grid[ia])
    sse3 = np.sum((sim - y[None, :]) ** 2, axis=1).reshape(d_grid.size, tau_grid.size)
    i, k = np.unravel_index(int(np.argmin(sse3)), sse3.shape)
    d1, tau1 = d_hat, tau_hat
    d_hat = _parabola_min(d_grid, sse3[:, k], int(i))[0]
    tau_hat = _parabola_min(tau_grid, sse3[i, :], int(k))[0]
    # 4. all of them at once by least squares from there: the grids' steps (12 % in a)
    # and the stages' fixed values bias each parameter a little; σ from the covariance
    bounds = {
        "d": (0.0, float(d_grid[-1])),
        "tau": (float(tau_grid[0]), float(tau_grid[-1])),
        "v": (float(speed_grid[0]), float(speed_grid[-1])),
        "a": (float(accel_grid[0]), float(accel_grid[-1])),
    }
    start = {"d": max(0.0, d_hat), "tau": tau_hat, "v": v_hat, "a": a_hat}
    free = ["d", "tau"] + ["v"] * speed_limited + ["a"] * accel_limited
    est, sig = _refine(t_, c, y, start, free, bounds)
    if accel_limited and est["a"] >= 0.9 * _peak_demand(t_, c, est["tau"]):
        # the joint fit moved the limit to where it hardly acts (and its σ spans the
        # bounds): not reached after all. Fit again without it; what the commands
        # demanded is its lower bound
        accel_limited = False
        without = [name for name in free if name != "a"]
        est, sig = _refine(t_, c, y, {**start, "a": math.inf}, without, bounds)
        est["a"] = _peak_demand(t_, c, est["tau"])
    # the noise's share and the model's: how far the small steps alone put them
    d_sig = math.hypot(sig["d"], d1 - est["d"])
    tau_sig = math.hypot(sig["tau"], tau1 - est["tau"])
    return JointModel(
        delay_s=est["d"],
        delay_sigma_s=d_sig,
        tau_s=est["tau"],
        tau_sigma_s=tau_sig,
        max_speed=est["v"],
        max_speed_sigma=sig.get("v", 0.0),
        max_accel=est["a"],
        max_accel_sigma=sig.get("a", 0.0),
        speed_limited=speed_limited,
        accel_limited=accel_limited,
    )


def _refine(
    t: FloatArray,
    c: FloatArray,
    y: FloatArray,
    start: dict[str, float],
    free: list[str],
    bounds: dict[str, tuple[float, float]],
) -> tuple[dict[str, float], dict[str, float]]:
    """Least-squares fit of the servo model's ``free`` parameters (of d, tau, v, a: s,
    s, rad/s, rad/s²) to the angle changes y (shape (n,), rad) from ``start``, within
    ``bounds``. Returns (estimates, 1-σ of the free ones from s²(JᵀJ)⁻¹)."""

    def model(ps: FloatArray) -> FloatArray:
        """Angle changes of candidate parameter rows ps (shape (k, len(free)))."""
        full = {name: np.full(ps.shape[0], start[name]) for name in start}
        for j, name in enumerate(free):
            full[name] = ps[:, j]
        return simulate_joints(t, c, t, full["d"], full["tau"], full["v"], full["a"])

    lo = np.array([bounds[n][0] for n in free])
    hi = np.array([bounds[n][1] for n in free])
    h = (
        1e-6
        * np.maximum(hi - lo, 1.0)
        * np.array([1e-1 if n in ("d", "tau") else 1.0 for n in free])
    )

    def jac(p: FloatArray) -> FloatArray:
        """Central differences, every perturbed model in one batch."""
        steps = np.diag(h)
        rows = model(np.concatenate([p + steps, p - steps]))
        out: FloatArray = ((rows[: len(p)] - rows[len(p) :]) / (2.0 * h[:, None])).T
        return out

    p0 = np.clip([start[n] for n in free], lo, hi)
    fit = least_squares(lambda p: model(p[None, :])[0] - y, p0, jac=jac, bounds=(lo, hi))
    est = dict(start)
    est.update({name: float(v) for name, v in zip(free, fit.x, strict=True)})
    dof = max(len(y) - len(free), 1)
    s2 = 2.0 * float(fit.cost) / dof
    try:
        cov = s2 * np.linalg.inv(fit.jac.T @ fit.jac)
        sig = {name: float(math.sqrt(max(cov[j, j], 0.0))) for j, name in enumerate(free)}
    except np.linalg.LinAlgError:
        sig = {name: float(hi[j] - lo[j]) for j, name in enumerate(free)}
    return est, sig


def fit_camera_latency(
    angles: tuple[FloatArray, FloatArray],
    stamps: ArrayLike,
    uv: ArrayLike,
    Ps: Sequence[ArrayLike],
    geom: DeltaGeometry,
    *,
    max_latency_s: float = 0.15,
) -> tuple[float, float]:
    """How much older each frame is than its stamp, s, with its 1-σ.

    The disc's measured image motion between consecutive frames is compared with the
    motion the joints predict (nominal FK of their angles, projected through the view
    parameters) at the frames' stamps shifted by a lag; the lag that fits best is the
    latency. Differences cancel the model's static offset.

    Args:
        angles: the joints between the encoder readings, (times, shape (m,), s; angles,
            shape (m, 3), rad), from :func:`angles_between` — a straight line between
            readings 48 ms apart runs ahead of a joint changing speed and put the
            latency ~1 ms low.
        stamps: each cycle's frame stamp, shape (n,), s.
        uv: the disc in every camera, shape (n, n_cams, 2), px (NaN where not seen).
        Ps: view parameters, one (3, 4) per camera.
    """
    t_in, th_in = (np.asarray(x, dtype=np.float64) for x in angles)
    st = np.asarray(stamps, dtype=np.float64)
    uv_ = np.asarray(uv, dtype=np.float64)
    n = st.shape[0]
    if th_in.shape != (t_in.shape[0], 3) or st.ndim != 1 or uv_.shape[:1] != (n,):
        raise ValueError("fit_camera_latency: inconsistent log shapes")
    meas = uv_.reshape(n, -1)
    d_meas = np.diff(meas, axis=0)
    ok = np.all(np.isfinite(d_meas), axis=1) & (np.max(np.abs(d_meas), axis=1) > 0.5)
    if int(ok.sum()) < 5:
        raise ValueError("fit_camera_latency: too few frames with disc motion")
    lags = np.arange(-0.02, max_latency_s + 1e-9, 0.002)
    sse = np.empty(lags.size)
    for j, lag in enumerate(lags):
        tq = np.clip(st - lag, t_in[0], t_in[-1])
        th_q = np.stack([np.interp(tq, t_in, th_in[:, i]) for i in range(3)], axis=-1)
        X = forward_kinematics_batch(th_q, geom)
        model = np.concatenate([project(P, X) for P in Ps], axis=1)
        r = np.diff(model, axis=0)[ok] - d_meas[ok]
        sse[j] = float(np.sum(r * r))
    i = int(np.argmin(sse))
    lag_hat, curv = _parabola_min(lags, sse, i)
    sigma = _sigma(curv, float(sse[i]), int(ok.sum()) * meas.shape[1], max_latency_s)
    return lag_hat, sigma


def angles_between(
    t: FloatArray,
    theta: FloatArray,
    cmd: FloatArray,
    joints: Sequence[JointModel],
    dt: float = 1e-3,
) -> tuple[FloatArray, FloatArray]:
    """The joint angles every ``dt`` (s) between the encoder readings, by the fitted
    servo models: from each reading, the reading plus the model's motion since it.

    Args:
        t: encoder-latch times, shape (n,), s; theta: readings, shape (n, 3), rad;
        cmd: the commands, shape (n, 3), rad/s; joints: the three fitted models.
    Returns:
        (times, shape (m,), s; angles, shape (m, 3), rad).
    """
    grid = np.arange(float(t[0]), float(t[-1]) + 0.5 * dt, dt)
    k = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 1)
    out = np.empty((grid.shape[0], 3))
    for i, j in enumerate(joints):
        args = (j.delay_s, j.tau_s, j.max_speed, j.max_accel)
        motion = simulate_joints(t, cmd[:, i], grid, *args)[0]
        out[:, i] = theta[k, i] + motion - np.interp(t, grid, motion)[k]
    return grid, out


def identify_loop(
    t: ArrayLike,
    theta: ArrayLike,
    cmd: ArrayLike,
    stamps: ArrayLike,
    uv: ArrayLike,
    Ps: Sequence[ArrayLike],
    geom: DeltaGeometry,
    period_s: float,
) -> LoopModel:
    """The whole loop from the identification steps' log (see :func:`fit_joint` and
    :func:`fit_camera_latency` for the arrays; ``cmd`` has shape (n, 3))."""
    th = np.asarray(theta, dtype=np.float64)
    c = np.asarray(cmd, dtype=np.float64)
    t_ = np.asarray(t, dtype=np.float64)
    joints = tuple(fit_joint(t_, th[:, i], c[:, i], period_s) for i in range(3))
    angles = angles_between(t_, th, c, joints)
    lag, lag_sigma = fit_camera_latency(angles, stamps, uv, Ps, geom)
    offset = float(np.mean(np.asarray(stamps, dtype=np.float64) - t_))
    return LoopModel(joints, lag, lag_sigma, offset, identified=True, cycles=int(t_.shape[0]))
