"""The control loop on the simulated rig: convergence, controller comparison, state
machine, faults, and the pre-plan's persistence."""

import json
import math

import numpy as np
import pytest

from csm_console.controller.control.clocks import VirtualClock
from csm_console.controller.control.controller_config import STILL_STEP_RAD_S
from csm_console.controller.control.controllers import CSMController, improved_config, paper_config
from csm_console.controller.control.cycle import LoopState
from csm_console.controller.control.loop import run_loop
from csm_console.controller.control.preplan import PreplanSamples, preplan_grid
from csm_console.controller.control.rig import Observation
from csm_console.controller.sim.rig import SimRig
from csm_console.controller.sim.scenes import StaticScene
from csm_console.controller.study.experiments import TrialSpec, run_trial


def test_preplan_samples_cover_the_grid(sim_rig_and_preplan):
    config, _, samples = sim_rig_and_preplan
    grid = preplan_grid(config.nominal)
    assert samples.X.shape[0] == len(grid)
    # each sample is where the robot really stopped (nominal FK of its encoders), near its
    # grid pose
    dist = np.min(np.linalg.norm(samples.X[:, None, :] - grid[None], axis=2), axis=1)
    assert np.max(dist) < 3.0


def test_preplan_round_trip_and_identity_checks(sim_rig_and_preplan, tmp_path):
    _, _, samples = sim_rig_and_preplan
    path = tmp_path / "preplan.json"
    samples.save(path)
    loaded = PreplanSamples.load(path, rig_id="sim-seed0", camera_ids=samples.camera_ids)
    np.testing.assert_array_equal(loaded.X, samples.X)
    np.testing.assert_array_equal(loaded.uv, samples.uv)
    with pytest.raises(ValueError, match="taken on rig"):
        PreplanSamples.load(path, rig_id="another-robot")
    with pytest.raises(ValueError, match="cameras"):
        PreplanSamples.load(path, camera_ids=("a", "b"))
    doc = json.loads(path.read_text())
    doc["uv_px"][0][0][0] = float("nan")
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="NaN"):
        PreplanSamples.load(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="cannot read"):
        PreplanSamples.load(path)


@pytest.mark.parametrize("controller", ["paper", "improved"])
def test_loop_converges_on_a_static_target(sim_rig_and_preplan, controller):
    config, robot, samples = sim_rig_and_preplan
    spec = TrialSpec(
        controller, "static", seed=11, gain=2.3, gain_key="2.3", target=(60.0, -40.0, -400.0)
    )
    result = run_trial(spec, config, robot, samples)
    print(
        f"{controller}: true error {result.metrics['error_mm']:.3f} mm after "
        f"{result.metrics['duration_s']:.2f} s"
    )
    assert result.metrics["completed"] == 1.0
    limit = 1.0 if controller == "improved" else 2.0  # the paper stops within 1 px
    assert result.metrics["error_mm"] < limit
    assert result.states[-1] == "holding"


def test_a_still_target_is_approached_without_a_jolt(sim_rig_and_preplan):
    """improved plans for a target that is still (or whose motion its filter has not
    yet decided) within ``still_step_rad_s`` of braking per cycle: after the first
    0.5 s no joint's command changes by more than the smoothness target (0.25 rad/s per
    cycle) at the 99th percentile; at the drives' whole acceleration the braking step
    alone is larger."""
    config, robot, samples = sim_rig_and_preplan
    metrics = {}
    for name, overrides in (("gentle", ()), ("full", (("still_step_rad_s", math.inf),))):
        spec = TrialSpec(
            "improved",
            "static",
            seed=11,
            gain=0.0,
            gain_key="own",
            target=(60.0, -40.0, -400.0),
            overrides=overrides,
        )
        metrics[name] = run_trial(spec, config, robot, samples).metrics
    print({k: (m["dq_p99_rad_s"], m["dq_max_rad_s"], m["error_mm"]) for k, m in metrics.items()})
    assert metrics["gentle"]["dq_p99_rad_s"] <= 0.25
    assert metrics["full"]["dq_max_rad_s"] > 0.25 > metrics["gentle"]["dq_max_rad_s"]
    assert metrics["gentle"]["error_mm"] < 0.1 and metrics["gentle"]["completed"] == 1.0
    assert improved_config().still_step_rad_s == STILL_STEP_RAD_S
    with pytest.raises(ValueError, match="still_step_rad_s"):
        improved_config(still_step_rad_s=0.0)


def test_improved_tracks_the_conveyor_better_than_paper_on_the_same_seed(sim_rig_and_preplan):
    config, robot, samples = sim_rig_and_preplan
    rms = {}
    for name in ("paper", "improved"):
        spec = TrialSpec(name, "conveyor", seed=5, gain=3.1, gain_key="3.1", speed=95.0)
        rms[name] = run_trial(spec, config, robot, samples).metrics["rms_mm"]
    print(
        f"conveyor 95 mm/s, k = 3.1: paper {rms['paper']:.2f} mm, "
        f"improved {rms['improved']:.2f} mm RMS"
    )
    assert rms["improved"] < 0.5 * rms["paper"]


def _controller(samples, config, **switches):
    return CSMController(config.nominal, samples, improved_config(3.1, **switches), config.period_s)


def _tracking(sim_rig_and_preplan, noise_seed, position):
    """A rig with a static target at ``position`` (mm) and an improved controller
    started on its marker."""
    config, robot, samples = sim_rig_and_preplan
    rig = SimRig(
        config, true_robot=robot, noise_seed=noise_seed, scene=StaticScene(position=position)
    )
    ctrl = _controller(samples, config)
    ctrl.track_marker()
    ctrl.start()
    return config, rig, ctrl


def test_state_machine_idle_then_servoing_then_holding(sim_rig_and_preplan):
    config, robot, samples = sim_rig_and_preplan
    rig = SimRig(
        config, true_robot=robot, noise_seed=3, scene=StaticScene(position=(20.0, 30.0, -360.0))
    )
    ctrl = _controller(samples, config)
    ctrl.track_marker()
    states = []

    def record(obs, result):
        states.append(result.state)
        if len(states) == 3:
            ctrl.start()

    run_loop(
        rig,
        ctrl,
        VirtualClock(),
        config.period_s,
        config.exposure_s,
        should_stop=lambda t, last: t > 4.0,
        on_cycle=record,
    )
    assert states[:3] == [LoopState.IDLE] * 3
    assert LoopState.APPROACHING in states
    assert states[-1] is LoopState.HOLDING


def test_hidden_target_is_lost_after_coasting_and_commands_zero(sim_rig_and_preplan):
    config, rig, ctrl = _tracking(sim_rig_and_preplan, 4, (0.0, 0.0, -380.0))
    results = []

    def record(obs, result):
        results.append(result)
        if len(results) == 20:
            rig.target_visible = False

    run_loop(
        rig,
        ctrl,
        VirtualClock(),
        config.period_s,
        config.exposure_s,
        should_stop=lambda t, last: len(results) >= 40,
        on_cycle=record,
    )
    assert results[-1].state is LoopState.LOST
    np.testing.assert_array_equal(results[-1].q_dot, 0.0)
    assert "target" in results[-1].message
    # the approach was planned; a cycle that commands nothing has no plan (none carried over)
    planned = [r.plan for r in results[:20] if r.plan is not None]
    assert planned and all(0.0 < p.weight <= 1.0 and p.t_meet >= p.t_act for p in planned)
    assert results[-1].plan is None


def test_nan_encoders_fault_with_zero_command_until_reset(sim_rig_and_preplan):
    config, robot, samples = sim_rig_and_preplan
    rig = SimRig(config, true_robot=robot, noise_seed=6)
    ctrl = _controller(samples, config)
    ctrl.track_marker()
    ctrl.start()
    rig.advance_to(config.exposure_s)
    good = rig.capture(0.0)
    bad = Observation(
        t=good.t,
        frames=good.frames,
        frame_times=good.frame_times,
        encoders=np.array([np.nan, 0.0, 0.0]),
    )
    result = ctrl.step(bad)
    assert result.state is LoopState.FAULT
    assert "encoder" in result.message
    np.testing.assert_array_equal(result.q_dot, 0.0)
    # latched: a good observation does not move the robot
    assert ctrl.step(good).state is LoopState.FAULT
    with pytest.raises(RuntimeError, match="reset"):
        ctrl.start()
    ctrl.reset()
    assert ctrl.step(good).state is LoopState.IDLE


def test_paper_stop_rule_holds_still_once_converged(sim_rig_and_preplan):
    config, robot, samples = sim_rig_and_preplan
    rig = SimRig(
        config, true_robot=robot, noise_seed=8, scene=StaticScene(position=(-30.0, 20.0, -350.0))
    )
    ctrl = CSMController(config.nominal, samples, paper_config(2.3), config.period_s)
    ctrl.track_marker()
    ctrl.start()
    results = []
    run_loop(
        rig,
        ctrl,
        VirtualClock(),
        config.period_s,
        config.exposure_s,
        should_stop=lambda t, last: t > 5.0,
        on_cycle=lambda o, r: results.append(r),
    )
    held = [r for r in results if r.state is LoopState.HOLDING]
    assert held, "never converged"
    assert all(np.all(r.q_dot == 0.0) for r in held)


def test_real_time_driver_runs_the_same_loop_on_absolute_deadlines(sim_rig_and_preplan):
    """The console's driver: wall-clock time, cycles on the period's grid (next +=
    period), the same controller code."""
    from csm_console.controller.control.clocks import RealClock

    config, robot, samples = sim_rig_and_preplan
    rig = SimRig(config, true_robot=robot, noise_seed=9)
    ctrl = _controller(samples, config)
    ctrl.track_marker()
    clock = RealClock()
    times = []
    cycles = run_loop(
        rig,
        ctrl,
        clock,
        config.period_s,
        config.exposure_s,
        should_stop=lambda t, last: len(times) >= 8,
        on_cycle=lambda obs, result: times.append(obs.t),
    )
    assert cycles == 8
    steps = np.diff(times)
    # on schedule, or resynchronised later after an overrun — never early
    assert np.all(steps >= config.period_s - 1e-9)
    assert clock.now() >= times[-1]


def test_the_command_sent_replaces_the_one_computed_in_the_servo_model(sim_rig_and_preplan):
    """A safety filter after the controller may change its command (the console's
    supervisor); the Smith predictor then predicts from what the drives were sent."""
    config, rig, ctrl = _tracking(sim_rig_and_preplan, 3, (20.0, 30.0, -360.0))
    rig.advance_to(0.1 + config.exposure_s)  # the frames' exposure is recorded
    result = ctrl.step(rig.capture(0.1))
    t_act, computed = ctrl.servo.schedule[-1]
    np.testing.assert_array_equal(computed, result.q_dot)
    assert np.any(result.q_dot)  # it moves toward the target
    ctrl.sent(0.5 * result.q_dot)
    assert ctrl.servo.schedule[-1][0] == t_act
    np.testing.assert_array_equal(ctrl.servo.schedule[-1][1], 0.5 * result.q_dot)
