"""Console trials on the shared trial model (app.runtime.trials), without a runtime."""

from __future__ import annotations

import math
from dataclasses import replace

from app.runtime.trials import console_config, control_spec
from app.schemas import ControlConfig
from controller.controllers import improved_config, paper_config
from controller.experiments import ABLATIONS, PAPER_FILTER
from controller.trials import OWN, TrialMonitor, controller_config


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
