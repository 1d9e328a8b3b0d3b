"""The intercept's landing (csm_console/controller/control/intercept.py, eqs L1–L3) against the
servo model the Smith predictor uses (csm_console/controller/math/prediction.py), and the planner's
choice between it and ruckig's plan."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from csm_console.controller.control.controllers import ControllerConfig
from csm_console.controller.control.intercept import InterceptPlanner, JointLimits, Landing
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    inverse_jacobian,
    inverse_kinematics,
)
from csm_console.controller.math.prediction import advance_joints

TAU, T, SPEED, ACCEL = 0.05, 0.048, 2.0, 30.0


def _land(gap: np.ndarray, speed_gap: np.ndarray, goal_speed: np.ndarray, holds: int):
    """Receding horizon through the servo model (acceleration limit included): the
    joints' gaps to θ_g + ω_g t after each hold, and each hold's (c, ω at its start)."""
    landing = Landing(TAU, T, holds)
    theta, omega = gap.copy(), speed_gap + goal_speed  # θ_g(0) = 0
    gaps, holds_seen = [], []
    for k in range(holds + 3):
        t = k * T
        plan = landing.command(theta - goal_speed * t, omega - goal_speed, goal_speed, SPEED, ACCEL)
        assert plan is not None, f"the landing became infeasible at hold {k}"
        c, landed = plan
        assert 0 <= landed <= holds
        holds_seen.append((c, omega.copy()))
        theta, omega = advance_joints(theta, omega, t, t + T, [(t, c)], TAU, 10.0, ACCEL)
        gaps.append((theta - goal_speed * (t + T), omega - goal_speed))
    return gaps, holds_seen


def test_the_landing_reaches_the_targets_state_within_its_horizon() -> None:
    goal_speed = np.array([0.4, -0.3, 0.1])
    gap = np.array([-0.02, 0.015, 0.004])  # rad
    speed_gap = np.array([0.5, -0.2, 0.0])  # rad/s, closing on joint 0 already
    gaps, holds_seen = _land(gap, speed_gap, goal_speed, holds=4)
    worst = [float(np.abs(th).max()) for th, _ in gaps]
    # each cycle's plan lands at its horizon; re-planned every hold (the horizon moves
    # on, and each change of the command costs), the gaps close over the holds: from
    # 7e-3 rad after the first to ~0.04 mm at the platform (2e-4 rad) after seven
    assert worst[0] < 1e-2 and worst[-1] < worst[0] / 20
    assert all(b < a for a, b in itertools.pairwise(worst[2:]))
    assert worst[6] < 3e-4 and float(np.abs(gaps[6][1]).max()) < 1e-2
    for c, omega in holds_seen:
        assert np.abs(c).max() <= SPEED + 1e-9
        # the model holds only while the acceleration limit stays out of play
        assert np.abs(c - omega).max() <= ACCEL * TAU + 1e-6


def test_a_gap_the_limits_cannot_close_in_time_is_left_to_ruckig() -> None:
    landing = Landing(TAU, T, 4)
    # 0.5 rad in four holds would need more than 2 rad/s
    far = landing.command(np.array([-0.5, 0.0, 0.0]), np.zeros(3), np.zeros(3), SPEED, ACCEL)
    assert far is None

    geom = DeltaGeometry()
    limits = JointLimits(SPEED, ACCEL, ACCEL / (TAU + 0.5 * T))
    target = np.array([20.0, -10.0, -400.0])
    velocity = np.array([100.0, 0.0, 0.0])
    theta_goal = inverse_kinematics(target, geom)
    omega_goal = inverse_jacobian(theta_goal, target, geom) @ velocity
    planner = InterceptPlanner(landing)
    near = planner.plan(
        theta_goal + 0.002, omega_goal, np.zeros(3), target, velocity, geom, limits, TAU
    )
    assert near.landing and 0 < near.duration_s <= 4 * T + 1e-12
    # a still target (the controller's call) is left to ruckig's jerk-limited end
    still = planner.plan(
        theta_goal + 0.002, omega_goal, np.zeros(3), target, velocity, geom, limits, TAU, land=False
    )
    assert not still.landing
    start = inverse_kinematics(np.array([-80.0, 40.0, -380.0]), geom)
    away = planner.plan(start, np.zeros(3), np.zeros(3), target, velocity, geom, limits, TAU)
    assert not away.landing and away.duration_s > 4 * T
    assert np.abs(away.q_dot).max() <= SPEED + 1e-9


def test_a_gentle_brake_sets_off_at_full_acceleration_and_brakes_within_its_limit() -> None:
    """JointLimits.brake_accel bounds the acceleration against each joint's travel to
    its goal, max_accel the acceleration along it (ruckig's asymmetric limits)."""
    geom = DeltaGeometry()
    brake = 4.0
    full = JointLimits(SPEED, ACCEL, ACCEL / (TAU + 0.5 * T))
    gentle = JointLimits(SPEED, ACCEL, ACCEL / (TAU + 0.5 * T), brake_accel=brake)
    lo, hi = gentle.bounds(np.array([0.3, -0.2, 0.0]))
    assert lo.tolist() == [-brake, -ACCEL, -brake] and hi.tolist() == [ACCEL, brake, ACCEL]
    start = inverse_kinematics(np.array([-80.0, 40.0, -380.0]), geom)
    target = np.array([60.0, -30.0, -420.0])
    travel = inverse_kinematics(target, geom) - start
    peaks = {}
    for name, limits in (("full", full), ("gentle", gentle)):
        planner = InterceptPlanner(None)
        plan = planner.plan(start, np.zeros(3), np.zeros(3), target, np.zeros(3), geom, limits, TAU)
        times = np.linspace(0.0, plan.duration_s, 400)
        acc = np.array([planner.traj.at_time(t)[2] for t in times]) * np.sign(travel)
        peaks[name] = (float(acc.max()), float(-acc.min()), plan.duration_s)
    # along the travel the gentle plan sets off at (close to) the drives' acceleration
    # (ruckig synchronises the joints, so the slowest alone may reach it); against it
    # it brakes within its limit, and takes longer
    assert peaks["gentle"][0] > 5 * brake
    assert peaks["gentle"][1] <= brake + 1e-6 < peaks["full"][1]
    assert peaks["gentle"][2] > peaks["full"][2]


def test_bad_landing_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="2 holds"):
        Landing(TAU, T, 1)
    with pytest.raises(ValueError, match="τ > 0"):
        Landing(0.0, T, 4)
    with pytest.raises(ValueError, match="landing_holds"):
        ControllerConfig(landing_holds=1)
