"""LCM-CSM camera-space model: view parameters, projection, J_csm, triangulation.

Paper §3–5; docs/math.md §2, §3 and §6. Per camera, 11 view parameters P (3 × 4, p34 = 1)
map a base-frame point X (mm) to pixels (u, v), eq (9): ρ·[u, v, 1]ᵀ = P·[X, 1]ᵀ.
Pixel coordinates start at the image's top-left corner.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray

__all__ = [
    "CameraPose",
    "DegenerateSamplesError",
    "JacobianMode",
    "ViewParameterEstimator",
    "camera_pose_from_view_parameters",
    "csm_jacobian",
    "epipolar_line",
    "fit_view_parameters",
    "fundamental_matrix",
    "pinv_solve",
    "project",
    "project_views",
    "sample_weights",
    "triangulate",
]

JacobianMode = Literal["paper", "exact"]

MIN_SAMPLES = 6


class DegenerateSamplesError(ValueError):
    """Samples that cannot determine the view parameters (too few, coplanar, …)."""


def _as_finite(x: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or Inf")
    return arr


def _check_view_parameters(P: ArrayLike, name: str = "P") -> FloatArray:
    arr = _as_finite(P, name)
    if arr.shape != (3, 4):
        raise ValueError(f"{name} must have shape (3, 4); got {arr.shape}")
    return arr


def _similarity_normalisation(points: FloatArray, target_rms: float) -> FloatArray:
    """Hartley normalisation: (d+1)×(d+1) T that centres ``points`` (N, d) and scales
    them to an RMS distance of ``target_rms`` from the origin."""
    d = points.shape[1]
    centre = points.mean(axis=0)
    rms = float(np.sqrt(np.mean(np.sum((points - centre) ** 2, axis=1))))
    if rms <= 0.0:
        raise DegenerateSamplesError("all samples coincide")
    s = target_rms / rms
    T = np.eye(d + 1)
    T[:d, :d] *= s
    T[:d, d] = -s * centre
    return T


def fit_view_parameters(
    X: ArrayLike, uv: ArrayLike, weights: ArrayLike | None = None
) -> FloatArray:
    """Estimate one camera's view parameters by (weighted) linear least squares.

    Implements eq (12)–(16): rows [x y z 1 0 0 0 0 −ux −uy −uz]·p = u and
    [0 0 0 0 x y z 1 −vx −vy −vz]·p = v, each scaled by √w_i, solved with
    ``numpy.linalg.lstsq`` after Hartley normalisation of the 3D points and the pixels.
    The residual of eq (12) is ρ·(reprojection error). In normalised coordinates the
    scale is fixed at the samples' centroid instead of the base origin, which rescales
    that residual by 1/ρ(centroid): the same algebraic error, better conditioned.

    Args:
        X: sample positions, shape (N, 3), mm, base frame; N ≥ 6, not all on one plane.
        uv: their image points, shape (N, 2), px.
        weights: per-sample weights w_i ≥ 0, shape (N,) (eq 17); None for eq (14).
    Returns:
        P, shape (3, 4), with P[2, 3] = 1.
    Raises:
        DegenerateSamplesError: fewer than 6 (positively weighted) samples, coplanar
            samples, or a rank-deficient system.
        ValueError: wrong shapes, NaN / Inf, negative weights.
    """
    X_ = _as_finite(X, "X")
    uv_ = _as_finite(uv, "uv")
    if X_.ndim != 2 or X_.shape[1] != 3:
        raise ValueError(f"X must have shape (N, 3); got {X_.shape}")
    if uv_.shape != (X_.shape[0], 2):
        raise ValueError(f"uv must have shape ({X_.shape[0]}, 2) to match X; got {uv_.shape}")
    if weights is None:
        w = np.ones(X_.shape[0])
    else:
        w = _as_finite(weights, "weights")
        if w.shape != (X_.shape[0],):
            raise ValueError(f"weights must have shape ({X_.shape[0]},); got {w.shape}")
        if np.any(w < 0.0):
            raise ValueError("weights must be non-negative")
        keep = w > 0.0
        X_, uv_, w = X_[keep], uv_[keep], w[keep]
    n = X_.shape[0]
    if n < MIN_SAMPLES:
        raise DegenerateSamplesError(
            f"need at least {MIN_SAMPLES} samples with positive "
            f"weight to fit 11 view parameters; got {n}"
        )
    return _NormalisedSystem(X_, uv_).solve(w)


class _NormalisedSystem:
    """Eq (12)'s rows for a fixed set of samples in Hartley-normalised coordinates.

    The rows do not depend on the weights, so a re-fit with new eq (17) weights only
    rescales them and solves: this is what makes the per-cycle re-estimation cheap.
    """

    def __init__(self, X: FloatArray, uv: FloatArray) -> None:
        n = X.shape[0]
        self.T3 = _similarity_normalisation(X, np.sqrt(3.0))
        self.T2 = _similarity_normalisation(uv, np.sqrt(2.0))
        Xn = X @ self.T3[:3, :3].T + self.T3[:3, 3]
        uvn = uv @ self.T2[:2, :2].T + self.T2[:2, 2]
        sv_points = np.linalg.svd(Xn - Xn.mean(axis=0), compute_uv=False)
        if sv_points[-1] < 1e-6 * sv_points[0]:
            raise DegenerateSamplesError(
                "the samples lie on one plane (or a line): 3D samples spanning a volume are needed"
            )
        # eq (12), stacked as in eq (10): u rows then v rows of each sample.
        ones, zeros = np.ones((n, 1)), np.zeros((n, 4))
        Xh = np.hstack([Xn, ones])
        self.A = np.empty((2 * n, 11))
        self.A[0::2] = np.hstack([Xh, zeros, -uvn[:, :1] * Xn])
        self.A[1::2] = np.hstack([zeros, Xh, -uvn[:, 1:] * Xn])
        self.Y = uvn.reshape(-1)
        self._T2_inv = np.linalg.inv(self.T2)

    def solve(self, w: FloatArray) -> FloatArray:
        """P for per-sample weights ``w`` (shape (N,), all > 0)."""
        sqrt_w = np.repeat(np.sqrt(w), 2)
        # eq (16) via √W-scaled rows: P̂ = argmin ‖√W (A p − Y)‖ (lstsq, never the
        # normal equations, which square the condition number)
        p, _, rank, sv = np.linalg.lstsq(self.A * sqrt_w[:, None], self.Y * sqrt_w, rcond=None)
        if rank < 11 or sv[-1] < 1e-10 * sv[0]:
            raise DegenerateSamplesError(
                f"the samples do not determine the view parameters (rank {rank} of 11)"
            )
        Pn = np.empty((3, 4))
        Pn.flat[:11] = p
        Pn[2, 3] = 1.0
        # Undo the normalisation: uvn = T2·uv and Xn = T3·X, so P = T2⁻¹ Pn T3.
        P = self._T2_inv @ (Pn @ self.T3)
        if abs(P[2, 3]) < 1e-12 * np.abs(P).max():
            raise DegenerateSamplesError(
                "the fitted camera has p34 = 0 (the base origin lies on "
                "its principal plane); p34 = 1 cannot be imposed"
            )
        result: FloatArray = P / P[2, 3]
        return result


def project(P: ArrayLike, X: ArrayLike) -> FloatArray:
    """Project base-frame points with view parameters, eq (9).

    Args:
        P: shape (3, 4).
        X: shape (3,) or (N, 3), mm, base frame.
    Returns:
        (u, v), shape (2,) or (N, 2), px.
    Raises:
        ValueError: NaN / Inf, wrong shapes, or a point on the camera's principal plane
            (ρ = 0).
    """
    P_ = _check_view_parameters(P)
    X_ = _as_finite(X, "X")
    if X_.shape[-1:] != (3,) or X_.ndim > 2:
        raise ValueError(f"X must have shape (3,) or (N, 3); got {X_.shape}")
    h = X_ @ P_[:, :3].T + P_[:, 3]
    rho = h[..., 2:3]
    if np.any(np.abs(rho) < 1e-12):
        raise ValueError("a point lies on the camera's principal plane (ρ = 0)")
    uv: FloatArray = h[..., :2] / rho
    return uv


def project_views(Ps: Sequence[ArrayLike], X: ArrayLike) -> FloatArray:
    """One base-frame point X (shape (3,), mm) in N views: s = [u¹ v¹ u² v² …], shape
    (2N,), px — :func:`project` for every camera in one go (the control cycle's s of
    the nominal FK).

    Raises:
        ValueError: as :func:`project`.
    """
    P = _stack_views(Ps, min_views=1)
    X_ = _as_finite(X, "X")
    if X_.shape != (3,):
        raise ValueError(f"X must have shape (3,); got {X_.shape}")
    h = P[:, :, :3] @ X_ + P[:, :, 3]  # (N, 3): ρ·[u, v, 1] per camera
    rho = h[:, 2:]
    if not (np.abs(rho) >= 1e-12).all():
        raise ValueError("a point lies on the camera's principal plane (ρ = 0)")
    uv: FloatArray = (h[:, :2] / rho).reshape(-1)
    return uv


def sample_weights(
    uv_samples: ArrayLike, uv_target: ArrayLike, *, l_min: float = 1.0, k: float = 1.0
) -> FloatArray:
    """Eq (17): w_i = k / l_i, l_i = max(‖uv_i − uv_target‖, l_min) in pixels.

    Args:
        uv_samples: pre-plan samples' image points in one camera, shape (N, 2), px.
        uv_target: the point of interest in that camera, shape (2,), px.
        l_min: clamp on the distance, px (> 0).
        k: numerator (> 0); it cancels out of eq (16).
    Returns:
        Weights, shape (N,).
    """
    S = _as_finite(uv_samples, "uv_samples")
    t = _as_finite(uv_target, "uv_target")
    if S.ndim != 2 or S.shape[1] != 2:
        raise ValueError(f"uv_samples must have shape (N, 2); got {S.shape}")
    if t.shape != (2,):
        raise ValueError(f"uv_target must have shape (2,); got {t.shape}")
    if not (np.isfinite(l_min) and l_min > 0.0 and np.isfinite(k) and k > 0.0):
        raise ValueError(f"l_min and k must be positive and finite; got {l_min}, {k}")
    return _weights(S, float(t[0]), float(t[1]), l_min, k)


def _weights(S: FloatArray, u: float, v: float, l_min: float, k: float = 1.0) -> FloatArray:
    """Eq (17) for validated samples S (N, 2) and target (u, v), px."""
    du, dv = S[:, 0] - u, S[:, 1] - v
    l_i = np.sqrt(du * du + dv * dv)
    np.maximum(l_i, l_min, out=l_i)
    w: FloatArray = k / l_i
    return w


def pinv_solve(A: FloatArray, b: FloatArray, rcond: float = 1e-15) -> FloatArray:
    """A⁺ b for a (M, N) matrix A and b of shape (M,) or (M, K): the same SVD and
    cut-off as ``numpy.linalg.pinv(A, rcond)`` (singular values ≤ rcond·σ_max count as
    zero), without forming A⁺ — a third of pinv's cost on the cycle's 4 × 3 systems."""
    u, sv, vt = np.linalg.svd(A, full_matrices=False)
    ub = u.T @ b
    if sv[-1] > rcond * sv[0]:  # full rank, the usual case: nothing to cut
        out: FloatArray = vt.T @ (ub / (sv[:, None] if ub.ndim > 1 else sv))
        return out
    large = sv > rcond * sv[0]
    inv = np.divide(1.0, sv, where=large, out=np.zeros_like(sv))
    out = vt.T @ (inv[:, None] * ub if ub.ndim > 1 else inv * ub)
    return out


def _stack_views(Ps: Sequence[ArrayLike], min_views: int = 2) -> FloatArray:
    try:  # the common case in one go: N finite (3, 4) arrays
        arr = np.array(Ps, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if arr.ndim != 3 or arr.shape[1:] != (3, 4) or not np.isfinite(arr).all():
        # name the offending one
        arr = np.stack([_check_view_parameters(P, f"Ps[{i}]") for i, P in enumerate(Ps)])
    if arr.shape[0] < min_views:
        raise ValueError(f"need at least {min_views} cameras; got {arr.shape[0]}")
    return arr


def csm_jacobian(Ps: Sequence[ArrayLike], X: ArrayLike, mode: JacobianMode = "exact") -> FloatArray:
    """Velocity CSM matrix J_csm, shape (2N, 3), px/mm: ṡ = J_csm ẋ (eq 20).

    Camera c contributes rows 2c and 2c + 1.

    Args:
        Ps: N ≥ 2 view parameter matrices, each shape (3, 4).
        X: the point where the derivative is taken, shape (3,), mm, base frame
            (unused in ``"paper"`` mode).
        mode: ``"paper"`` stacks the constant blocks [p11 p12 p13; p21 p22 p23] of
            eq (21); ``"exact"`` is the derivative of eq (9) at X,
            (P[0:2, 0:3] − [u, v]ᵀ P[2, 0:3]) / ρ.
    """
    P = _stack_views(Ps)
    if mode == "paper":
        # eq (21), with its superscripts corrected (docs/math.md §3)
        return P[:, :2, :3].reshape(-1, 3)
    if mode != "exact":
        raise ValueError(f"mode must be 'paper' or 'exact'; got {mode!r}")
    X_ = _as_finite(X, "X")
    if X_.shape != (3,):
        raise ValueError(f"X must have shape (3,); got {X_.shape}")
    # In plain floats (it runs every cycle, on 2 × 12 numbers): per camera ρ·[u, v, 1]
    # = P·[X, 1], and its rows (p_1 − u·p_3) / ρ and (p_2 − v·p_3) / ρ (first 3 columns).
    x, y, z = X_.tolist()
    rows = []
    for p1, p2, p3 in P.tolist():
        rho = p3[0] * x + p3[1] * y + p3[2] * z + p3[3]
        if abs(rho) < 1e-12:
            raise ValueError("X lies on a camera's principal plane (ρ = 0)")
        for p in (p1, p2):
            coord = (p[0] * x + p[1] * y + p[2] * z + p[3]) / rho  # u or v
            rows.append([(p[k] - coord * p3[k]) / rho for k in range(3)])
    return np.array(rows)


def triangulate(
    Ps: Sequence[ArrayLike], uvs: ArrayLike, *, max_condition: float = 1e8
) -> FloatArray:
    """Recover base-frame points from their image points in N ≥ 2 cameras (eq 27,
    corrected: docs/math.md §6).

    Per camera: (p1 − u·p3)·X = u·p34 − p14 and (p2 − v·p3)·X = v·p34 − p24, solved by
    least squares.

    Args:
        Ps: N view parameter matrices, each shape (3, 4).
        uvs: image points, shape (N, 2) for one point or (N, M, 2) for M points, px.
        max_condition: a system worse conditioned than this (parallel rays) raises.
    Returns:
        Shape (3,) or (M, 3), mm, base frame.
    """
    P = _stack_views(Ps)
    uv = _as_finite(uvs, "uvs")
    single = uv.ndim == 2
    if single:
        uv = uv[:, None, :]
    if uv.ndim != 3 or uv.shape[0] != P.shape[0] or uv.shape[2] != 2:
        raise ValueError(
            f"uvs must have shape ({P.shape[0]}, 2) or ({P.shape[0]}, M, 2); got {np.shape(uvs)}"
        )
    u = uv[..., 0][..., None]  # (N, M, 1)
    v = uv[..., 1][..., None]
    p1, p2, p3 = (P[:, None, i, :] for i in range(3))  # each (N, 1, 4)
    rows_u = p1 - u * p3  # (N, M, 4)
    rows_v = p2 - v * p3
    # (M, 2N, 4): [A | −b] per point
    rows = np.concatenate([rows_u, rows_v], axis=0).transpose(1, 0, 2)
    A, b = rows[..., :3], -rows[..., 3]
    # One SVD for both the condition number and the least-squares solution (what
    # numpy.linalg.cond and pinv would each compute): σ_min ≥ σ_max / max_condition
    # leaves pinv's cut-off nothing to cut.
    u, sv, vt = np.linalg.svd(A, full_matrices=False)
    if not np.all(sv[..., 0] <= max_condition * sv[..., -1]):  # cond(A) ≤ max_condition
        raise ValueError(
            "triangulation is ill-conditioned: the cameras' rays are (nearly) parallel"
        )
    ub = np.einsum("mji,mj->mi", u, b) / sv  # Σ⁻¹ Uᵀ b per point
    out: FloatArray = np.einsum("mji,mj->mi", vt, ub)  # V Σ⁻¹ Uᵀ b
    return out[0] if single else out


def fundamental_matrix(P_from: ArrayLike, P_to: ArrayLike) -> FloatArray:
    """The fundamental matrix F of two views: a point x in ``P_from``'s image lies on the
    line F·x in ``P_to``'s image (Hartley & Zisserman eq 9.1: F = [e']ₓ P' P⁺).

    Args:
        P_from, P_to: view parameters, each shape (3, 4).
    Returns:
        Shape (3, 3), scaled to unit Frobenius norm.
    """
    P1 = _check_view_parameters(P_from, "P_from")
    P2 = _check_view_parameters(P_to, "P_to")
    # the first camera's centre: the null vector of P1
    C = np.linalg.svd(P1)[2][-1]
    e2 = P2 @ C  # the epipole in the second image
    e2_cross = np.array([[0.0, -e2[2], e2[1]], [e2[2], 0.0, -e2[0]], [-e2[1], e2[0], 0.0]])
    F: FloatArray = e2_cross @ P2 @ np.linalg.pinv(P1)
    return F / np.linalg.norm(F)


def epipolar_line(F: ArrayLike, uv: ArrayLike) -> FloatArray:
    """The epipolar line of image point ``uv`` (shape (2,), px) in the other view.

    Returns:
        (a, b, c) with a² + b² = 1, so that a·u + b·v + c is the signed distance in px
        of a point (u, v) of the other image from the line. Shape (3,).
    """
    x = _as_finite(uv, "uv")
    if x.shape != (2,):
        raise ValueError(f"uv must have shape (2,); got {x.shape}")
    line: FloatArray = np.asarray(F, dtype=np.float64) @ np.array([x[0], x[1], 1.0])
    norm = math.hypot(line[0], line[1])
    if not norm > 0:
        raise ValueError("the point is the epipole: its epipolar line is undefined")
    return line / norm


class ViewParameterEstimator:
    """One camera's pre-plan samples, re-fitted with eq (17) weights per target.

    Args:
        X: pre-plan sample positions, shape (N, 3), mm, base frame (nominal FK of the
            encoder readings).
        uv: their detected image points in this camera, shape (N, 2), px.
        l_min: clamp of eq (17)'s distance, px.
        weighted: False gives the unweighted fit of eq (14) for every target.
        refit_px: re-fit only when the target moved more than this, px (0 = any move;
            eq (17)'s weights hardly change over a fraction of l_min).
    """

    def __init__(
        self,
        X: ArrayLike,
        uv: ArrayLike,
        *,
        l_min: float = 1.0,
        weighted: bool = True,
        refit_px: float = 0.0,
    ) -> None:
        self.X = _as_finite(X, "X").copy()
        self.uv = _as_finite(uv, "uv").copy()
        self.l_min = float(l_min)
        self.weighted = weighted
        if not (np.isfinite(refit_px) and refit_px >= 0.0):
            raise ValueError(f"refit_px must be ≥ 0; got {refit_px}")
        self.refit_px = float(refit_px)
        self.global_P = fit_view_parameters(self.X, self.uv)  # validates shapes too
        self._system = _NormalisedSystem(self.X, self.uv)
        self._last_target: tuple[float, float] | None = None
        self._last_P = self.global_P

    def fit(self, uv_target: ArrayLike | None) -> FloatArray:
        """View parameters for a point of interest at ``uv_target`` (shape (2,), px).

        The fit is redone only when the target moved (paper §5.4) by more than
        ``refit_px`` since the last fit; ``None`` returns the unweighted global fit.
        """
        if uv_target is None or not self.weighted:
            return self.global_P
        t = _as_finite(uv_target, "uv_target")
        if t.shape != (2,):
            raise ValueError(f"uv_target must have shape (2,); got {t.shape}")
        u, v = float(t[0]), float(t[1])
        if self._last_target is not None:
            last_u, last_v = self._last_target
            if (u == last_u and v == last_v) or math.hypot(u - last_u, v - last_v) < self.refit_px:
                return self._last_P
        self._last_P = self._system.solve(_weights(self.uv, u, v, self.l_min))
        self._last_target = (u, v)
        return self._last_P


# Camera poses: where a fitted camera sits, for drawing it


@dataclass(frozen=True)
class CameraPose:
    """Where a camera sits and what it sees, for drawing its frustum.

    Attributes:
        position: optical centre, shape (3,), mm, base frame.
        R_base_to_cam: rotation base → camera, shape (3, 3); rows are the camera's x
            (right), y (down) and z (forward) axes in the base frame.
        fov_y_rad: vertical field of view, rad.
        aspect: tan(fov_x/2) / tan(fov_y/2) (image width over height for square pixels).
        name: label, e.g. "cam0".
    """

    position: FloatArray
    R_base_to_cam: FloatArray
    fov_y_rad: float
    aspect: float
    name: str

    def __post_init__(self) -> None:
        position = np.asarray(self.position, dtype=np.float64).reshape(3)
        R = np.asarray(self.R_base_to_cam, dtype=np.float64).reshape(3, 3)
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(R))):
            raise ValueError(f"CameraPose {self.name!r} has non-finite values")
        if np.max(np.abs(R @ R.T - np.eye(3))) > 1e-6 or np.linalg.det(R) < 0:
            raise ValueError(f"CameraPose {self.name!r}: R_base_to_cam is not a rotation")
        if not (0.0 < self.fov_y_rad < math.pi and self.aspect > 0.0):
            raise ValueError(
                f"CameraPose {self.name!r}: fov_y_rad={self.fov_y_rad}, aspect={self.aspect}"
            )
        object.__setattr__(self, "position", position)
        object.__setattr__(self, "R_base_to_cam", R)

    @property
    def forward(self) -> FloatArray:
        """The optical axis (camera +z), shape (3,), unit, base frame."""
        axis: FloatArray = self.R_base_to_cam[2].copy()
        return axis


def _rq(M: FloatArray) -> tuple[FloatArray, FloatArray]:
    """M = K·R with K upper triangular and R orthogonal (the signs of K's diagonal are
    free), from numpy's QR of the row-reversed transpose.

    Args:
        M: shape (3, 3).
    Returns:
        (K, R), each shape (3, 3).
    """
    J = np.eye(3)[::-1]  # the exchange matrix: J·J = I
    Q, U = np.linalg.qr((J @ M).T)
    return J @ U.T @ J, J @ Q.T


def camera_pose_from_view_parameters(
    P: ArrayLike,
    width: int,
    height: int,
    name: str,
    *,
    toward_mm: ArrayLike | None = None,
) -> CameraPose:
    """Estimate a camera pose from fitted view parameters (a projective 3×4 camera).

    The LCM view parameters are only a projective camera fitted to pre-plan samples, so
    the pose is an estimate: ``cv2.decomposeProjectionMatrix`` splits P ≃ K·[R | −R·C]
    into intrinsics K and rotation R (an RQ decomposition of M = P[:, :3]), and the
    centre C solves M·C = −p4.
    P is defined up to scale, sign included; the sign is fixed so that det(M) > 0, the
    only choice for which K has a positive diagonal *and* R is a proper rotation, and
    then points in front of the camera have positive depth. The principal point and
    skew are ignored (the frustum is drawn symmetric).

    Args:
        P: view parameters, shape (3, 4), base frame in mm → image px.
        width, height: image size, px.
        name: label for the frustum.
        toward_mm: optionally a point the camera must see, shape (3,), mm, base frame
            (e.g. the workspace centre).
    Returns:
        The estimated pose, position in mm, base frame.
    Raises:
        ValueError: P is not a finite projective camera (singular M), or ``toward_mm``
            lies behind it.
    """
    P_ = np.asarray(P, dtype=np.float64)
    if P_.shape != (3, 4) or not np.all(np.isfinite(P_)):
        raise ValueError(f"view parameters must be a finite (3, 4) matrix; got {P_.shape}")
    M = P_[:, :3]
    det = float(np.linalg.det(M))
    if abs(det) < 1e-12 * float(np.linalg.norm(M)) ** 3:
        raise ValueError("view parameters are singular (not a finite projective camera)")
    P_ = P_ if det > 0 else -P_
    K, R = _rq(P_[:, :3])
    # RQ leaves the signs of K's diagonal free: move them into R (K·R = (K·D)·(D·R)).
    D = np.diag(np.sign(np.diag(K)))
    K, R = K @ D, D @ R
    # The centre from M·C = −p4: more accurate than dehomogenising OpenCV's 4-vector.
    C = np.asarray(np.linalg.solve(P_[:, :3], -P_[:, 3]), dtype=np.float64)
    if toward_mm is not None:
        depth = float(R[2] @ (np.asarray(toward_mm, dtype=np.float64) - C))
        if depth <= 0:
            raise ValueError(f"view parameters put {toward_mm!r} behind camera {name!r}")
    fx, fy = K[0, 0] / K[2, 2], K[1, 1] / K[2, 2]
    return CameraPose(
        position=C,
        R_base_to_cam=R,
        fov_y_rad=2.0 * math.atan(0.5 * height / fy),
        aspect=(width / fx) / (height / fy),
        name=name,
    )
