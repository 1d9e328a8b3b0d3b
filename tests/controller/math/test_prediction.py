"""The servo model's exact solution (eqs P1–P2) — the Smith predictor's, the
identification's batch of candidates and the simulator's drives — against a fine Euler
integration of ω̇ = clip((c − ω)/τ, ±a) written out here."""

import numpy as np
import pytest

from csm_console.controller.math.identification import simulate_joints
from csm_console.controller.math.kinematics import DeltaGeometry
from csm_console.controller.math.prediction import advance_joints, command_at
from csm_console.controller.sim.robot import JointDynamics, RobotErrors, SimRobot, TrueRobot

PERIOD, VMAX = 0.048, 1.5


def _euler(t_cmd, cmds, t_out, tau, accel, dt=1e-5):
    """θ(t_out) − θ(t_out[0]) from rest, each command acting from its time on."""
    omega = theta = 0.0
    out, t, j = [], float(t_out[0]), 0
    while j < len(t_out):
        if t >= t_out[j] - 1e-12:
            out.append(theta)
            j += 1
            continue
        k = np.searchsorted(t_cmd, t + 1e-12, side="right") - 1
        c = float(np.clip(cmds[k], -VMAX, VMAX)) if k >= 0 else 0.0
        omega += float(np.clip((c - omega) / tau, -accel, accel)) * dt
        theta += omega * dt
        t += dt
    return np.array(out)


def _commands():
    """Commands that saturate the acceleration (a step of 1.5 rad/s needs 1.5/τ) and
    commands that do not, held a period each."""
    rng = np.random.default_rng(2)
    cmds = np.concatenate([[1.5, 1.5, 1.5, -0.4, -0.4], rng.uniform(-1.5, 1.5, 10)])
    return PERIOD * np.arange(len(cmds)), cmds


@pytest.mark.parametrize(("tau", "accel"), [(0.08, 15.0), (0.04, 30.0), (0.02, np.inf)])
def test_the_exact_solutions_match_a_fine_integration(tau, accel):
    t_cmd, cmds = _commands()
    t_out = np.linspace(0.0, t_cmd[-1], 40)
    ref = _euler(t_cmd, cmds, t_out, tau, accel)

    schedule = [(float(t), np.full(3, c)) for t, c in zip(t_cmd, cmds, strict=True)]
    theta, omega, t_prev, got = np.zeros(3), np.zeros(3), 0.0, []
    for t in t_out:
        theta, omega = advance_joints(theta, omega, t_prev, t, schedule, tau, VMAX, accel)
        t_prev = t
        got.append(theta[0])
    batch = simulate_joints(t_cmd, cmds, t_out, [0.0, 0.0], tau, VMAX, accel)
    errs = {
        "predictor": np.max(np.abs(np.array(got) - ref)),
        "identification": np.max(np.abs(batch - ref)),
    }
    if np.isfinite(accel):  # the simulated drive (its own substeps, no encoder steps)
        dyn = JointDynamics(tau_s=tau, max_speed=VMAX, max_accel=accel, encoder_resolution_deg=0)
        robot = TrueRobot.draw(DeltaGeometry(), RobotErrors(), np.random.default_rng(0))
        sim = SimRobot(robot, dyn, (0.0, 0.0, -250.0))
        for t, c in zip(t_cmd, cmds, strict=True):
            sim.command(np.full(3, c), float(t))
        th0, sim_th = sim.theta[0], []
        for t in t_out:
            sim.advance_to(float(t))
            sim_th.append(sim.theta[0] - th0)
        errs["simulator"] = np.max(np.abs(np.array(sim_th) - ref))
    print(
        f"τ {tau} s, a {accel} rad/s²: worst |Δθ| "
        + ", ".join(f"{k} {v:.1e}" for k, v in errs.items())
    )
    assert max(errs.values()) < 5e-5  # the Euler reference's own step error (ω·dt)
    # and the unlimited model is not good enough where the acceleration saturates
    if np.isfinite(accel):
        th_free, _ = advance_joints(np.zeros(3), np.zeros(3), 0.0, t_out[-1], schedule, tau, VMAX)
        assert abs(th_free[0] - ref[-1]) > 100 * max(errs.values())


def test_the_candidates_delay_shifts_the_response():
    t_cmd, cmds = _commands()
    t_out = np.linspace(0.1, t_cmd[-1], 30)
    late = simulate_joints(t_cmd, cmds, t_out, [0.0, 0.012], 0.04, VMAX, 30.0)
    shifted = simulate_joints(t_cmd + 0.012, cmds, t_out, 0.0, 0.04, VMAX, 30.0)[0]
    assert np.allclose(late[1], shifted, atol=1e-12)
    assert not np.allclose(late[0], late[1], atol=1e-3)


def test_command_at_and_going_backwards():
    schedule = [(0.1, np.ones(3)), (0.2, 2 * np.ones(3))]
    assert command_at(schedule, 0.05).tolist() == [0.0, 0.0, 0.0]
    assert command_at(schedule, 0.15).tolist() == [1.0, 1.0, 1.0]
    with pytest.raises(ValueError, match="forward"):
        advance_joints(np.zeros(3), np.zeros(3), 1.0, 0.5, schedule, 0.04, 2.0)
