"""Images of the simulated cameras: the two planar markers, anti-aliased (docs/math.md §7).

Ground-truth side: a :class:`CameraRenderer` turns the true 3D poses of the
end-effector disc and the target ring into the 640 × 480 8-bit monochrome frames the
controller sees, through a true :class:`~csm_console.controller.sim.camera_model.PinholeCamera`
(perspective + radial distortion).

Pixel convention (the same as OpenCV's and ``csm_console.controller.vision.detector``'s): pixel
``image[v, u]`` is the unit square centred on the image point (u, v), so its centre has
integer coordinates and the image's top-left corner is (−0.5, −0.5).

Image formation, per frame:

- each marker is a planar circle (disc) or annulus (ring) with a centre and a unit
  normal in the base frame; its plane is mapped to the image by the local affine
  Jacobian J (2 × 2, px/mm) of the camera's projection at the marker's centre, so it
  appears as an ellipse centred on the true projection of its centre (markers are
  ≤ 30 px across; the neglected curvature of the map is ~1e-3 px);
- anti-aliasing: a pixel's coverage is clip(0.5 − d, 0, 1), d being the first-order
  signed distance (g − R)/|∇g| in px from the pixel centre to the ellipse, g = |J⁻¹·δ|
  (δ the pixel's offset from the projected centre, mm in the marker plane). The ramp
  is symmetric about the boundary, so the coverage centroid is unbiased (≤ 0.02 px);
- exposure blur: the coverage is averaged over the marker's positions at the S instants
  the caller gives across the exposure (J is taken once, at their mean);
- each marker kind has its own grey level: the end-effector disc is a bright
  (saturating) marker, the target ring a white print of lower level, so that the
  detector can tell them apart by brightness when they overlap in the image; the disc
  is drawn over the ring (it occludes it). Intensity = background + Σ (level_k −
  background)·coverage_k, composited front to back, + N(0, σ²) read noise, rounded and
  clipped to uint8.

Speed ("reuse noise, draw only what changes"): the background and its read noise come
from a bank of precomputed frames, one copied per render at random, and only the
markers' bounding-box patches are recomputed, with fresh noise in them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.arrays import FloatArray
from csm_console.controller.sim.camera_model import PinholeCamera

__all__ = [
    "DISC",
    "RING",
    "CameraRenderer",
    "MarkerPose",
    "MarkerShape",
    "RenderConfig",
    "marker_normal_towards",
]

UInt8Array = NDArray[np.uint8]

# Pixels drawn around each ellipse's bounding box (coverage is 0 beyond ~0.7 px).
_PATCH_MARGIN_PX = 2.0
# A marker whose centre is closer than this to the camera's image plane is not drawn, mm.
_MIN_DEPTH_MM = 1.0
# Seeds the shared noise bank (see _noise_bank): fixed, so runs are reproducible.
_BANK_SEED = 20221012


def _finite(x: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or Inf")
    return arr


def marker_normal_towards(center_mm: ArrayLike, points_mm: ArrayLike) -> FloatArray:
    """Unit normal of a marker at ``center_mm`` facing the mean of ``points_mm``.

    Args:
        center_mm: marker centre, shape (3,), mm, base frame.
        points_mm: points to face (e.g. the two cameras' optical centres), shape (N, 3)
            or (3,), mm, base frame.

    Returns:
        Unit vector, shape (3,), base frame.

    Raises:
        ValueError: on bad shapes, NaN/Inf, or when the mean point is the centre.
    """
    c = _finite(center_mm, "center_mm")
    P = _finite(points_mm, "points_mm")
    if c.shape != (3,):
        raise ValueError(f"center_mm must have shape (3,); got {c.shape}")
    if P.ndim == 1:
        P = P[None, :]
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] == 0:
        raise ValueError(f"points_mm must have shape (N, 3) with N ≥ 1; got {P.shape}")
    n = P.mean(axis=0) - c
    norm = float(np.linalg.norm(n))
    if norm < 1e-9:
        raise ValueError("the points' mean coincides with the marker centre")
    result: FloatArray = n / norm
    return result


@dataclass(frozen=True)
class MarkerShape:
    """A planar marker: a filled disc or a ring (annulus).

    Attributes:
        kind: ``"disc"`` or ``"ring"``.
        outer_diameter_mm: outer diameter, mm, > 0.
        inner_diameter_mm: hole diameter, mm: 0 for a disc, in (0, outer) for a ring.
    """

    kind: Literal["disc", "ring"]
    outer_diameter_mm: float
    inner_diameter_mm: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("disc", "ring"):
            raise ValueError(f"kind must be 'disc' or 'ring'; got {self.kind!r}")
        if not (math.isfinite(self.outer_diameter_mm) and self.outer_diameter_mm > 0):
            raise ValueError(
                f"outer_diameter_mm must be positive and finite; got {self.outer_diameter_mm}"
            )
        if not math.isfinite(self.inner_diameter_mm):
            raise ValueError(f"inner_diameter_mm must be finite; got {self.inner_diameter_mm}")
        if self.kind == "disc" and self.inner_diameter_mm != 0.0:
            raise ValueError(f"a disc has no hole; got inner_diameter_mm={self.inner_diameter_mm}")
        if self.kind == "ring" and not (0.0 < self.inner_diameter_mm < self.outer_diameter_mm):
            raise ValueError(
                "a ring needs 0 < inner_diameter_mm < outer_diameter_mm; got "
                f"{self.inner_diameter_mm} and {self.outer_diameter_mm}"
            )

    @property
    def outer_radius_mm(self) -> float:
        """Outer radius, mm."""
        return 0.5 * self.outer_diameter_mm

    @property
    def inner_radius_mm(self) -> float:
        """Hole radius, mm (0 for a disc)."""
        return 0.5 * self.inner_diameter_mm


DISC = MarkerShape("disc", 8.0)
"""End-effector marker (docs/math.md §7): filled disc Ø 8 mm."""
RING = MarkerShape("ring", 24.0, 14.0)
"""Target marker (docs/math.md §7): ring Ø 24 / 14 mm."""


@dataclass(frozen=True)
class RenderConfig:
    """Image formation parameters (defaults: docs/math.md §7).

    Attributes:
        background: background grey level, in [0, 255).
        disc_level: grey level of a fully covered end-effector disc pixel.
        ring_level: grey level of a fully covered target ring pixel; need
            background < ring_level < disc_level ≤ 255.
        read_noise: standard deviation of the Gaussian read noise, grey levels, ≥ 0.
        noise_bank: number of precomputed background + noise frames, ≥ 1 (built once
            per process and image size, shared by the renderers; see _noise_bank).
    """

    background: float = 40.0
    disc_level: float = 250.0
    ring_level: float = 150.0
    read_noise: float = 2.0
    noise_bank: int = 16

    def __post_init__(self) -> None:
        for name in ("background", "disc_level", "ring_level", "read_noise"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite; got {getattr(self, name)}")
        if not (0.0 <= self.background < self.ring_level < self.disc_level <= 255.0):
            raise ValueError(
                "need 0 ≤ background < ring_level < disc_level ≤ 255; got "
                f"background={self.background}, ring_level={self.ring_level}, "
                f"disc_level={self.disc_level}"
            )
        if self.read_noise < 0.0:
            raise ValueError(f"read_noise must be ≥ 0; got {self.read_noise}")
        if isinstance(self.noise_bank, bool) or not isinstance(self.noise_bank, int):
            raise ValueError(f"noise_bank must be an int; got {self.noise_bank!r}")
        if self.noise_bank < 1:
            raise ValueError(f"noise_bank must be ≥ 1; got {self.noise_bank}")

    def level(self, kind: str) -> float:
        """Grey level of a fully covered pixel of a marker kind ("disc" or "ring")."""
        return self.disc_level if kind == "disc" else self.ring_level


@dataclass(frozen=True, eq=False)
class MarkerPose:
    """A marker's pose during one exposure (compared by identity: it holds arrays).

    Attributes:
        shape: the marker's shape.
        centers_mm: the marker centre at S ≥ 1 instants spread across the exposure,
            shape (S, 3), mm, base frame (a single (3,) position is taken as S = 1).
            Stored read-only as float64.
        normal: unit normal of the marker plane, shape (3,), base frame; normalised on
            construction (it need not be unit on input, only non-zero). It should face
            the cameras (see :func:`marker_normal_towards`).
    """

    shape: MarkerShape
    centers_mm: FloatArray
    normal: FloatArray

    def __post_init__(self) -> None:
        if not isinstance(self.shape, MarkerShape):
            raise ValueError(f"shape must be a MarkerShape; got {type(self.shape).__name__}")
        C = _finite(self.centers_mm, "centers_mm").copy()
        if C.ndim == 1:
            C = C[None, :]
        if C.ndim != 2 or C.shape[1] != 3 or C.shape[0] == 0:
            raise ValueError(f"centers_mm must have shape (S, 3) with S ≥ 1; got {C.shape}")
        n = _finite(self.normal, "normal").copy()
        if n.shape != (3,):
            raise ValueError(f"normal must have shape (3,); got {n.shape}")
        norm = float(np.linalg.norm(n))
        if norm < 1e-12:
            raise ValueError("normal must be non-zero")
        n /= norm
        C.setflags(write=False)
        n.setflags(write=False)
        object.__setattr__(self, "centers_mm", C)
        object.__setattr__(self, "normal", n)

    @property
    def mean_center_mm(self) -> FloatArray:
        """Mean centre over the exposure, shape (3,), mm, base frame."""
        result: FloatArray = self.centers_mm.mean(axis=0)
        return result


@lru_cache(maxsize=4)
def _noise_bank(
    height: int, width: int, background: float, read_noise: float, n_frames: int
) -> UInt8Array:
    """Background + Gaussian read-noise frames, rounded and clipped like every drawn
    pixel, shape (n_frames, height, width), read-only; one frame without noise."""
    n = n_frames if read_noise > 0.0 else 1
    rng = np.random.default_rng(_BANK_SEED)
    bank = np.empty((n, height, width), dtype=np.uint8)
    for i in range(n):
        frame = background + read_noise * rng.standard_normal((height, width))
        bank[i] = np.clip(np.rint(frame), 0.0, 255.0)
    bank.setflags(write=False)
    return bank


class CameraRenderer:
    """Renders one camera's frames of the disc and ring markers.

    Args:
        camera: the true camera model.
        config: image formation parameters.
        rng: a ``numpy.random.Generator`` or a seed; the same seed gives the same
            sequence of images for the same sequence of :meth:`render` calls.

    Each :meth:`render` returns a fresh array, never touched by later calls.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        config: RenderConfig = RenderConfig(),
        rng: np.random.Generator | int | None = None,
    ) -> None:
        if not isinstance(camera, PinholeCamera):
            raise ValueError(f"camera must be a PinholeCamera; got {type(camera).__name__}")
        if not isinstance(config, RenderConfig):
            raise ValueError(f"config must be a RenderConfig; got {type(config).__name__}")
        self.camera = camera
        self.config = config
        self._rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        # Cached for _ellipse (camera.rotation is recomputed on every access).
        self._R = camera.rotation
        self._position = np.asarray(camera.position, dtype=np.float64)
        self._principal = np.array([camera.width / 2.0, camera.height / 2.0])
        h, w = camera.height, camera.width
        # The bank of background + read noise frames is shared by every renderer of the
        # same image size and levels in this process (building it costs ~0.1 s, a fifth
        # of a short trial); each renderer draws its own sequence of bank frames from
        # its rng, and every marker patch gets fresh noise.
        self._bank: UInt8Array = _noise_bank(
            h, w, config.background, config.read_noise, config.noise_bank
        )
        self._u = np.arange(w, dtype=np.float64)
        self._v = np.arange(h, dtype=np.float64)

    # -- geometry -----------------------------------------------------------------------

    def _ellipse(self, marker: MarkerPose) -> tuple[FloatArray, tuple[float, float, float]] | None:
        """The marker's projected ellipse: centres (S, 2), px, at its sub-positions, and
        (p, q, s) = J·Jᵀ = [[p, q], [q, s]], px², J being the Jacobian (2 × 2, px/mm) of
        the true projection w.r.t. an orthonormal basis of the marker plane at its mean
        centre. None when the marker is behind the camera or seen edge-on.

        ``camera.project``'s formula, evaluated without its per-call overhead (~60 µs:
        it recomputes its rotation) and with J in closed form.
        """
        cam = self.camera
        Xc = (marker.centers_mm - self._position) @ self._R.T  # (S, 3), mm, camera frame
        S = Xc.shape[0]
        Xc_mean = Xc[0] if S == 1 else Xc.sum(axis=0) / S
        if (Xc[0, 2] if S == 1 else Xc[:, 2].min()) < _MIN_DEPTH_MM + marker.shape.outer_radius_mm:
            return None
        k1, f = cam.k1, cam.focal_px
        xn = Xc[:, :2] / Xc[:, 2:3]
        r2 = (xn * xn).sum(axis=1, keepdims=True)
        centers_uv: FloatArray = xn * ((1.0 + k1 * r2) * f) + self._principal
        # J = f · ∂x_d/∂x_n · ∂x_n/∂X_c · [e1 e2], all at the mean centre, camera frame.
        x, y, z = Xc_mean.tolist()
        nx, ny, nz = (self._R @ marker.normal).tolist()
        hx, hy, hz = (1.0, 0.0, 0.0) if abs(nx) < 0.9 else (0.0, 1.0, 0.0)
        ax, ay, az = ny * hz - nz * hy, nz * hx - nx * hz, nx * hy - ny * hx  # n × h
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        ax, ay, az = ax / norm, ay / norm, az / norm
        bx, by, bz = ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax  # n × e1
        un, vn = x / z, y / z
        a = 1.0 + k1 * (un * un + vn * vn)
        d00, d01, d11 = a + 2.0 * k1 * un * un, 2.0 * k1 * un * vn, a + 2.0 * k1 * vn * vn
        cols = []
        for ex, ey, ez in ((ax, ay, az), (bx, by, bz)):
            gx, gy = (ex - un * ez) / z, (ey - vn * ez) / z  # ∂x_n along e
            cols.append((f * (d00 * gx + d01 * gy), f * (d01 * gx + d11 * gy)))
        (j00, j10), (j01, j11) = cols
        p = j00 * j00 + j01 * j01
        q = j00 * j10 + j01 * j11
        s = j10 * j10 + j11 * j11
        if p * s - q * q < 1e-12 * (p + s) ** 2:
            return None  # seen edge-on: nothing visible
        return centers_uv, (p, q, s)

    def true_centroid(self, marker: MarkerPose) -> FloatArray:
        """Ground-truth image point of a marker: the mean over its exposure sub-positions
        of ``camera.project(center)``, shape (2,), px.

        Raises:
            ValueError: if a sub-position is behind the camera.
        """
        result: FloatArray = self.camera.project(marker.centers_mm).mean(axis=0)
        return result

    # -- drawing ------------------------------------------------------------------------

    def _coverage(
        self,
        marker: MarkerPose,
        centers_uv: FloatArray,
        JJt: tuple[float, float, float],
    ) -> tuple[int, int, FloatArray] | None:
        """Exposure-averaged coverage of one marker on its bounding-box patch clipped to
        the image: (u0, v0, coverage (h, w) in [0, 1]), or None when wholly outside."""
        W, H = self.camera.width, self.camera.height
        R_out = marker.shape.outer_radius_mm
        p, q, s = JJt
        ext_u = R_out * math.sqrt(p) + _PATCH_MARGIN_PX
        ext_v = R_out * math.sqrt(s) + _PATCH_MARGIN_PX
        if centers_uv.shape[0] == 1:
            (u_lo, v_lo) = (u_hi, v_hi) = centers_uv[0].tolist()
        else:
            u_lo, v_lo = centers_uv.min(axis=0).tolist()
            u_hi, v_hi = centers_uv.max(axis=0).tolist()
        u0 = max(0, math.floor(u_lo - ext_u))
        u1 = min(W, math.ceil(u_hi + ext_u) + 1)
        v0 = max(0, math.floor(v_lo - ext_v))
        v1 = min(H, math.ceil(v_hi + ext_v) + 1)
        if u0 >= u1 or v0 >= v1:
            return None
        # r² = δᵀ·M·δ with M = (J·Jᵀ)⁻¹: the plane radius (mm) of pixel offset δ (px).
        det = p * s - q * q
        A, B, Cm = s / det, -q / det, p / det
        # |∇r| = |M·δ|/r ≥ 1/σ_max(J); σ_max(J)² is the larger eigenvalue of J·Jᵀ.
        sigma_max = math.sqrt(0.5 * (p + s) + math.sqrt(0.25 * (p - s) ** 2 + q * q))
        eps = 1e-9  # mm: below it r/|M·δ| is replaced by its bound σ_max (pixel at centre)
        du = self._u[None, None, u0:u1] - centers_uv[:, 0, None, None]  # (S, 1, w), px
        dv = self._v[None, v0:v1, None] - centers_uv[:, 1, None, None]  # (S, h, 1), px
        Md_u = A * du + B * dv  # (S, h, w)
        Md_v = B * du + Cm * dv
        r = du * Md_u
        r += dv * Md_v
        np.maximum(r, 0.0, out=r)
        np.sqrt(r, out=r)  # mm
        Md_u *= Md_u
        Md_v *= Md_v
        Md_u += Md_v
        np.sqrt(Md_u, out=Md_u)
        np.maximum(Md_u, eps / sigma_max, out=Md_u)
        inv_grad = np.maximum(r, eps)
        inv_grad /= Md_u  # 1/|∇r|, px/mm
        # d = (r − R)/|∇r| (px), coverage = clip(0.5 − d, 0, 1).
        cov = R_out - r
        cov *= inv_grad
        cov += 0.5
        np.maximum(cov, 0.0, out=cov)
        np.minimum(cov, 1.0, out=cov)
        if marker.shape.kind == "ring":
            hole = marker.shape.inner_radius_mm - r
            hole *= inv_grad
            hole += 0.5
            np.maximum(hole, 0.0, out=hole)
            np.minimum(hole, 1.0, out=hole)
            cov -= hole
        S = cov.shape[0]
        coverage: FloatArray = cov[0] if S == 1 else cov.sum(axis=0) * (1.0 / S)
        return u0, v0, coverage

    def render(self, markers: Sequence[MarkerPose]) -> UInt8Array:
        """One frame of the given markers.

        Args:
            markers: the markers to draw (any number, each with its exposure
                sub-positions). Markers behind the camera, edge-on, or wholly outside
                the image are not drawn; markers partly outside are clipped.

        Returns:
            A new image, shape (height, width), uint8, ``image[v, u]``.
        """
        cfg = self.config
        bank_index = int(self._rng.integers(self._bank.shape[0]))
        image: UInt8Array = self._bank[bank_index].copy()
        patches: list[tuple[int, int, FloatArray, FloatArray]] = []
        # back to front: the ring first, the disc over it
        for marker in sorted(
            markers, key=lambda m: m.shape.kind == "disc" if isinstance(m, MarkerPose) else False
        ):
            if not isinstance(marker, MarkerPose):
                raise ValueError(f"markers must be MarkerPose; got {type(marker).__name__}")
            geometry = self._ellipse(marker)
            if geometry is None:
                continue
            patch = self._coverage(marker, *geometry)
            if patch is not None:
                u0, v0, cov = patch
                contrast = cfg.level(marker.shape.kind) - cfg.background
                patches.append((u0, v0, contrast * cov, cov))
        for u0, v0, above, _ in _composite(patches):
            h, w = above.shape
            level = cfg.background + above
            if cfg.read_noise > 0.0:
                level += cfg.read_noise * self._rng.standard_normal((h, w))
            level += 0.5  # rounding: + 0.5, clip to [0, 255], truncate
            np.maximum(level, 0.0, out=level)
            np.minimum(level, 255.0, out=level)
            image[v0 : v0 + h, u0 : u0 + w] = level.astype(np.uint8)
        return image


def _composite(
    patches: list[tuple[int, int, FloatArray, FloatArray]],
) -> list[tuple[int, int, FloatArray, FloatArray]]:
    """Composite patches given back to front, each (u0, v0, brightness above background
    (h, w), coverage (h, w)): where boxes intersect they merge into their union box, the
    front patch covering the back one (value = front + back·(1 − front coverage))."""
    merged: list[tuple[int, int, FloatArray, FloatArray]] = []
    for patch in patches:
        u0, v0, val, cov = patch
        i = 0
        while i < len(merged):
            ub, vb, valb, covb = merged[i]
            if not (
                ub < u0 + val.shape[1]
                and u0 < ub + valb.shape[1]
                and vb < v0 + val.shape[0]
                and v0 < vb + valb.shape[0]
            ):
                i += 1
                continue
            uu, vv = min(u0, ub), min(v0, vb)
            u1 = max(u0 + val.shape[1], ub + valb.shape[1])
            v1 = max(v0 + val.shape[0], vb + valb.shape[0])
            val_u = np.zeros((v1 - vv, u1 - uu))
            cov_u = np.zeros_like(val_u)
            sb = (slice(vb - vv, vb - vv + valb.shape[0]), slice(ub - uu, ub - uu + valb.shape[1]))
            val_u[sb], cov_u[sb] = valb, covb
            sf = (slice(v0 - vv, v0 - vv + val.shape[0]), slice(u0 - uu, u0 - uu + val.shape[1]))
            val_u[sf] = val + val_u[sf] * (1.0 - cov)
            cov_u[sf] = cov + cov_u[sf] * (1.0 - cov)
            u0, v0, val, cov = uu, vv, val_u, cov_u
            del merged[i]
            i = 0
        merged.append((u0, v0, val, cov))
    return merged
