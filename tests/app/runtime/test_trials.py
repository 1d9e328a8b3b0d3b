"""Console trials on the shared trial model (csm_console.app.runtime.trials), without a runtime."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from csm_console.app.control_schemas import ControlConfig
from csm_console.app.runtime.trials import (
    TrialRun,
    console_config,
    control_spec,
    smoothness_metrics,
)
from csm_console.app.schemas import TrialRequest
from csm_console.controller.control.controllers import improved_config, paper_config
from csm_console.controller.study.experiments import ABLATIONS, PAPER_FILTER
from csm_console.controller.study.trials import OWN, TrialMonitor, controller_config


def test_the_console_defaults_are_the_benchs_own_improved_configuration() -> None:
    c = ControlConfig()
    spec = control_spec(c, "conveyor", 3, speed=120.0)
    assert spec.gain_key == OWN and spec.seed == 3 and spec.speed == 120.0
    bench = controller_config(spec)
    console = console_config(c)
    assert console is not None
    # the gain is unused while the gains are derived from the identified loop
    assert replace(console, law=replace(console.law, k=bench.law.k)) == bench == improved_config()


def test_the_improved_switches_are_the_benchs_ablation_switches() -> None:
    off = {"identify": False, "predict": False, "integral": False, "planner": False}
    for name, value in off.items():
        config = console_config(ControlConfig(**{name: value}))
        assert config == improved_config(4.0, **{name: value})  # the console's default k


def test_the_consoles_filter_switch_is_the_benchs_ablation() -> None:
    config = console_config(ControlConfig(ca_filter=False))
    assert config == ABLATIONS[PAPER_FILTER](improved_config(4.0))
    assert not config.filtered_target  # the paper's filter: servo onto the measurement


def test_paper_at_a_gain_is_the_benchs() -> None:
    c = ControlConfig(controller="paper", gain=2.7, kalman=False)
    spec = control_spec(c)
    assert spec.gain_key == "2.7"
    assert console_config(c) == controller_config(spec) == paper_config(2.7, kalman=False)
    assert console_config(ControlConfig(controller="kinematic")) is None


def test_the_static_hold_rule() -> None:
    m = TrialMonitor("static", duration_s=12.0)
    for k in range(10):
        m.record(0.048 * k, 5.0, math.nan, math.nan)
    assert m.reached == -1 and not m.done(0.48)
    m.record(0.48, 1.5, 1.4, 0.3)  # reached at cycle 10
    for k in range(11, 61):
        assert not m.done(0.048 * k)
        m.record(0.048 * k, 0.5, 0.5, 0.1)
    assert m.done(0.048 * 61)  # 50 cycles after the one that reached
    assert m.score()["completed"] == 1.0 and m.score()["duration_s"] == 0.48
    # without ground truth the image error decides
    px = TrialMonitor("static", duration_s=12.0)
    px.record(0.0, math.nan, math.nan, 0.5)
    assert px.reached == 0


def _run(protocol: str, q_dot: np.ndarray, limited: list[bool], period: float = 0.048) -> TrialRun:
    """A console trial of ``len(q_dot)`` recorded cycles, without a runtime."""
    params = TrialRequest(protocol=protocol, speed_mm_s=95.0 if protocol == "conveyor" else None)
    monitor = TrialMonitor(protocol, 10.0)
    run = TrialRun(1, params, control_spec(ControlConfig()), None, 10.0, monitor)
    for k, (q, lim) in enumerate(zip(q_dot, limited, strict=True)):
        monitor.record(k * period, 1.0, 1.0, 1.0)
        run.record_command(q, lim)
    return run


def test_the_smoothness_of_the_sent_commands_and_the_filters_own_count() -> None:
    # a conveyor trial's window is its second half: cycles 10…19 of 20
    q = np.zeros((20, 3))
    q[12:, 0] = 0.5  # one step of 0.5 rad/s at cycle 12
    q[15:, 1] = 1.44  # and one of the whole per-cycle limit at cycle 15 (30 rad/s² · 48 ms)
    limited = [False] * 20
    limited[3] = True  # before the window: not counted
    limited[15] = True  # the filter cut cycle 15's command
    m = smoothness_metrics(_run("conveyor", q, limited), max_joint_accel=30.0)
    assert m["dq_max_rad_s"] == 1.44
    assert abs(m["dq_mean_rad_s"] - (0.5 + 1.44) / (9 * 3)) < 1e-12  # 9 steps × 3 joints
    assert m["filter_clipped_cycles"] == 1.0 and abs(m["filter_clipped_share"] - 1 / 9) < 1e-12
    # a sent step at the limit is not over it: the filter let it through
    assert m["sent_over_limit_cycles"] == 0.0 and m["sent_over_limit_share"] == 0.0
    assert "clipped_cycles" not in m and math.isnan(m["stop_step_rad_s"])
    # a sent step over the limit (a fault's zero at cycle 18) is counted as such: with a
    # limit of 10 rad/s² (0.48 rad/s a cycle) cycles 12, 15 and 18
    q[18:] = 0.0
    over = smoothness_metrics(_run("conveyor", q, limited), max_joint_accel=10.0)
    assert over["sent_over_limit_cycles"] == 3.0 and over["filter_clipped_cycles"] == 1.0


def test_a_trials_commands_must_match_its_cycles() -> None:
    run = _run("conveyor", np.zeros((5, 3)), [False] * 5)
    run.sent_q_dot.pop()
    with pytest.raises(ValueError, match="4 commands recorded for 5 cycles"):
        smoothness_metrics(run, 30.0)
