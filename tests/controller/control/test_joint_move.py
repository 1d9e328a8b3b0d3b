"""The planned joint move (csm_console.controller.control.joint_move) on the simulated robot."""

from __future__ import annotations

import numpy as np
import pytest

from csm_console.controller.control.clocks import VirtualClock
from csm_console.controller.control.joint_move import JointMove, JointMoveConfig
from csm_console.controller.control.loop import run_loop
from csm_console.controller.math.kinematics import inverse_kinematics
from csm_console.controller.sim.rig import SimRig
from csm_console.controller.study.experiments import profile_config


def test_the_move_arrives_within_its_limits() -> None:
    config = profile_config("paper")
    rig = SimRig(config, true_robot=SimRig.draw_robot(config, 0), noise_seed=0)
    goal = inverse_kinematics(np.array([-60.0, 50.0, -420.0]), config.nominal)
    limits = JointMoveConfig(max_speed=1.0, max_accel=5.0)
    move = JointMove(goal, config.period_s, limits)
    commands, thetas = [], []

    def on_cycle(obs, result) -> None:
        commands.append(result.q_dot)
        thetas.append(obs.encoders)

    run_loop(
        rig,
        move,
        VirtualClock(),
        config.period_s,
        config.exposure_s,
        should_stop=lambda t, last: move.done or move.failed or t > 20.0,
        on_cycle=on_cycle,
    )
    assert move.done and not move.failed
    assert np.max(np.abs(thetas[-1] - goal)) < limits.tolerance_rad
    assert np.max(np.abs(commands)) <= limits.max_speed + 1e-12
    assert move.duration_s > 0 and len(commands) * config.period_s < move.duration_s + 3.0


def test_bad_goals_and_limits_are_refused() -> None:
    with pytest.raises(ValueError):
        JointMove(np.array([0.0, np.nan, 0.0]), 0.048, JointMoveConfig())
    with pytest.raises(ValueError):
        JointMoveConfig(max_speed=0.0)
