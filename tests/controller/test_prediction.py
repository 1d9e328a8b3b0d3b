"""The Smith predictor's joint model against the identification's numerical one."""

import numpy as np
import pytest

from controller.identification import simulate_joints
from controller.prediction import advance_joints, command_at


@pytest.mark.parametrize(("tau", "accel"), [(0.08, 15.0), (0.04, 30.0), (0.02, np.inf)])
def test_advance_joints_matches_the_identification_model(tau, accel):
    """Commands that saturate the acceleration (a step of 1.5 rad/s needs 1.5/τ) and
    commands that do not, held a period each: the closed form (P1, P2) against
    simulate_joints' fine Euler integration of ω̇ = clip((c − ω)/τ, ±a)."""
    period, vmax = 0.048, 1.5
    rng = np.random.default_rng(2)
    cmds = np.concatenate([[1.5, 1.5, 1.5, -0.4, -0.4], rng.uniform(-1.5, 1.5, 10)])
    t_cmd = period * np.arange(len(cmds))
    schedule = [(float(t), np.full(3, c)) for t, c in zip(t_cmd, cmds, strict=True)]
    t_out = np.linspace(0.0, t_cmd[-1], 40)
    ref = simulate_joints(t_cmd, cmds, t_out, 0.0, tau, vmax, accel, dt=2e-5)[0]
    theta, omega, t_prev, got = np.zeros(3), np.zeros(3), 0.0, []
    for t in t_out:
        theta, omega = advance_joints(theta, omega, t_prev, t, schedule, tau, vmax, accel)
        t_prev = t
        got.append(theta[0])
    err = np.max(np.abs(np.array(got) - ref))
    print(f"τ {tau} s, a {accel} rad/s²: worst |Δθ| {err:.2e} rad")
    assert err < 1e-4  # the Euler reference's own step error
    # and the unlimited model is not good enough where the acceleration saturates
    if np.isfinite(accel):
        th_free, _ = advance_joints(np.zeros(3), np.zeros(3), 0.0, t_out[-1], schedule, tau, vmax)
        assert abs(th_free[0] - ref[-1]) > 10 * err


def test_command_at_and_going_backwards():
    schedule = [(0.1, np.ones(3)), (0.2, 2 * np.ones(3))]
    assert command_at(schedule, 0.05).tolist() == [0.0, 0.0, 0.0]
    assert command_at(schedule, 0.15).tolist() == [1.0, 1.0, 1.0]
    with pytest.raises(ValueError, match="forward"):
        advance_joints(np.zeros(3), np.zeros(3), 1.0, 0.5, schedule, 0.04, 2.0)
