"""The MuJoCo world as a rig: ``[sim] engine = "mujoco"`` (docs/rig-mujoco.toml) builds it
through csm_console.controller.sim.world, and the project's pre-plan runs on it unchanged.

Outside CI the tests are skipped when ``mujoco`` is not installed; under ``CI=true`` a
missing ``mujoco`` fails them.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: headless on the CPU
if os.environ.get("CI", "").lower() in ("1", "true"):
    importlib.import_module("mujoco")
else:
    pytest.importorskip("mujoco", reason="the optional mujoco extra is not installed")

from csm_console.app.rigfile import load_rig_file
from csm_console.controller.control.rig import Closeable, HasDriveLimits, Rig, SimulatedWorld
from csm_console.controller.sim.mujoco_world.rig import MujocoRig
from csm_console.controller.sim.rig import RigConfig, SimRig
from csm_console.controller.sim.world import engine_name, make_world
from csm_console.controller.study.experiments import profile_config, run_preplan, with_overrides

RIG_FILE = Path(__file__).resolve().parents[3] / "docs" / "rig-mujoco.toml"


def _config() -> RigConfig:
    profile, _, overrides = load_rig_file(RIG_FILE).world_overrides()
    return with_overrides(profile_config(profile or "paper"), overrides)


def test_rig_file_selects_the_mujoco_engine() -> None:
    cfg = _config()
    assert cfg.engine == "mujoco"
    assert engine_name(cfg).startswith("mujoco ")
    rig = make_world(cfg, true_robot=SimRig.draw_robot(cfg, 0), noise_seed=1)
    assert isinstance(rig, MujocoRig)
    rig_protocol: Rig = rig
    assert rig_protocol.t == 0.0
    assert isinstance(rig, HasDriveLimits | SimulatedWorld | Closeable)
    assert isinstance(rig, SimulatedWorld) and isinstance(rig, Closeable)
    assert rig.drive_limits.max_joint_speed == pytest.approx(2.0)
    rig.close()


def test_unknown_engine_is_refused() -> None:
    with pytest.raises(ValueError, match="engine"):
        with_overrides(RigConfig(), {"engine": "bullet"})


@pytest.mark.timeout(600)
def test_preplan_runs_on_mujoco() -> None:
    cfg = _config()
    robot = SimRig.draw_robot(cfg, 0)
    c = np.asarray(cfg.nominal.workspace_center)
    grid = c + np.array(
        [[x, y, z] for x in (-40.0, 40.0) for y in (-40.0, 40.0) for z in (-30.0, 30.0)]
    )
    samples, cycles = run_preplan(cfg, robot, 1, "mujoco", grid=grid)
    assert cycles > 0
    assert samples.X.shape[0] >= 6
    assert np.all(np.isfinite(samples.uv))
