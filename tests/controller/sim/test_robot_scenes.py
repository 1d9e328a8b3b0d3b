"""The simulated robot's dynamics and the scenes' target motion."""

import math

import numpy as np
import pytest

from csm_console.controller.control.preplan import preplan_grid
from csm_console.controller.math.kinematics import DeltaGeometry, forward_kinematics
from csm_console.controller.sim.robot import JointDynamics, RobotErrors, SimRobot, TrueRobot
from csm_console.controller.sim.scenes import (
    FREEHAND_PATHS,
    ConveyorScene,
    FreehandScene,
    StaticScene,
)

GEOM = DeltaGeometry()


def test_drawn_robot_differs_from_nominal_with_a_few_mm_open_loop_error():
    robot = TrueRobot.draw(GEOM, RobotErrors(), np.random.default_rng(0))
    assert robot.geometry != GEOM
    err = robot.open_loop_errors(GEOM, preplan_grid(GEOM))
    print(f"seed 0 open-loop error: mean {err.mean():.2f} mm, max {err.max():.2f} mm")
    assert 2.0 <= err.mean() <= 5.0


def test_perfect_robot_has_no_open_loop_error():
    robot = TrueRobot.draw(GEOM, RobotErrors(0.0, 0.0, 0.0), np.random.default_rng(0))
    assert np.max(robot.open_loop_errors(GEOM, preplan_grid(GEOM))) < 1e-9


def make_robot(**dyn):
    robot = TrueRobot.draw(GEOM, RobotErrors(), np.random.default_rng(1))
    return SimRobot(robot, JointDynamics(**dyn), GEOM.workspace_center)


def test_joint_velocity_follows_command_with_first_order_lag():
    sim = make_robot(max_accel=1e6)
    sim.command([0.5, 0.5, 0.5], 0.0)
    sim.advance_to(0.040)
    # after one time constant: 1 − e⁻¹ of the command (Euler-integrated)
    assert sim.omega == pytest.approx(np.full(3, 0.5 * (1 - math.exp(-1))), rel=0.03)
    sim.advance_to(0.4)
    assert sim.omega == pytest.approx(np.full(3, 0.5), rel=1e-3)


def test_speed_and_acceleration_limits():
    sim = make_robot()
    limit = JointDynamics().max_speed
    sim.command([10.0, -10.0, 0.0], 0.0)
    sim.advance_to(0.02)
    assert np.all(np.abs(sim.omega[:2]) <= 30.0 * 0.02 + 1e-9)
    sim.advance_to(0.3)
    assert np.abs(sim.omega[:2]) == pytest.approx([limit, limit], rel=0.02)
    assert np.all(np.abs(sim.omega) <= limit)


def test_stiction_ignores_tiny_commands():
    sim = make_robot()
    before = sim.theta
    sim.command([0.0015, -0.0019, 0.001], 0.0)
    sim.advance_to(1.0)
    np.testing.assert_array_equal(sim.theta, before)


def test_commands_take_effect_at_their_time():
    sim = make_robot()
    sim.command([1.0, 0.0, 0.0], 0.048)
    sim.advance_to(0.048)
    assert sim.omega[0] == 0.0
    sim.advance_to(0.06)
    assert sim.omega[0] > 0.0


def test_encoders_are_quantised_and_offset():
    sim = make_robot()
    reading = sim.encoders_at(sim.t)
    step = math.radians(0.01)
    np.testing.assert_allclose(reading / step, np.round(reading / step), atol=1e-9)
    offsets = np.asarray(sim.true_robot.encoder_offsets)
    assert np.max(np.abs(reading - offsets - sim.theta)) <= step / 2 + 1e-12


def test_positions_are_the_true_forward_kinematics():
    sim = make_robot()
    sim.command([0.3, -0.2, 0.1], 0.0)
    sim.advance_to(0.2)
    np.testing.assert_allclose(
        sim.positions_at(sim.t)[0], forward_kinematics(sim.theta, sim.true_robot.geometry)
    )


def test_nan_command_is_refused():
    with pytest.raises(ValueError, match="finite"):
        make_robot().command([np.nan, 0, 0], 0.0)


def test_static_scene_does_not_move():
    scene = StaticScene(position=(10.0, 20.0, -400.0))
    np.testing.assert_array_equal(scene.target_at([0.0, 3.0]), [[10, 20, -400], [10, 20, -400]])


def test_conveyor_moves_at_its_speed_with_ripple():
    scene = ConveyorScene(speed=95.0, phase=0.3)
    t = np.linspace(0, scene.duration_s, 2001)
    x = scene.target_at(t)
    v = np.diff(x[:, 0]) / np.diff(t)
    assert x[0, 0] == pytest.approx(-120.0) and x[-1, 0] == pytest.approx(120.0, abs=0.5)
    assert np.mean(v) == pytest.approx(95.0, rel=0.03)
    assert 0.08 < (v.max() - v.min()) / 95.0 < 0.11  # ±5 % ripple
    assert np.all(x[:, 2] == -420.0)


@pytest.mark.parametrize("path", FREEHAND_PATHS)
def test_freehand_paths_stay_in_the_workspace_move_then_hold(path):
    scene = FreehandScene(path=path, seed=3)
    lo, hi = GEOM.workspace_bounds()
    t = np.arange(0.0, scene.duration_s, 0.01)
    X = scene.target_at(t)
    assert np.all(X >= lo) and np.all(X <= hi)
    hold = X[t > scene.moving_s + 0.3]
    assert np.max(np.ptp(hold, axis=0)) < 1e-9
    moving = t < scene.moving_s
    speed = np.linalg.norm(np.diff(X[moving], axis=0), axis=1) / 0.01
    assert 40.0 < np.median(speed) < 110.0
    assert scene.hold_s == 3.0


def test_a_robot_moved_from_outside_keeps_its_history() -> None:
    """SimRobot.place and .record: a robot whose joints something else moves (the AVR
    rig's simulated board) renders and reports what was recorded."""
    from csm_console.controller.sim.rig import RigConfig, SimRig
    from csm_console.controller.sim.robot import SimRobot

    config = RigConfig()
    robot = SimRobot(SimRig.draw_robot(config, 0), config.dynamics, config.home())
    robot.place([0.1, 0.2, 0.3])
    np.testing.assert_allclose(robot.angles_at(0.0)[0], [0.1, 0.2, 0.3])
    assert robot.record(0.01, [0.11, 0.2, 0.29])
    assert not robot.record(0.01, [0.5, 0.5, 0.5])  # not after the last: nothing
    np.testing.assert_allclose(robot.angles_at(0.005)[0], [0.105, 0.2, 0.295])
    np.testing.assert_allclose(robot.omega, [1.0, 0.0, -1.0])
    with pytest.raises(ValueError, match="finite"):
        robot.record(0.02, [0.1, float("nan"), 0.3])
    with pytest.raises(ValueError, match="moved already"):
        robot.place([0.0, 0.0, 0.0])
