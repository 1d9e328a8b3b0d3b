"""Eq (26): saturation, convergence rule, bad input, and a closed-loop toy."""

import numpy as np
import pytest

from csm_console.controller.control.preplan import preplan_grid
from csm_console.controller.math.camera_space import ViewParameterEstimator, csm_jacobian
from csm_console.controller.math.control_law import (
    ControlLawConfig,
    compute_joint_velocity,
    is_converged,
    saturate,
)
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    SingularConfigurationError,
    inverse_jacobian,
    inverse_kinematics,
)
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.sim.camera_model import default_camera_pair
from csm_console.controller.study.demo import toy_servo

GEOM = DeltaGeometry()
CAMS = default_camera_pair(GEOM.workspace_center)
GRID = preplan_grid(GEOM)
ESTIMATORS = [ViewParameterEstimator(GRID, cam.project(GRID)) for cam in CAMS]


def observe(p_base):
    """s = [u¹ v¹ u² v²] of a base-frame point in the true cameras, px."""
    return np.concatenate([cam.project(p_base) for cam in CAMS])


def views_for(s_star):
    return [est.fit(s_star[2 * c : 2 * c + 2]) for c, est in enumerate(ESTIMATORS)]


def test_closed_loop_toy_converges_with_both_jacobians():
    """20 random targets: both modes converge below 0.1 px; the paper's constant blocks
    take more cycles on average (the u·p3j terms it drops are not small)."""
    lo, hi = GEOM.workspace_bounds()
    rng = np.random.default_rng(11)
    cycles = {"exact": [], "paper": []}
    for _ in range(20):
        target = rng.uniform(lo + 10.0, hi - 10.0)
        for mode in cycles:
            run = toy_servo(GEOM.workspace_center, target, ControlLawConfig(jacobian_mode=mode))
            assert run.cycles is not None, f"{mode} mode stalled at {run.error_px[-1]} px"
            assert run.error_px[-1] < 0.1
            # 0.1 px is about 0.1 mm across the view at 1.5 m (f = 1600 px) and about
            # 2× that in depth (0.9 m baseline)
            assert run.error_mm[-1] < 0.3
            cycles[mode].append(run.cycles)
    mean = {mode: float(np.mean(c)) for mode, c in cycles.items()}
    print(f"mean cycles to 0.1 px: exact {mean['exact']:.1f}, paper {mean['paper']:.1f}")
    assert mean["paper"] > mean["exact"]


def test_law_realises_ke_plus_feedforward_in_camera_space():
    """Without saturation, J_csm ẋ = k·e + ṡ* (eq 25 with J_csm full column rank up to the
    least-squares residual)."""
    p = np.array([20.0, 10.0, -350.0])
    theta = inverse_kinematics(p, GEOM)
    s = observe(p)
    dp = np.array([1.0, -0.5, 0.7])
    s_star = observe(p + dp)
    Ps = views_for(s_star)
    ff = np.array([3.0, -1.0, 2.5, 0.5])
    out = compute_joint_velocity(theta, Ps, s, s_star, ff, GEOM, ControlLawConfig(k=2.0))
    J = csm_jacobian(Ps, p, "exact")
    rhs = 2.0 * (s_star - s) + ff
    np.testing.assert_allclose(J @ out.x_dot, J @ np.linalg.pinv(J) @ rhs, atol=1e-9)
    np.testing.assert_allclose(out.q_dot, inverse_jacobian(theta, p, GEOM) @ out.x_dot)
    assert not out.saturated


def test_feedforward_switch_ignores_the_target_velocity():
    p = np.array([0.0, 0.0, -330.0])
    theta = inverse_kinematics(p, GEOM)
    s = observe(p)
    Ps = views_for(s)
    on = compute_joint_velocity(theta, Ps, s, s, np.ones(4) * 50, GEOM, ControlLawConfig())
    off = compute_joint_velocity(
        theta, Ps, s, s, np.ones(4) * 50, GEOM, ControlLawConfig(feedforward=False)
    )
    assert np.abs(on.q_dot).max() > 0.01
    np.testing.assert_array_equal(off.q_dot, 0.0)


def test_saturation_scales_the_whole_vector():
    q, scale = saturate(np.array([6.0, -3.0, 1.5]), 3.0)
    np.testing.assert_allclose(q, [3.0, -1.5, 0.75])
    assert scale == 0.5
    q, scale = saturate(np.array([1.0, -2.0, 0.5]), 3.0)
    assert scale == 1.0


def test_large_error_saturates_at_the_joint_speed_limit():
    p = np.array([0.0, 0.0, -337.5])
    theta = inverse_kinematics(p, GEOM)
    s_star = observe(np.array([120.0, 120.0, -440.0]))
    out = compute_joint_velocity(
        theta,
        views_for(s_star),
        observe(p),
        s_star,
        None,
        GEOM,
        ControlLawConfig(k=50.0, drive=DriveLimits(max_joint_speed=1.0)),
    )
    assert out.saturated
    assert np.max(np.abs(out.q_dot)) == pytest.approx(1.0)


def test_convergence_test_needs_every_coordinate_below_threshold():
    assert is_converged([0.5, -0.9, 0.2, 0.99])
    assert not is_converged([0.5, -0.9, 0.2, 1.0])
    assert not is_converged([0.0, 0.0, 0.0, -1.5])


def test_stop_at_convergence_commands_zero_inside_one_pixel():
    p = np.array([0.0, 0.0, -337.5])
    theta = inverse_kinematics(p, GEOM)
    s = observe(p)
    s_star = s + np.array([0.6, -0.4, 0.5, 0.3])
    Ps = views_for(s_star)
    stop = compute_joint_velocity(
        theta, Ps, s, s_star, None, GEOM, ControlLawConfig(stop_at_convergence=True)
    )
    keep = compute_joint_velocity(theta, Ps, s, s_star, None, GEOM, ControlLawConfig())
    assert stop.converged and keep.converged
    np.testing.assert_array_equal(stop.q_dot, 0.0)
    assert np.abs(keep.q_dot).max() > 0


@pytest.mark.parametrize("field", ["theta", "s", "s_star", "s_star_dot", "P"])
def test_nan_anywhere_raises_instead_of_commanding(field):
    p = np.array([0.0, 0.0, -337.5])
    args = {
        "theta": inverse_kinematics(p, GEOM),
        "s": observe(p),
        "s_star": observe(p) + 5,
        "s_star_dot": np.zeros(4),
    }
    Ps = [P.copy() for P in views_for(args["s_star"])]
    if field == "P":
        Ps[1][0, 0] = np.nan
    else:
        args[field] = args[field].copy()
        args[field][1] = np.inf
    with pytest.raises(ValueError, match="NaN or Inf"):
        compute_joint_velocity(
            args["theta"],
            Ps,
            args["s"],
            args["s_star"],
            args["s_star_dot"],
            GEOM,
            ControlLawConfig(),
        )


def test_wrong_shapes_raise():
    p = np.array([0.0, 0.0, -337.5])
    theta = inverse_kinematics(p, GEOM)
    Ps = views_for(observe(p))
    with pytest.raises(ValueError, match="shape"):
        compute_joint_velocity(
            theta, Ps, observe(p)[:3], observe(p), None, GEOM, ControlLawConfig()
        )
    with pytest.raises(ValueError, match="at least 2 cameras"):
        compute_joint_velocity(
            theta, Ps[:1], observe(p)[:2], observe(p)[:2], None, GEOM, ControlLawConfig()
        )


def test_singular_configuration_raises():
    reach = GEOM.L1 + GEOM.L2
    z = -np.sqrt(reach**2 - GEOM.R1**2)
    theta = np.full(3, np.arctan2(-z / reach, -GEOM.R1 / reach))
    p = np.array([0.0, 0.0, z])
    s = np.array([300.0, 200.0, 330.0, 210.0])
    with pytest.raises(SingularConfigurationError):
        compute_joint_velocity(
            theta, views_for(s), s, s + 3, None, GEOM, ControlLawConfig(), p_base=p
        )


@pytest.mark.parametrize(
    "kwargs",
    [
        {"k": 0.0},
        {"k": np.nan},
        {"rcond": 2.0},
        {"drive": 3.0},
        {"jacobian_mode": "fast"},
    ],
)
def test_config_is_validated(kwargs):
    with pytest.raises(ValueError):
        ControlLawConfig(**kwargs)
