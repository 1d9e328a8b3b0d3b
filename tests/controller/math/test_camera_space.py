"""LCM-CSM view parameters, projection, J_csm and triangulation."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from csm_console.controller.control.preplan import preplan_grid
from csm_console.controller.math.camera_space import (
    CameraPose,
    DegenerateSamplesError,
    ViewParameterEstimator,
    _NormalisedSystem,
    camera_pose_from_view_parameters,
    csm_jacobian,
    fit_view_parameters,
    pinv_solve,
    project,
    sample_weights,
    triangulate,
)
from csm_console.controller.math.kinematics import DeltaGeometry
from csm_console.controller.sim.camera_model import (
    PinholeCamera,
    camera_pose_from_pinhole,
    default_camera_pair,
)

GEOM = DeltaGeometry()
LO, HI = GEOM.workspace_bounds()
CAMS = default_camera_pair(GEOM.workspace_center)
PINHOLE = default_camera_pair(GEOM.workspace_center, k1=0.0)
P_TRUE = [cam.projection_matrix() for cam in PINHOLE]
GRID = preplan_grid(GEOM)


def points(n, seed=0, margin=0.0):
    return np.random.default_rng(seed).uniform(LO + margin, HI - margin, (n, 3))


@pytest.mark.parametrize("cam", [0, 1])
def test_fit_reproduces_a_noise_free_pinhole_camera(cam):
    X = points(410, seed=cam)
    uv = PINHOLE[cam].project(X)
    P = fit_view_parameters(X, uv)
    assert P[2, 3] == 1.0
    X_test = points(500, seed=10 + cam)
    assert np.max(np.abs(project(P, X_test) - PINHOLE[cam].project(X_test))) < 1e-6
    np.testing.assert_allclose(P, P_TRUE[cam], atol=1e-9 * np.abs(P_TRUE[cam]).max())


def test_fit_is_invariant_to_the_weights_scale():
    uv = PINHOLE[0].project(GRID)
    w = sample_weights(uv, np.array([330.0, 250.0]))
    np.testing.assert_allclose(
        fit_view_parameters(GRID, uv, w), fit_view_parameters(GRID, uv, 1000.0 * w), rtol=1e-9
    )


def test_weighting_lowers_reprojection_error_near_the_target_under_radial_distortion():
    """Eq (17) weighting against the unweighted fit (eq 14), with the simulated cameras'
    k1 = −0.1."""
    targets = points(30, seed=7, margin=10.0)
    ratios = []
    for cam in CAMS:
        uv = cam.project(GRID)
        P_global = fit_view_parameters(GRID, uv)
        err_global, err_weighted = [], []
        for X_t in targets:
            uv_t = cam.project(X_t)
            P_w = fit_view_parameters(GRID, uv, sample_weights(uv, uv_t))
            err_global.append(np.linalg.norm(project(P_global, X_t) - uv_t))
            err_weighted.append(np.linalg.norm(project(P_w, X_t) - uv_t))
        ratio = np.mean(err_global) / np.mean(err_weighted)
        print(
            f"mean reprojection error at the target: unweighted {np.mean(err_global):.4f} px, "
            f"weighted {np.mean(err_weighted):.4f} px, ratio {ratio:.2f}"
        )
        ratios.append(ratio)
    assert min(ratios) > 1.3


def test_estimator_refits_only_when_the_target_moves():
    uv = CAMS[0].project(GRID)
    est = ViewParameterEstimator(GRID, uv)
    P1 = est.fit(np.array([300.0, 200.0]))
    assert est.fit(np.array([300.0, 200.0])) is P1
    P2 = est.fit(np.array([310.0, 200.0]))
    assert P2 is not P1 and not np.allclose(P1, P2)
    assert est.fit(None) is est.global_P


def test_sample_weights_follow_eq17_with_l_min():
    uv = np.array([[0.0, 0.0], [3.0, 4.0], [0.5, 0.0]])
    w = sample_weights(uv, np.array([0.0, 0.0]), l_min=1.0, k=2.0)
    np.testing.assert_allclose(w, [2.0, 0.4, 2.0])


@given(st.integers(0, 10_000))
def test_exact_jacobian_matches_finite_differences_of_project(seed):
    X = points(1, seed=seed)[0]
    J = csm_jacobian(P_TRUE, X, mode="exact")
    h = 1e-3
    fd = np.empty((4, 3))
    for k in range(3):
        dX = np.zeros(3)
        dX[k] = h
        fd[:, k] = np.concatenate(
            [(project(P, X + dX) - project(P, X - dX)) / (2 * h) for P in P_TRUE]
        )
    assert np.max(np.abs(J - fd)) < 1e-7 * np.max(np.abs(fd))


def test_paper_jacobian_is_the_stacked_blocks_of_eq21():
    J = csm_jacobian(P_TRUE, np.zeros(3), mode="paper")
    expected = np.vstack([P_TRUE[0][:2, :3], P_TRUE[1][:2, :3]])
    np.testing.assert_array_equal(J, expected)
    assert J.shape == (4, 3)


def test_jacobian_stacks_any_number_of_cameras():
    assert csm_jacobian(P_TRUE * 2, np.array([0, 0, -300.0])).shape == (8, 3)


def test_triangulation_recovers_points_from_noise_free_projections():
    X = points(200, seed=4)
    uvs = np.stack([project(P, X) for P in P_TRUE])
    assert np.max(np.abs(triangulate(P_TRUE, uvs) - X)) < 1e-6
    single = triangulate(P_TRUE, uvs[:, 0, :])
    assert single.shape == (3,)
    assert np.max(np.abs(single - X[0])) < 1e-6


# --- bad input: one clear exception each ---------------------------------------------


def test_fewer_than_six_samples_raise():
    X = points(5)
    with pytest.raises(DegenerateSamplesError, match="at least 6"):
        fit_view_parameters(X, PINHOLE[0].project(X))


def test_zero_weights_count_as_missing_samples():
    X = points(8)
    w = np.array([1, 1, 1, 1, 1, 0, 0, 0.0])
    with pytest.raises(DegenerateSamplesError, match="at least 6"):
        fit_view_parameters(X, PINHOLE[0].project(X), w)


def test_coplanar_samples_raise():
    X = points(50)
    X[:, 2] = -330.0
    with pytest.raises(DegenerateSamplesError, match="one plane"):
        fit_view_parameters(X, PINHOLE[0].project(X))


@pytest.mark.parametrize("where", ["X", "uv", "weights"])
def test_nan_and_inf_in_samples_raise(where):
    X = points(20)
    uv = PINHOLE[0].project(X)
    w = np.ones(20)
    {"X": X, "uv": uv, "weights": w}[where][3] = np.nan
    with pytest.raises(ValueError, match="NaN or Inf"):
        fit_view_parameters(X, uv, w)


def test_wrong_shapes_raise():
    X = points(20)
    with pytest.raises(ValueError, match="shape"):
        fit_view_parameters(X, PINHOLE[0].project(X)[:-1])
    with pytest.raises(ValueError, match="shape"):
        fit_view_parameters(X[:, :2], PINHOLE[0].project(X))
    with pytest.raises(ValueError, match="shape"):
        project(P_TRUE[0][:2], X)
    with pytest.raises(ValueError, match="shape"):
        triangulate(P_TRUE, np.zeros((3, 2)))


def test_negative_weights_raise():
    X = points(20)
    with pytest.raises(ValueError, match="non-negative"):
        fit_view_parameters(X, PINHOLE[0].project(X), -np.ones(20))


def test_single_camera_is_refused():
    with pytest.raises(ValueError, match="at least 2 cameras"):
        csm_jacobian(P_TRUE[:1], np.zeros(3))


def test_unknown_jacobian_mode_is_refused():
    with pytest.raises(ValueError, match="mode"):
        csm_jacobian(P_TRUE, np.zeros(3), mode="approximate")  # type: ignore[arg-type]


def test_parallel_rays_make_triangulation_refuse():
    uvs = np.stack([project(P_TRUE[0], np.array([0, 0, -300.0]))] * 2)
    with pytest.raises(ValueError, match="ill-conditioned"):
        triangulate([P_TRUE[0], P_TRUE[0]], uvs)


def test_epipolar_lines_pass_through_the_corresponding_points() -> None:
    from csm_console.controller.math.camera_space import epipolar_line, fundamental_matrix
    from csm_console.controller.sim.camera_model import default_camera_pair

    cams = default_camera_pair()
    P0, P1 = (cam.projection_matrix() for cam in cams)
    F = fundamental_matrix(P0, P1)
    rng = np.random.default_rng(3)
    for X in rng.uniform([-100, -100, -440], [100, 100, -230], size=(20, 3)):
        uv0, uv1 = project(P0, X), project(P1, X)
        a, b, c = epipolar_line(F, uv0)
        assert abs(a * uv1[0] + b * uv1[1] + c) < 1e-6  # signed distance, px
        assert math.isclose(math.hypot(a, b), 1.0)
    with pytest.raises(ValueError):
        epipolar_line(F, [np.nan, 1.0])


@pytest.mark.parametrize("seed", range(5))
def test_weighted_fit_matches_the_svd_least_squares_solution(seed):
    """solve() is the SVD-based least squares solution of the √W-scaled system (its
    normalisation undone) to ~1e-12."""
    uv = CAMS[seed % 2].project(GRID) + np.random.default_rng(seed).normal(0, 0.3, (len(GRID), 2))
    target = uv[np.random.default_rng(seed).integers(len(GRID))] + 2.0
    w = sample_weights(uv, target)
    system = _NormalisedSystem(GRID, uv)
    sqrt_w = np.repeat(np.sqrt(w), 2)
    p = np.linalg.lstsq(system.A * sqrt_w[:, None], system.Y * sqrt_w, rcond=None)[0]
    P_ref = np.linalg.solve(system.T2, np.append(p, 1.0).reshape(3, 4) @ system.T3)
    np.testing.assert_allclose(system.solve(w), P_ref / P_ref[2, 3], rtol=1e-10, atol=1e-12)


def test_badly_conditioned_weights_fall_back_to_the_svd_least_squares():
    """Weights that leave five samples with almost all the weight (cond(√W A) ~ 1e7):
    still the SVD's answer (normal equations would lose digits here)."""
    uv = PINHOLE[0].project(GRID)
    w = np.full(len(GRID), 1e-14)
    w[:5] = 1.0
    system = _NormalisedSystem(GRID, uv)
    sqrt_w = np.repeat(np.sqrt(w), 2)
    p = np.linalg.lstsq(system.A * sqrt_w[:, None], system.Y * sqrt_w, rcond=None)[0]
    P_ref = np.linalg.solve(system.T2, np.append(p, 1.0).reshape(3, 4) @ system.T3)
    np.testing.assert_allclose(system.solve(w), P_ref / P_ref[2, 3], rtol=1e-9)


@pytest.mark.parametrize("rank", [3, 2])
def test_pinv_solve_matches_numpy_pinv(rank):
    rng = np.random.default_rng(rank)
    A = rng.normal(size=(4, rank)) @ rng.normal(size=(rank, 3))
    b = rng.normal(size=4)
    np.testing.assert_allclose(pinv_solve(A, b, 1e-6), np.linalg.pinv(A, 1e-6) @ b, atol=1e-12)
    B = rng.normal(size=(4, 2))
    np.testing.assert_allclose(pinv_solve(A, B, 1e-6), np.linalg.pinv(A, 1e-6) @ B, atol=1e-12)


def test_triangulation_matches_the_pseudo_inverse_of_its_rays():
    X = points(20, seed=3)
    uvs = np.stack([cam.project(X) for cam in CAMS]) + 0.4
    got = triangulate(P_TRUE, uvs)
    for m in range(len(X)):
        rows = []
        for P, uv in zip(P_TRUE, uvs[:, m], strict=True):
            rows += [P[0] - uv[0] * P[2], P[1] - uv[1] * P[2]]
        A = np.array(rows)
        np.testing.assert_allclose(got[m], np.linalg.pinv(A[:, :3]) @ -A[:, 3], rtol=1e-12)
    np.testing.assert_allclose(triangulate(P_TRUE, uvs[:, 0]), got[0], rtol=1e-13)


def _rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle of Ra·Rbᵀ, rad."""
    c = 0.5 * (np.trace(Ra @ Rb.T) - 1.0)
    return math.acos(min(1.0, max(-1.0, c)))


# ---- camera poses -------------------------------------------------------------------


@pytest.mark.parametrize(
    "cam",
    [
        *default_camera_pair(GEOM.workspace_center),
        PinholeCamera(position=(700.0, 900.0, 100.0), look_at=(-30.0, 20.0, -380.0), k1=0.0),
        PinholeCamera(
            position=(-200.0, -900.0, -600.0), look_at=(0.0, 0.0, -300.0), focal_px=900.0
        ),
    ],
)
@pytest.mark.parametrize("scale", [1.0, -3.7])
def test_view_parameters_recover_the_pinhole_pose(cam, scale):
    truth = camera_pose_from_pinhole(cam, "truth")
    est = camera_pose_from_view_parameters(
        scale * cam.projection_matrix(),
        cam.width,
        cam.height,
        "est",
        toward_mm=GEOM.workspace_center,
    )
    np.testing.assert_allclose(est.position, truth.position, rtol=0, atol=1e-6)
    assert _rotation_angle(est.R_base_to_cam, truth.R_base_to_cam) < 1e-6
    assert est.fov_y_rad == pytest.approx(truth.fov_y_rad, abs=1e-9)
    assert est.aspect == pytest.approx(cam.width / cam.height, abs=1e-9)
    # It looks at the workspace: the optical axis points at cam.look_at.
    to_target = np.asarray(cam.look_at) - est.position
    to_target /= np.linalg.norm(to_target)
    assert float(est.forward @ to_target) > 1.0 - 1e-9


def test_view_parameters_reject_a_workspace_behind_the_camera():
    cam = default_camera_pair(GEOM.workspace_center)[0]
    behind = 2.0 * np.asarray(cam.position) - np.asarray(GEOM.workspace_center)
    with pytest.raises(ValueError, match="behind"):
        camera_pose_from_view_parameters(
            cam.projection_matrix(), cam.width, cam.height, "c", toward_mm=behind
        )


def test_camera_pose_validates():
    with pytest.raises(ValueError, match="rotation"):
        CameraPose(np.zeros(3), 2.0 * np.eye(3), 0.5, 1.3, "bad")
