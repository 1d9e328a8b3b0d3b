"""The registry of controllers: a controller declared once, in a module of its own, is
found everywhere a controller is chosen — the trial model's make_controller and its
ablations, the bench's controllers and ablation study, the sweep's names, the console's
settings, its API schema and GET /api/controllers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest

from csm_console.controller.control.catalog import BUILT_IN, CONTROLLERS
from csm_console.controller.control.controller_config import improved_config
from csm_console.controller.control.controllers import CSMController
from csm_console.controller.control.kinematic import KinematicController
from csm_console.controller.control.registry import ControllerKind, ControllerRegistry
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.study.experiments import ABLATIONS, ALL_ON
from csm_console.controller.study.trials import (
    OWN,
    TrialSpec,
    controller_config,
    make_controller,
)

ROOT = Path(__file__).resolve().parents[3]
DRIVE = DriveLimits(max_joint_speed=3.0, max_joint_accel=30.0)


def test_the_built_in_controllers_are_registered_in_order() -> None:
    assert BUILT_IN == ("paper", "improved", "kinematic")
    assert CONTROLLERS.names()[:3] == BUILT_IN
    assert list(ABLATIONS) == [s.label for s in CONTROLLERS.get("improved").switches]


def test_a_name_is_registered_once_and_an_unknown_one_names_the_choices() -> None:
    registry = ControllerRegistry()
    kind = CONTROLLERS.get("paper")
    registry.register(kind)
    with pytest.raises(ValueError, match="registered already"):
        registry.register(kind)
    with pytest.raises(ValueError, match=r"unknown controller 'nope'; choose from \('paper',\)"):
        registry.get("nope")


def test_switch_keys_must_be_unique_and_not_the_common_fields() -> None:
    improved = CONTROLLERS.get("improved")
    bad = ControllerKind(
        "bad", "", improved.build, improved.config, options=(*improved.options, improved.options[0])
    )
    with pytest.raises(ValueError, match="unique"):
        ControllerRegistry().register(bad)


def test_the_console_switches_and_the_ablations_revert_the_same_parts() -> None:
    improved = CONTROLLERS.get("improved")
    own = improved.console_config(4.0, {"auto_gain": True})
    assert own == improved_config(4.0, kalman=True)
    for s in improved.switches:
        if s.key is None:
            continue
        reverted = improved.console_config(4.0, {"auto_gain": True, s.key: not s.default})
        assert reverted == s.off(own), s.key


@pytest.fixture
def toy() -> Iterator[ModuleType]:
    """The toy controller registered for one test (the registry is global to the
    process: the other tests must not find it)."""
    import tests.controller.control.toy_controller as toy

    toy.register()
    yield toy
    CONTROLLERS.unregister(toy.TOY)


def test_make_controller_builds_every_registered_kind(sim_rig_and_preplan, toy) -> None:  # type: ignore[no-untyped-def]
    config, _, samples = sim_rig_and_preplan
    geom, period = config.nominal, config.period_s
    built = {
        name: make_controller(TrialSpec(name, "static", 1, 2.0, "2"), geom, samples, period, DRIVE)
        for name in ("paper", "improved", "kinematic", toy.TOY)
    }
    assert isinstance(built["kinematic"], KinematicController)
    assert isinstance(built[toy.TOY], CSMController)
    assert built[toy.TOY].config.name == toy.TOY and built[toy.TOY].k == pytest.approx(3.0)
    assert built["improved"].config.auto_gain is False  # at a given gain
    spec = TrialSpec(toy.TOY, "static", 1, 2.0, OWN, ablation=toy.TOY_SWITCH.label)
    assert controller_config(spec).weighted is False  # the toy's switch reverted
    assert controller_config(TrialSpec(toy.TOY, "static", 1, 2.0, OWN)).weighted is True


_FIND_THE_TOY = r"""
import json, sys, tempfile, tomllib
import tests.controller.control.toy_controller as toy
toy.register()  # as a controller's own module does on import: before the rest starts
from fastapi.testclient import TestClient
from csm_console.app.main import create_app
from csm_console.app.control_schemas import ControlConfig
from csm_console.app.settings import Settings
from csm_console.controller.math.kinematics import DeltaGeometry
from csm_console.controller.study.bench import BenchOptions
from csm_console.controller.study.experiments import ablation_trials, protocol_trials
from csm_console.tools.cli import main as cli_main
from csm_console.tools.sweep.spec import SweepSpec, to_plan

found = {}
found["settings"] = Settings(controller="toy", viser=False).controller
schema = ControlConfig.model_json_schema()
found["schema_choices"] = schema["properties"]["controller"]["enum"]
found["schema_keys"] = sorted(schema["properties"])
found["bench_default"] = list(BenchOptions().controllers)
geom = DeltaGeometry()
found["bench_trials"] = sorted({s.protocol for s in protocol_trials(["toy"], geom, 0, quick=True)})
found["ablation"] = sorted({s.ablation for s in ablation_trials(geom, 0, controller="toy")})
spec = SweepSpec.model_validate(tomllib.loads('''
name = "toy"
[[controllers]]
name = "toy"
gain = 2.0
[protocols.static]
targets = 1
'''))
found["sweep"] = sorted({c.base for c in to_plan(spec).controllers})
with tempfile.TemporaryDirectory() as data:
    settings = Settings(data_dir=data, viser=False, allowed_hosts=("testserver",), controller="toy")
    with TestClient(create_app(settings)) as client:
        found["api_controllers"] = [c["name"] for c in client.get("/api/controllers").json()]
        found["api_config"] = client.get("/api/config").json()
        openapi = client.get("/openapi.json").json()
        props = openapi["components"]["schemas"]["ControlConfig"]["properties"]
        found["openapi_keys"] = sorted(props)
json.dump(found, sys.stdout)
"""


@pytest.mark.timeout(300)
def test_a_toy_controller_registered_in_its_own_module_is_found_everywhere() -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    run = subprocess.run(
        [sys.executable, "-c", _FIND_THE_TOY],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=280,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    found = json.loads(run.stdout.strip().splitlines()[-1])
    assert found["settings"] == "toy"
    assert "toy" in found["schema_choices"]
    for keys in (found["schema_keys"], found["openapi_keys"]):
        assert {"toy_weighted", "dead_reckoning_s", "predict", "gain"} <= set(keys)
    assert "toy" in found["bench_default"]
    assert found["bench_trials"] == ["conveyor", "freehand", "static"]
    assert found["ablation"] == sorted([ALL_ON, "toy: unweighted fit"])
    assert found["sweep"] == ["toy"]
    assert "toy" in found["api_controllers"]
    assert found["api_config"]["controller"] == "toy" and found["api_config"]["toy_weighted"]
