"""Loop identification from the pre-plan's steps, the gain rule, and the planner's
approach, on simulated rigs whose servo, limits and latency are known."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from csm_console.controller.control.preplan import PreplanSamples
from csm_console.controller.math.gains import (
    PLANNER_ACCEL_MARGIN,
    PLANNER_JERK_FACTOR,
    derive_gains,
    phase_margin,
)
from csm_console.controller.math.identification import (
    JointModel,
    LoopModel,
    assumed_loop,
    fit_joint,
    identification_moves,
)
from csm_console.controller.math.kinematics import DeltaGeometry
from csm_console.controller.sim.rig import SimRig
from csm_console.controller.sim.robot import JointDynamics, RobotErrors, SimRobot, TrueRobot
from csm_console.controller.study.experiments import (
    TrialSpec,
    profile_config,
    run_preplan,
    run_trial,
    with_overrides,
)

PERIOD = 0.048
# the laggy rig's pre-plan (a module fixture) takes 15-90 s depending on the machine's load
pytestmark = pytest.mark.timeout(300)


def _step_log(dyn: JointDynamics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the identification steps on a simulated joint set, as the loop would."""
    robot = TrueRobot.draw(DeltaGeometry(), RobotErrors(), np.random.default_rng(3))
    sim = SimRobot(robot, dyn, (120.0, 0.0, -225.0))
    moves = identification_moves(PERIOD, dyn.max_speed)
    t, theta = [], []
    for k, cmd in enumerate(moves):
        sim.advance_to(k * PERIOD)
        t.append(k * PERIOD)
        theta.append(sim.encoders_at(k * PERIOD))
        sim.command(cmd, k * PERIOD + PERIOD + dyn.command_delay_s)
    return np.asarray(t), np.asarray(theta), moves


@pytest.mark.parametrize(
    ("tau", "speed", "accel", "extra"),
    [(0.04, 2.0, 30.0, 0.0), (0.08, 1.5, 15.0, 0.01), (0.03, 2.5, 40.0, 0.02)],
)
def test_joint_fit_recovers_known_servo(
    tau: float, speed: float, accel: float, extra: float
) -> None:
    dyn = JointDynamics(tau_s=tau, max_speed=speed, max_accel=accel, command_delay_s=extra)
    t, theta, moves = _step_log(dyn)
    model = fit_joint(t, theta[:, 0], moves[:, 0], PERIOD)
    print(
        f"τ {tau} s, {speed} rad/s, {accel} rad/s², delay {PERIOD + extra} s → "
        f"d {model.delay_s:.4f} τ {model.tau_s:.4f} v {model.max_speed:.3f} "
        f"a {model.max_accel:.2f} ± {model.max_accel_sigma:.2f}"
    )
    assert abs(model.delay_s - (PERIOD + extra)) < 0.005
    assert model.tau_s == pytest.approx(tau, rel=0.15)
    assert model.max_speed == pytest.approx(speed, rel=0.15)
    assert model.accel_limited  # every full step needs more than the limit
    assert model.max_accel == pytest.approx(accel, rel=0.15)
    assert model.delay_sigma_s >= 0 and model.tau_sigma_s >= 0


def test_joint_fit_sees_a_speed_limit_below_the_rated_one() -> None:
    """Rated 2.5 rad/s, but the drive only reaches 1.8: the steps hit the limit."""
    dyn = JointDynamics(tau_s=0.04, max_speed=1.8, max_accel=30.0)
    robot = TrueRobot.draw(DeltaGeometry(), RobotErrors(), np.random.default_rng(3))
    sim = SimRobot(robot, dyn, (120.0, 0.0, -225.0))
    moves = identification_moves(PERIOD, 2.5)
    t, theta = [], []
    for k, cmd in enumerate(moves):
        sim.advance_to(k * PERIOD)
        t.append(k * PERIOD)
        theta.append(sim.encoders_at(k * PERIOD))
        sim.command(cmd, (k + 1) * PERIOD)
    model = fit_joint(np.asarray(t), np.asarray(theta)[:, 1], moves[:, 1], PERIOD)
    assert model.speed_limited
    assert model.max_speed == pytest.approx(1.8, rel=0.1)


@pytest.mark.parametrize(("accel", "limited"), [(30.0, False), (12.0, True)])
def test_joint_fit_of_steps_ramped_by_a_safety_filter(accel: float, limited: bool) -> None:
    """The console's safety filter ramps the steps at 30 rad/s² (what the drives are sent,
    and fitted): a 30 rad/s² drive is then never pushed to its limit — reported as not
    reached, at least what the ramp demanded — while a 12 rad/s² one still is."""
    dyn = JointDynamics(tau_s=0.04, max_speed=2.0, max_accel=accel)
    robot = TrueRobot.draw(DeltaGeometry(), RobotErrors(), np.random.default_rng(3))
    sim = SimRobot(robot, dyn, (120.0, 0.0, -225.0))
    asked = identification_moves(PERIOD, 2.0)[:, 0]
    ramp = 30.0 * PERIOD  # the largest change of the command per cycle
    sent = np.zeros_like(asked)
    t, theta = [], []
    for k, cmd in enumerate(asked):
        last = sent[k - 1] if k else 0.0
        sent[k] = last + np.clip(cmd - last, -ramp, ramp)
        sim.advance_to(k * PERIOD)
        t.append(k * PERIOD)
        theta.append(sim.encoders_at(k * PERIOD))
        sim.command(np.full(3, sent[k]), (k + 1) * PERIOD)
    model = fit_joint(np.asarray(t), np.asarray(theta)[:, 0], sent, PERIOD)
    print(f"a {accel} rad/s² → {model.max_accel:.2f}, limited {model.accel_limited}")
    assert abs(model.delay_s - PERIOD) < 0.005
    assert model.tau_s == pytest.approx(0.04, rel=0.15)
    assert model.accel_limited is limited
    if limited:
        assert model.max_accel == pytest.approx(accel, rel=0.15)
    else:
        assert model.max_accel >= 0.9 * accel


def test_fit_joint_refuses_bad_logs() -> None:
    with pytest.raises(ValueError, match="no motion"):
        fit_joint(np.arange(20) * PERIOD, np.zeros(20), np.zeros(20), PERIOD)
    with pytest.raises(ValueError, match="NaN"):
        fit_joint(np.arange(20) * PERIOD, np.full(20, np.nan), np.ones(20), PERIOD)


@pytest.fixture(scope="module")
def laggy_preplan() -> tuple[object, object, PreplanSamples]:
    """A coarse pre-plan on a rig with a 60 ms servo, 25 ms camera latency, 10 ms drive
    delay and 20 rad/s²."""
    config = with_overrides(
        profile_config("paper"),
        {
            "camera_latency_s": 0.025,
            "dynamics": {"tau_s": 0.06, "max_accel": 20.0, "command_delay_s": 0.01},
        },
    )
    robot = SimRig.draw_robot(config, 5)
    samples, _ = run_preplan(config, robot, 6, "laggy")
    return config, robot, samples


def test_preplan_identifies_the_loop(laggy_preplan: tuple[object, object, PreplanSamples]) -> None:
    _, _, samples = laggy_preplan
    loop = samples.loop
    assert loop is not None and loop.identified, samples.loop_note
    assert abs(loop.camera_latency_s - 0.025) < 0.005
    for joint in loop.joints:
        assert abs(joint.delay_s - (PERIOD + 0.01)) < 0.005
        assert joint.tau_s == pytest.approx(0.06, rel=0.15)
        assert joint.max_accel == pytest.approx(20.0, rel=0.15)
        assert joint.max_speed == pytest.approx(2.0, rel=0.15)


def test_identification_is_saved_and_old_preplans_still_load(
    laggy_preplan: tuple[object, object, PreplanSamples], tmp_path: object
) -> None:
    from pathlib import Path

    _, _, samples = laggy_preplan
    path = Path(str(tmp_path)) / "pp.json"
    samples.save(path)
    again = PreplanSamples.load(path)
    assert again.loop == samples.loop
    doc = json.loads(path.read_text())
    del doc["loop"], doc["loop_note"]  # as saved before identification existed
    path.write_text(json.dumps(doc))
    old = PreplanSamples.load(path)
    assert old.loop is None
    assert "without loop identification" in old.loop_note


def test_gain_rule_meets_its_phase_margin_and_slows_down_with_delay() -> None:
    loop = assumed_loop(PERIOD, 2.0, 30.0)
    fast = derive_gains(loop, PERIOD)
    slow = derive_gains(loop, PERIOD, predicted=False)
    pm, _ = phase_margin(fast.k, fast.k_i, fast.dead_time_s, loop.tau_s)
    assert np.degrees(pm) == pytest.approx(55.0, abs=0.5)
    assert slow.k < fast.k  # more dead time, lower gain
    laggy = LoopModel(
        (replace(loop.joints[0], tau_s=0.08),) * 3, 0.03, 0.001, 0.005, identified=True
    )
    assert derive_gains(laggy, PERIOD).k < fast.k
    # the delay's uncertainty is left to the margin: an identified loop equal to the
    # assumed one but for its σ gets the assumed loop's gain
    unsure = replace(loop, joints=(replace(loop.joints[0], delay_sigma_s=0.003),) * 3)
    assert derive_gains(unsure, PERIOD).k == pytest.approx(fast.k)
    with pytest.raises(ValueError):
        derive_gains(loop, PERIOD, phase_margin_deg=95.0)


def test_planner_limits_are_the_identified_ones_with_their_margins() -> None:
    """The planner plans with a share of the identified acceleration, capped by the
    drives' rated one, and a jerk limit that builds that acceleration up in
    (τ + T/2) / jerk_factor."""
    loop = assumed_loop(PERIOD, 2.0, 30.0)
    tau = loop.tau_s
    base = derive_gains(loop, PERIOD, accel_margin=0.9, jerk_factor=1.0)
    assert base.max_accel == pytest.approx(0.9 * 30.0)
    assert base.max_jerk == pytest.approx(0.9 * 30.0 / (tau + 0.5 * PERIOD))
    harder = derive_gains(loop, PERIOD, accel_margin=1.0, jerk_factor=2.0)
    assert harder.max_accel == pytest.approx(30.0)
    assert harder.max_jerk == pytest.approx(2.0 * 30.0 / (tau + 0.5 * PERIOD))
    own = derive_gains(loop, PERIOD)  # the controller's own margins
    assert own.max_jerk == pytest.approx(PLANNER_JERK_FACTOR * own.max_accel / (tau + 0.5 * PERIOD))
    assert own.max_accel == pytest.approx(PLANNER_ACCEL_MARGIN * 30.0)
    assert harder.k == pytest.approx(base.k)  # the servo's gain does not change with them
    capped = derive_gains(loop, PERIOD, accel_margin=1.0, rated_accel=20.0)
    assert capped.max_accel == pytest.approx(20.0)
    with pytest.raises(ValueError, match="max_jerk"):
        derive_gains(loop, PERIOD, jerk_factor=0.0)


def test_an_acceleration_limit_the_steps_never_reached_is_the_rated_one() -> None:
    """A joint whose steps were not seen to hit an acceleration limit has none
    identified (``max_accel`` is then what the steps demanded): the servo model and the
    planner take the drive's rated limit for it, or the demand where that is more or
    none is rated. A limit the steps did hit stays the identified one, rated or not."""

    def joint(accel: float, limited: bool) -> JointModel:
        return JointModel(PERIOD, 0.001, 0.06, 0.002, 1.7, 0.0, accel, 0.0, False, limited)

    lag_bound = LoopModel((joint(28.0, False),) * 3, 0.0, 0.0, 0.0)
    assert lag_bound.max_accel == pytest.approx(28.0)  # what the steps demanded, as reported
    assert lag_bound.accel_limit(38.0) == pytest.approx(38.0)
    # rated below the demand (a ramp's): the demand, which planned better than the
    # rated value on laggy-camera's robots 3-5 (docs/loop-identification.md §4)
    assert lag_bound.accel_limit(20.0) == pytest.approx(28.0)
    assert lag_bound.accel_limit() == pytest.approx(28.0)  # no rated limit: the demand
    mixed = LoopModel((joint(28.0, False), joint(35.0, True), joint(33.0, True)), 0.0, 0.0, 0.0)
    assert mixed.accel_limit(38.0) == pytest.approx(33.0)  # the slowest joint's
    assert mixed.accel_limit(30.0) == pytest.approx(30.0)  # the unidentified one's, rated
    assert mixed.accel_limit(20.0) == pytest.approx(28.0)  # its demand, above the rating
    assert LoopModel((joint(33.0, True),) * 3, 0.0, 0.0, 0.0).accel_limit(20.0) == 33.0
    gains = derive_gains(lag_bound, PERIOD, rated_accel=38.0)
    assert gains.max_accel == pytest.approx(PLANNER_ACCEL_MARGIN * 38.0)
    assert derive_gains(lag_bound, PERIOD).max_accel == pytest.approx(PLANNER_ACCEL_MARGIN * 28.0)


def test_controller_config_refuses_planner_margins_out_of_range() -> None:
    from csm_console.controller.control.controllers import improved_config

    for bad in ({"planner_accel_margin": 0.0}, {"planner_accel_margin": 1.5}):
        with pytest.raises(ValueError, match="planner_accel_margin"):
            improved_config(**bad)
    for bad_jerk in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="planner_jerk_factor"):
            improved_config(planner_jerk_factor=bad_jerk)


def test_joint_model_refuses_nonsense() -> None:
    with pytest.raises(ValueError, match="tau_s"):
        JointModel(0.05, 0.0, -0.01, 0.0, 2.0, 0.0, 30.0, 0.0, False, False)


def test_step_approach_has_no_overshoot_off_the_speed_limit(
    laggy_preplan: tuple[object, object, PreplanSamples],
) -> None:
    """A static target 200 mm away: the approach saturates the drives, then comes off
    the speed limit without overshooting (the error never grows back past 1 mm once it
    has fallen below it... and never exceeds 2 mm of overshoot at all)."""
    config, robot, samples = laggy_preplan
    target = (-60.0, 40.0, -420.0)
    spec = TrialSpec("improved", "static", 11, 0.0, "own", target=target)
    result = run_trial(spec, config, robot, samples)  # type: ignore[arg-type]
    assert result.metrics["completed"] == 1.0
    assert result.metrics["error_mm"] < 0.5
    saturated = np.max(np.abs(result.q_dot), axis=1) >= 0.9 * 2.0
    assert saturated.any(), "the step should reach the drives' speed limit"
    d = result.ee_mm - result.target_mm
    start = result.target_mm[0] - result.ee_mm[0]
    along = d @ (start / np.linalg.norm(start))  # > 0: past the target
    assert along.max() < 2.0


def _belt_offset(config: object, robot: object, samples: PreplanSamples, integral: bool) -> float:
    """Mean along-belt offset (mm) over the last 2 s of a 10 s belt without ripple."""
    from csm_console.controller.control.clocks import VirtualClock
    from csm_console.controller.control.loop import run_loop
    from csm_console.controller.sim.scenes import ConveyorScene
    from csm_console.controller.study.trials import make_controller

    cfg = config  # a RigConfig
    scene = ConveyorScene(speed=10.0, ripple=0.0, x_start=-50.0, x_end=50.0)
    rig = SimRig(cfg, true_robot=robot, noise_seed=21, scene=scene)  # type: ignore[arg-type]
    spec = TrialSpec(
        "improved",
        "conveyor",
        21,
        0.0,
        "own",
        kalman=False,
        speed=10.0,
        overrides=(("integral", integral),),
    )
    ctrl = make_controller(
        spec,
        cfg.nominal,  # type: ignore[attr-defined]
        samples,
        cfg.period_s,  # type: ignore[attr-defined]
        rig.drive_limits,
    )
    ctrl.track_marker()
    ctrl.start()
    offsets: list[float] = []

    def on_cycle(obs: object, result: object) -> None:
        t = obs.t  # type: ignore[attr-defined]
        if t > scene.duration_s - 2.0:
            truth = rig.truth_at(t + 0.5 * cfg.exposure_s)  # type: ignore[attr-defined]
            offsets.append(float(truth.end_effector[0] - truth.target[0]))

    run_loop(
        rig,
        ctrl,
        VirtualClock(),
        cfg.period_s,  # type: ignore[attr-defined]
        cfg.exposure_s,  # type: ignore[attr-defined]
        should_stop=lambda t, last: t >= scene.duration_s,
        on_cycle=on_cycle,
    )
    return float(np.mean(offsets))


def test_integral_action_removes_the_steady_offset_on_a_constant_belt(
    laggy_preplan: tuple[object, object, PreplanSamples],
) -> None:
    """A proportional law leaves Δv / k behind a constant-velocity target when the
    feed-forward is off by Δv — here by the whole belt speed (Kalman feed-forward off,
    10 mm/s: the offset, ~1.2 mm, stays below the planner's 2 mm blend, where the integral
    acts; a larger one is the planner's);
    the integral action takes it away."""
    config, robot, samples = laggy_preplan
    with_integral = _belt_offset(config, robot, samples, True)  # improved's option, off
    without = _belt_offset(config, robot, samples, False)
    print(f"steady along-belt offset: {with_integral:+.3f} mm with, {without:+.3f} mm without")
    assert abs(without) > 0.8  # ≈ v / k
    assert abs(with_integral) < 0.2 * abs(without)
