"""Delta kinematics: FK/IK round trips, Jacobians against finite differences, bad input."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    SingularConfigurationError,
    UnreachableError,
    arm_joint_positions,
    condition_number,
    forward_kinematics,
    forward_kinematics_batch,
    inverse_jacobian,
    inverse_kinematics,
    inverse_kinematics_batch,
    jacobians,
    parallelogram_segments,
)

GEOM = DeltaGeometry()
LO, HI = GEOM.workspace_bounds()


def workspace_points():
    return st.tuples(*[st.floats(float(LO[k]), float(HI[k])) for k in range(3)]).map(np.array)


@given(workspace_points())
def test_fk_of_ik_is_identity_over_the_workspace_box(p):
    theta = inverse_kinematics(p, GEOM)
    assert np.max(np.abs(forward_kinematics(theta, GEOM) - p)) < 1e-9


@given(workspace_points())
def test_ik_of_fk_is_identity(p):
    theta = inverse_kinematics(p, GEOM)
    assert np.max(np.abs(inverse_kinematics(forward_kinematics(theta, GEOM), GEOM) - theta)) < 1e-9


def test_batch_variants_match_single_calls():
    rng = np.random.default_rng(3)
    P = rng.uniform(LO, HI, (200, 3))
    theta = inverse_kinematics_batch(P, GEOM)
    assert theta.shape == (200, 3)
    for i in range(0, 200, 37):
        np.testing.assert_allclose(theta[i], inverse_kinematics(P[i], GEOM), atol=1e-15)
    np.testing.assert_allclose(forward_kinematics_batch(theta, GEOM), P, atol=1e-9)
    for i in range(0, 200, 37):
        np.testing.assert_allclose(
            forward_kinematics(theta[i], GEOM), forward_kinematics_batch(theta[i], GEOM), atol=1e-12
        )


def test_workspace_joint_range_and_conditioning():
    """docs/math.md §1: inside the box θ stays in about −58°…+82° and cond(J_q⁻¹J_x) ≤ 2.6."""
    rng = np.random.default_rng(0)
    P = np.vstack([rng.uniform(LO, HI, (3000, 3)), GEOM.workspace_probe_points()])
    theta = inverse_kinematics_batch(P, GEOM)
    assert math.degrees(theta.min()) > -60 and math.degrees(theta.max()) < 84
    conds = [condition_number(t, p, GEOM) for t, p in zip(theta, P, strict=True)]
    assert max(conds) <= 2.6


def test_home_pose_is_symmetric_and_below_the_base():
    p = forward_kinematics(np.zeros(3), GEOM)
    np.testing.assert_allclose(p[:2], 0.0, atol=1e-12)
    assert p[2] < 0


@pytest.mark.parametrize("p", [[0, 0, -50.0], [0, 0, -700.0], [500.0, 0, -300], [0, 0, 0]])
def test_unreachable_points_raise(p):
    with pytest.raises(UnreachableError, match="outside the reachable set"):
        inverse_kinematics(p, GEOM)


def test_unassemblable_joint_angles_raise():
    """With L2 = 250 mm and the arms horizontal the elbows are 310 mm from the axis:
    the three spheres do not meet."""
    short = DeltaGeometry(L2=250.0, workspace_center=(0, 0, -250.0), workspace_size=(20, 20, 20))
    with pytest.raises(UnreachableError, match="cannot assemble"):
        forward_kinematics([0.0, 0.0, 0.0], short)


@given(workspace_points())
def test_inverse_jacobian_matches_finite_differences_of_ik(p):
    theta = inverse_kinematics(p, GEOM)
    M = inverse_jacobian(theta, p, GEOM)
    h = 1e-4
    fd = np.empty((3, 3))
    for k in range(3):
        dp = np.zeros(3)
        dp[k] = h
        fd[:, k] = (inverse_kinematics(p + dp, GEOM) - inverse_kinematics(p - dp, GEOM)) / (2 * h)
    assert np.max(np.abs(M - fd)) <= 1e-6 * np.max(np.abs(fd))


def test_jacobians_have_the_vector_form():
    p = np.array([30.0, -40.0, -360.0])
    theta = inverse_kinematics(p, GEOM)
    J_x, J_q = jacobians(theta, p, GEOM)
    assert J_x.shape == (3, 3) and J_q.shape == (3, 3)
    np.testing.assert_allclose(J_q, np.diag(np.diag(J_q)))
    np.testing.assert_allclose(np.linalg.norm(J_x, axis=1), GEOM.L2, rtol=1e-12)


def test_singular_configuration_raises():
    """All three legs fully stretched: n_i ⟂ ∂C_i/∂θ, so J_q is singular."""
    reach = GEOM.L1 + GEOM.L2
    z = -math.sqrt(reach**2 - GEOM.R1**2)
    theta = np.full(3, math.atan2(-z / reach, -GEOM.R1 / reach))
    p = np.array([0.0, 0.0, z])
    with pytest.raises(SingularConfigurationError, match="J_q is singular"):
        jacobians(theta, p, GEOM)
    assert condition_number(theta, p, GEOM) == math.inf


def test_jacobians_reject_inconsistent_pose():
    theta = inverse_kinematics([0, 0, -350.0], GEOM)
    with pytest.raises(ValueError, match="not the forward kinematics"):
        jacobians(theta, [0, 0, -340.0], GEOM)


@pytest.mark.parametrize("bad", [[np.nan, 0, -300], [0, np.inf, -300], [0, 0, -np.inf]])
def test_nan_and_inf_are_rejected(bad):
    with pytest.raises(ValueError, match="NaN or Inf"):
        inverse_kinematics(bad, GEOM)
    with pytest.raises(ValueError, match="NaN or Inf"):
        forward_kinematics(bad, GEOM)


@pytest.mark.parametrize("shape", [(2,), (4,), (3, 3), (1, 3)])
def test_wrong_shapes_are_rejected(shape):
    with pytest.raises(ValueError, match="shape"):
        inverse_kinematics(np.zeros(shape) - 300.0, GEOM)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"R": -1.0},
        {"L2": 0.0},
        {"L1": math.nan},
        {"R": 30.0},
        {"L2": 250.0},
        {"workspace_size": (250, 250, -1)},
    ],
)
def test_geometry_is_validated(kwargs):
    with pytest.raises(ValueError):
        DeltaGeometry(**kwargs)


def test_geometry_is_frozen():
    with pytest.raises(AttributeError):
        GEOM.R = 10.0  # type: ignore[misc]


def test_inverse_jacobian_is_the_jacobians_quotient():
    """inverse_jacobian's plain-float path computes J_q⁻¹ J_x from jacobians()."""
    rng = np.random.default_rng(5)
    for p in rng.uniform(LO, HI, (100, 3)):
        theta = inverse_kinematics(p, GEOM)
        p_fk = forward_kinematics(theta, GEOM)
        J_x, J_q = jacobians(theta, p_fk, GEOM)
        np.testing.assert_allclose(
            inverse_jacobian(theta, p_fk, GEOM), J_x / np.diag(J_q)[:, None], rtol=1e-13
        )


def test_inverse_jacobian_raises_the_jacobians_errors():
    reach = GEOM.L1 + GEOM.L2
    z = -math.sqrt(reach**2 - GEOM.R1**2)
    theta = np.full(3, math.atan2(-z / reach, -GEOM.R1 / reach))
    with pytest.raises(SingularConfigurationError, match="J_q is singular"):
        inverse_jacobian(theta, [0.0, 0.0, z], GEOM)
    theta = inverse_kinematics([0, 0, -350.0], GEOM)
    with pytest.raises(ValueError, match="not the forward kinematics"):
        inverse_jacobian(theta, [0, 0, -340.0], GEOM)


def test_single_point_ik_matches_the_batch_inside_and_outside_the_reach():
    rng = np.random.default_rng(8)
    for p in rng.uniform(LO - 300.0, HI + 300.0, (300, 3)):
        try:
            expected = inverse_kinematics_batch(p, GEOM)
        except UnreachableError:
            with pytest.raises(UnreachableError, match="outside the reachable set"):
                inverse_kinematics(p, GEOM)
            continue
        np.testing.assert_allclose(inverse_kinematics(p, GEOM), expected, atol=1e-15)


# ---- the arm's joints (the 3D view draws them) ----------------------------------


@given(
    st.tuples(*(st.floats(float(LO[k]), float(HI[k])) for k in range(3))),
)
def test_legs_have_their_link_lengths_and_meet_fk(p_target):
    theta = inverse_kinematics(np.array(p_target), GEOM)
    p = forward_kinematics(theta, GEOM)
    B, E, P = arm_joint_positions(theta, p, GEOM)
    np.testing.assert_allclose(np.linalg.norm(E - B, axis=1), GEOM.L1, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(E - P, axis=1), GEOM.L2, rtol=0, atol=1e-6)
    # The base joints are in the base plane at radius R; the platform joints at radius r
    # around p, in the platform's (horizontal) plane.
    np.testing.assert_allclose(np.linalg.norm(B, axis=1), GEOM.R)
    np.testing.assert_allclose(B[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(P - p, axis=1), GEOM.r)
    np.testing.assert_allclose(P[:, 2], p[2])


def test_elbows_go_down_for_positive_theta():
    _, E, _ = arm_joint_positions(np.full(3, 0.3), np.zeros(3), GEOM)
    assert np.all(E[:, 2] < 0)


def test_parallelogram_rods_are_as_long_as_the_lower_arm():
    theta = inverse_kinematics(np.array([20.0, -30.0, -420.0]), GEOM)
    p = forward_kinematics(theta, GEOM)
    _, E, P = arm_joint_positions(theta, p, GEOM)
    tangent = np.array([1.0, 0.0, 0.0])
    seg = parallelogram_segments(E[0], P[0], tangent, 40.0)
    assert seg.shape == (4, 2, 3)
    np.testing.assert_allclose(np.linalg.norm(seg[:2, 1] - seg[:2, 0], axis=1), GEOM.L2, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(seg[2:, 1] - seg[2:, 0], axis=1), 40.0)
