"""Delta robot kinematics (paper §2; docs/math.md §1).

Pure functions on numpy arrays. World frame = robot base frame: origin at the centre
of the fixed platform, z up, so the workspace lies at z < 0. Lengths in mm, angles in
rad. Every function has a vectorised form over a leading batch axis (``*_batch``)
because the pre-plan and the simulator evaluate many poses at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray

__all__ = [
    "DeltaGeometry",
    "SingularConfigurationError",
    "UnreachableError",
    "arm_joint_positions",
    "as_point",
    "condition_number",
    "elbow_positions",
    "forward_kinematics",
    "forward_kinematics_batch",
    "inverse_jacobian",
    "inverse_kinematics",
    "inverse_kinematics_batch",
    "jacobians",
    "parallelogram_segments",
]


def as_point(x: ArrayLike) -> tuple[float, float, float]:
    """Three numbers as a plain tuple (for frozen dataclass fields), e.g. a point in mm."""
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"expected 3 numbers; got shape {np.shape(x)}")
    return float(a[0]), float(a[1]), float(a[2])


class UnreachableError(ValueError):
    """A Cartesian point (or a joint vector) that the robot cannot assemble."""


class SingularConfigurationError(ValueError):
    """A configuration where J_q or J_x is (numerically) singular."""


def _finite_array(x: ArrayLike, shape_tail: tuple[int, ...], name: str) -> FloatArray:
    """Return ``x`` as float64 with a trailing shape of ``shape_tail``, all finite."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape[arr.ndim - len(shape_tail) :] != shape_tail or arr.ndim < len(shape_tail):
        raise ValueError(
            f"{name} must have shape (..., {', '.join(map(str, shape_tail))}); got {arr.shape}"
        )
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or Inf: {arr!r}")
    return arr


@dataclass(frozen=True)
class DeltaGeometry:
    """Geometric parameters of a Delta robot and its workspace box.

    Attributes:
        R: fixed-platform radius, mm.
        r: mobile-platform radius, mm.
        L1: actuated (upper) link length, mm.
        L2: parallelogram (lower) link length, mm.
        alpha: arm angles α_i about the base z axis, rad, shape (3,).
        workspace_center: centre of the workspace box, shape (3,), mm, base frame.
        workspace_size: edge lengths (l, w, h) of the workspace box, shape (3,), mm.

    The defaults are the nominal model of docs/math.md §1 (the PARALLIX LKF-2040's own
    values are not published). Construction fails with ``ValueError`` unless every
    length is positive and the whole workspace box is reachable.
    """

    R: float = 150.0
    r: float = 40.0
    L1: float = 200.0
    L2: float = 400.0
    alpha: tuple[float, float, float] = (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)
    workspace_center: tuple[float, float, float] = (0.0, 0.0, -337.5)
    workspace_size: tuple[float, float, float] = (250.0, 250.0, 225.0)
    # Derived, cached: cos/sin of alpha, shape (3,) each.
    _cos_alpha: FloatArray = field(init=False, repr=False, compare=False)
    _sin_alpha: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("R", "r", "L1", "L2"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(
                    f"DeltaGeometry.{name} must be a positive finite length in mm; got {value!r}"
                )
        if self.R <= self.r:
            raise ValueError(
                f"DeltaGeometry needs R > r (fixed platform wider than the mobile "
                f"one); got R={self.R}, r={self.r}"
            )
        for name, n in (("alpha", 3), ("workspace_center", 3), ("workspace_size", 3)):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (n,) or not np.all(np.isfinite(value)):
                raise ValueError(f"DeltaGeometry.{name} must be {n} finite numbers; got {value!r}")
            object.__setattr__(self, name, tuple(float(v) for v in value))
        if min(self.workspace_size) <= 0:
            raise ValueError(
                f"DeltaGeometry.workspace_size must be positive; got {self.workspace_size}"
            )
        alpha = np.asarray(self.alpha)
        object.__setattr__(self, "_cos_alpha", np.cos(alpha))
        object.__setattr__(self, "_sin_alpha", np.sin(alpha))
        try:
            inverse_kinematics_batch(self.workspace_probe_points(), self)
        except UnreachableError as exc:
            raise ValueError(f"DeltaGeometry's workspace box is not reachable: {exc}") from None

    @property
    def R1(self) -> float:
        """R − r, mm (eq 4)."""
        return self.R - self.r

    def workspace_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper corners of the workspace box, each shape (3,), mm, base frame."""
        c = np.asarray(self.workspace_center)
        h = 0.5 * np.asarray(self.workspace_size)
        return c - h, c + h

    def workspace_probe_points(self) -> FloatArray:
        """Corners, edge and face centres and centre of the box: shape (27, 3), mm."""
        lo, hi = self.workspace_bounds()
        grid = np.stack(
            np.meshgrid(
                *[np.array([lo[k], 0.5 * (lo[k] + hi[k]), hi[k]]) for k in range(3)], indexing="ij"
            ),
            axis=-1,
        )
        return grid.reshape(-1, 3)

    def contains(self, p_base: ArrayLike, margin: float = 0.0) -> bool:
        """Whether ``p_base`` (shape (3,), mm) lies inside the box shrunk by ``margin`` mm."""
        p = _finite_array(p_base, (3,), "p_base")
        lo, hi = self.workspace_bounds()
        return bool(np.all(p >= lo + margin) and np.all(p <= hi - margin))


def elbow_positions(theta: ArrayLike, geom: DeltaGeometry) -> FloatArray:
    """Elbow sphere centres C_i(θ), already shifted by −r (eq 2).

    Args:
        theta: actuated joint angles θ_i1, shape (..., 3), rad.
    Returns:
        Shape (..., 3, 3), mm, base frame: ``C[..., i, :]`` is leg i's centre.
    """
    th = np.asarray(theta, dtype=np.float64)
    reach = geom.R1 + geom.L1 * np.cos(th)  # (..., 3)
    # eq (2): C_i = ((R − r + L1 cos θ) cos α, (R − r + L1 cos θ) sin α, −L1 sin θ)
    return np.stack(
        [reach * geom._cos_alpha, reach * geom._sin_alpha, -geom.L1 * np.sin(th)], axis=-1
    )


def _elbow_derivatives(theta: FloatArray, geom: DeltaGeometry) -> FloatArray:
    """∂C_i/∂θ_i1, shape (..., 3, 3), mm/rad."""
    s = np.sin(theta)
    return np.stack(
        [-geom.L1 * s * geom._cos_alpha, -geom.L1 * s * geom._sin_alpha, -geom.L1 * np.cos(theta)],
        axis=-1,
    )


def forward_kinematics_batch(theta: ArrayLike, geom: DeltaGeometry) -> FloatArray:
    """Forward kinematics (eq 1) by closed-form trilateration, vectorised.

    Args:
        theta: joint angles, shape (N, 3) (or (3,)), rad.
    Returns:
        Mobile-platform centres, shape (N, 3) (or (3,)), mm, base frame: the
        intersection of the three spheres |P − C_i|² = L2² with the lower z.
    Raises:
        UnreachableError: the spheres do not intersect (the legs cannot assemble).
        SingularConfigurationError: the sphere centres are collinear.
    """
    th = _finite_array(theta, (3,), "theta")
    C = elbow_positions(th, geom)
    c1, c2, c3 = C[..., 0, :], C[..., 1, :], C[..., 2, :]
    d12 = c2 - c1
    d = np.linalg.norm(d12, axis=-1)
    ex = d12 / d[..., None]
    d13 = c3 - c1
    i = np.sum(ex * d13, axis=-1)
    ey_raw = d13 - i[..., None] * ex
    j = np.linalg.norm(ey_raw, axis=-1)
    if np.any(j < 1e-9 * geom.L2):
        raise SingularConfigurationError(f"elbow centres are collinear at theta={th!r}")
    ey = ey_raw / j[..., None]
    ez = np.cross(ex, ey)
    # Equal radii L2: x = d/2, y = (i² + j² − 2·i·x) / (2j), z² = L2² − x² − y².
    x = 0.5 * d
    y = (i * i + j * j - 2.0 * i * x) / (2.0 * j)
    z2 = geom.L2**2 - x * x - y * y
    if np.any(z2 < 0.0):
        bad = th[z2 < 0.0] if th.ndim > 1 else th
        raise UnreachableError(f"the three legs cannot assemble at theta={bad!r} rad")
    z = np.sqrt(z2)
    p_a = c1 + x[..., None] * ex + y[..., None] * ey + z[..., None] * ez
    p_b = c1 + x[..., None] * ex + y[..., None] * ey - z[..., None] * ez
    lower = (p_a[..., 2] <= p_b[..., 2])[..., None]
    p: FloatArray = np.where(lower, p_a, p_b)
    return p


def forward_kinematics(theta: ArrayLike, geom: DeltaGeometry) -> FloatArray:
    """Forward kinematics of one pose: theta shape (3,), rad -> p shape (3,), mm, base frame.

    The same trilateration as :func:`forward_kinematics_batch`, in plain floats: it runs
    in every control cycle, where numpy's per-call overhead on 3-vectors dominates.
    """
    th = _finite_array(theta, (3,), "theta")
    if th.shape != (3,):
        raise ValueError(f"theta must have shape (3,); got {th.shape} (use the _batch variant)")
    C = []
    for i in range(3):
        reach = geom.R1 + geom.L1 * math.cos(th[i])  # eq (2)
        C.append(
            (reach * geom._cos_alpha[i], reach * geom._sin_alpha[i], -geom.L1 * math.sin(th[i]))
        )
    (x1, y1, z1), (x2, y2, z2), (x3, y3, z3) = C
    d12 = (x2 - x1, y2 - y1, z2 - z1)
    d = math.sqrt(d12[0] ** 2 + d12[1] ** 2 + d12[2] ** 2)
    ex = (d12[0] / d, d12[1] / d, d12[2] / d)
    d13 = (x3 - x1, y3 - y1, z3 - z1)
    i_ = ex[0] * d13[0] + ex[1] * d13[1] + ex[2] * d13[2]
    ey_raw = (d13[0] - i_ * ex[0], d13[1] - i_ * ex[1], d13[2] - i_ * ex[2])
    j = math.sqrt(ey_raw[0] ** 2 + ey_raw[1] ** 2 + ey_raw[2] ** 2)
    if j < 1e-9 * geom.L2:
        raise SingularConfigurationError(f"elbow centres are collinear at theta={th!r}")
    ey = (ey_raw[0] / j, ey_raw[1] / j, ey_raw[2] / j)
    ez = (
        ex[1] * ey[2] - ex[2] * ey[1],
        ex[2] * ey[0] - ex[0] * ey[2],
        ex[0] * ey[1] - ex[1] * ey[0],
    )
    x = 0.5 * d
    y = (i_ * i_ + j * j - 2.0 * i_ * x) / (2.0 * j)
    z2 = geom.L2**2 - x * x - y * y
    if z2 < 0.0:
        raise UnreachableError(f"the three legs cannot assemble at theta={th!r} rad")
    z = math.sqrt(z2) * (1.0 if ez[2] <= 0.0 else -1.0)  # the solution with the lower z
    return np.array([C[0][k] + x * ex[k] + y * ey[k] + z * ez[k] for k in range(3)])


def inverse_kinematics_batch(p_base: ArrayLike, geom: DeltaGeometry) -> FloatArray:
    """Inverse kinematics, eq (3)–(4) with the corrected discriminant (docs/math.md §1), vectorised.

    Args:
        p_base: mobile-platform centres, shape (N, 3) (or (3,)), mm, base frame.
    Returns:
        Joint angles θ_i1, shape (N, 3) (or (3,)), rad, each in (−π, π]; the root with
        the elbow pointing outwards (the smaller |θ|).
    Raises:
        UnreachableError: D < 0 for some leg (the point is outside the reachable set).
    """
    p = _finite_array(p_base, (3,), "p_base")
    X, Y, Z = p[..., 0:1], p[..., 1:2], p[..., 2:3]  # (..., 1) to broadcast over legs
    R1, L1, L2 = geom.R1, geom.L1, geom.L2
    # eq (4)
    Q = 2.0 * X * geom._cos_alpha + 2.0 * Y * geom._sin_alpha
    S = (-X * X - Y * Y - Z * Z + L2 * L2 - L1 * L1 - R1 * R1) / L1
    # eq (3), corrected last term: Q_i(−2R1·S/L1 − 4R1)
    D = (
        4.0 * Z * Z
        + 4.0 * R1 * R1
        - S * S
        + Q * Q * (1.0 - R1 * R1 / (L1 * L1))
        + Q * (-2.0 * R1 * S / L1 - 4.0 * R1)
    )
    if np.any(D < 0.0):
        bad = p[np.any(D < 0.0, axis=-1)] if p.ndim > 1 else p
        raise UnreachableError(f"point(s) {bad!r} mm are outside the reachable set (D < 0)")
    # eq (3) is the quadratic a·t² + 2b·t + c = 0 in t = tan(θ/2), with D = b² − a·c:
    a = -2.0 * R1 - Q * (R1 / L1 - 1.0) - S  # eq (3)'s denominator
    b = 2.0 * Z * np.ones_like(Q)
    c = -S - Q * R1 / L1 + 2.0 * R1 - Q
    # Numerically stable roots (no cancellation in −2Z ± √D): t1 = q/a, t2 = c/q with
    # q = −(b + sign(b)·√D). atan2 keeps a → 0 (θ → ±π) finite.
    q = -(b + np.where(b >= 0.0, 1.0, -1.0) * np.sqrt(D))
    roots = [2.0 * np.arctan2(q, a), 2.0 * np.arctan2(c, q)]
    roots = [np.mod(t + math.pi, 2.0 * math.pi) - math.pi for t in roots]
    theta: FloatArray = np.where(np.abs(roots[0]) <= np.abs(roots[1]), roots[0], roots[1])
    return theta


def inverse_kinematics(p_base: ArrayLike, geom: DeltaGeometry) -> FloatArray:
    """Inverse kinematics of one point: p_base shape (3,), mm -> theta shape (3,), rad.

    The same eqs (3)–(4) and roots as :func:`inverse_kinematics_batch`, in plain floats:
    the intercept planner runs it in the control cycle.
    """
    p = _finite_array(p_base, (3,), "p_base")
    if p.shape != (3,):
        raise ValueError(f"p_base must have shape (3,); got {p.shape} (use the _batch variant)")
    X, Y, Z = float(p[0]), float(p[1]), float(p[2])
    R1, L1, L2 = geom.R1, geom.L1, geom.L2
    S = (-X * X - Y * Y - Z * Z + L2 * L2 - L1 * L1 - R1 * R1) / L1  # eq (4)
    theta = []
    for i in range(3):
        Q = 2.0 * X * float(geom._cos_alpha[i]) + 2.0 * Y * float(geom._sin_alpha[i])  # eq (4)
        D = (  # eq (3), corrected
            4.0 * Z * Z
            + 4.0 * R1 * R1
            - S * S
            + Q * Q * (1.0 - R1 * R1 / (L1 * L1))
            + Q * (-2.0 * R1 * S / L1 - 4.0 * R1)
        )
        if D < 0.0:
            raise UnreachableError(f"point(s) {p!r} mm are outside the reachable set (D < 0)")
        a = -2.0 * R1 - Q * (R1 / L1 - 1.0) - S
        b = 2.0 * Z
        c = -S - Q * R1 / L1 + 2.0 * R1 - Q
        q = -(b + (1.0 if b >= 0.0 else -1.0) * math.sqrt(D))
        r1 = (2.0 * math.atan2(q, a) + math.pi) % (2.0 * math.pi) - math.pi
        r2 = (2.0 * math.atan2(c, q) + math.pi) % (2.0 * math.pi) - math.pi
        theta.append(r1 if abs(r1) <= abs(r2) else r2)
    return np.array(theta)


# Relative thresholds below which J_q or J_x count as singular.
_SINGULAR_RTOL = 1e-9


def jacobians(
    theta: ArrayLike, p_base: ArrayLike, geom: DeltaGeometry
) -> tuple[FloatArray, FloatArray]:
    """Jacobians of eq (5)–(7) in their vector form (docs/math.md §1): q̇ = J_q⁻¹ J_x ẋ.

    With n_i = P − C_i(θ) (link L2 of leg i): row i of J_x is n_iᵀ and
    J_q = diag(n_i · ∂C_i/∂θ_i1).

    Args:
        theta: joint angles, shape (3,), rad.
        p_base: the platform centre for ``theta`` (its FK), shape (3,), mm, base frame.
    Returns:
        (J_x, J_q), each shape (3, 3); J_x in mm, J_q in mm²/rad (diagonal).
    Raises:
        ValueError: ``p_base`` is not the FK of ``theta`` (legs off by > 1e-6·L2).
        SingularConfigurationError: some |b_ii| or det(J_x) is numerically zero.
    """
    th = _finite_array(theta, (3,), "theta")
    p = _finite_array(p_base, (3,), "p_base")
    if th.shape != (3,) or p.shape != (3,):
        raise ValueError(f"theta and p_base must have shape (3,); got {th.shape}, {p.shape}")
    n = p[None, :] - elbow_positions(th, geom)  # (3 legs, 3)
    leg_error = np.abs(np.linalg.norm(n, axis=1) - geom.L2)
    if np.any(leg_error > 1e-6 * geom.L2):
        raise ValueError(
            f"p_base={p!r} is not the forward kinematics of theta={th!r} "
            f"(leg length errors {leg_error!r} mm)"
        )
    b = np.sum(n * _elbow_derivatives(th, geom), axis=1)
    scale = geom.L1 * geom.L2
    if np.any(np.abs(b) < _SINGULAR_RTOL * scale):
        raise SingularConfigurationError(
            f"J_q is singular at theta={th!r} (b_ii={b!r}): a leg is fully stretched or folded"
        )
    if abs(np.linalg.det(n)) < _SINGULAR_RTOL * geom.L2**3:
        raise SingularConfigurationError(
            f"J_x is singular at p={p!r}: the legs' links are coplanar (parallel singularity)"
        )
    return n, np.diag(b)


def inverse_jacobian(theta: ArrayLike, p_base: ArrayLike, geom: DeltaGeometry) -> FloatArray:
    """J_q⁻¹ J_x, shape (3, 3), rad/mm: maps ẋ (mm/s) to q̇ (rad/s), eq (5).

    The same quantities and checks as :func:`jacobians`, in plain floats: this runs in
    every control cycle, where numpy's per-call overhead on 3-vectors dominates. When a
    check fails, :func:`jacobians` is called to raise its detailed error.
    """
    th = _finite_array(theta, (3,), "theta")
    p = _finite_array(p_base, (3,), "p_base")
    if th.shape != (3,) or p.shape != (3,):
        raise ValueError(f"theta and p_base must have shape (3,); got {th.shape}, {p.shape}")
    px, py, pz = float(p[0]), float(p[1]), float(p[2])
    L1, L2 = geom.L1, geom.L2
    rows = []
    ok = True
    for i in range(3):
        c, s = math.cos(th[i]), math.sin(th[i])
        ca, sa = float(geom._cos_alpha[i]), float(geom._sin_alpha[i])
        reach = geom.R1 + L1 * c
        n = (px - reach * ca, py - reach * sa, pz + L1 * s)  # P − C_i, eq (2)
        leg = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
        b = -L1 * (s * ca * n[0] + s * sa * n[1] + c * n[2])  # n_i · ∂C_i/∂θ_i1
        ok = ok and abs(leg - L2) <= 1e-6 * L2 and abs(b) >= _SINGULAR_RTOL * L1 * L2
        rows.append((n, b))
    (a, _), (b_, _), (c_, _) = rows
    det = (
        a[0] * (b_[1] * c_[2] - b_[2] * c_[1])
        - a[1] * (b_[0] * c_[2] - b_[2] * c_[0])
        + a[2] * (b_[0] * c_[1] - b_[1] * c_[0])
    )
    if not ok or abs(det) < _SINGULAR_RTOL * L2**3:
        J_x, J_q = jacobians(th, p, geom)  # raises with the details
        return J_x / np.diag(J_q)[:, None]
    return np.array([[n[0] / b, n[1] / b, n[2] / b] for n, b in rows])


def condition_number(theta: ArrayLike, p_base: ArrayLike, geom: DeltaGeometry) -> float:
    """cond(J_q⁻¹ J_x) (2-norm): 1 is isotropic, large means near a singularity.

    Returns ``inf`` at an exact singularity instead of raising.
    """
    try:
        M = inverse_jacobian(theta, p_base, geom)
    except SingularConfigurationError:
        return math.inf
    return float(np.linalg.cond(M))


def arm_joint_positions(
    theta: ArrayLike, p_base: ArrayLike, geom: DeltaGeometry
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Base joints, elbows and platform joints of the three legs.

    Leg i's upper arm (length L1) runs from the base joint B_i = R·u_i to the elbow
    E_i = B_i + L1·(cos θ_i·u_i − sin θ_i·z), with u_i = (cos α_i, sin α_i, 0) and θ_i
    positive downwards; its lower arm (the parallelogram, length L2) runs from E_i to the
    platform joint P_i = p + r·u_i. ``csm_console.controller.math.kinematics.elbow_positions``
    returns E_i − r·u_i (eq 2), so |E_i − P_i| = L2 exactly when ``p_base`` is FK(θ).

    Args:
        theta: actuated joint angles, shape (3,), rad.
        p_base: mobile-platform centre (FK of ``theta``), shape (3,), mm, base frame.
        geom: the nominal geometry.
    Returns:
        (B, E, P), each shape (3, 3), mm, base frame; row i is leg i.
    """
    alpha = np.asarray(geom.alpha)
    u = np.stack([np.cos(alpha), np.sin(alpha), np.zeros(3)], axis=-1)  # (3 legs, 3)
    B = geom.R * u
    E = elbow_positions(np.asarray(theta, dtype=np.float64), geom) + geom.r * u
    P = np.asarray(p_base, dtype=np.float64)[None, :] + geom.r * u
    return B, E, P


def parallelogram_segments(
    E: FloatArray, P: FloatArray, tangent: FloatArray, gap_mm: float
) -> FloatArray:
    """The lower arm of one leg as 4 segments: two rods and the two short cross bars.

    Args:
        E: elbow, shape (3,), mm. P: platform joint, shape (3,), mm.
        tangent: the elbow axis direction (unit), shape (3,).
        gap_mm: distance between the two rods, mm.
    Returns:
        Shape (4, 2, 3), mm, base frame. Both rods are E→P translated by ±gap/2 along
        ``tangent``, so each is exactly |E − P| long.
    """
    h = 0.5 * gap_mm * tangent
    return np.stack(
        [
            [E + h, P + h],
            [E - h, P - h],
            [E - h, E + h],
            [P - h, P + h],
        ]
    )
