"""The pre-plan part: a grid too coarse to fit is refused and changes nothing; a
pre-plan can be cancelled; the newest saved pre-plan of this rig is the one loaded."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path

import pytest

from csm_console.app.runtime import ConflictError, Runtime
from csm_console.controller.math.validation import InputError
from tests.app.conftest import RIG_ID, console_settings


@pytest.fixture
def rt(data_dir: Path) -> Iterator[Runtime]:
    runtime = Runtime(console_settings(data_dir))
    yield runtime
    runtime.close()


def test_the_saved_preplan_is_loaded_and_builds_the_controller(rt: Runtime) -> None:
    assert rt.preplan.samples is not None and rt.controller is not None
    assert rt.preplan.name == rt.preplan.saved()[0]
    assert rt.preplan.progress().total == len(rt.preplan.samples.X)


def test_a_grid_too_coarse_to_fit_is_refused_and_changes_nothing(rt: Runtime) -> None:
    samples, controller = rt.preplan.samples, rt.controller
    with pytest.raises(InputError, match="at least 8"):
        rt.preplan.start(1000.0, 1000.0)
    assert not rt.preplan.running
    assert rt.preplan.samples is samples and rt.controller is controller


def test_a_preplan_runs_and_is_cancelled(rt: Runtime) -> None:
    n = rt.preplan.start(60.0, 60.0)
    assert n >= 8 and rt.preplan.running
    rt.run_virtual(lambda: rt.preplan.progress().index > 0, max_s=10.0)
    progress = rt.preplan.progress()
    assert progress.running and progress.total == n
    rt.preplan.cancel()
    assert not rt.preplan.running and rt.motion.ramping
    with pytest.raises(ConflictError, match="no pre-plan is running"):
        rt.preplan.cancel()


def test_load_takes_the_newest_of_this_rig(data_dir: Path, sim_rig_and_preplan) -> None:
    newer = dataclasses.replace(sim_rig_and_preplan[2], rig_id=RIG_ID)
    newer.save(data_dir / "preplans" / f"{RIG_ID}-20270101T000000.json")
    other = dataclasses.replace(sim_rig_and_preplan[2], rig_id="another-rig")
    other.save(data_dir / "preplans" / "another-rig-20280101T000000.json")
    rt = Runtime(console_settings(data_dir, autoload_preplan=False))
    try:
        assert rt.preplan.samples is None and rt.controller is None
        assert rt.preplan.load(None) == f"{RIG_ID}-20270101T000000.json"
        assert rt.controller is not None and rt.targets.target.mode == "none"
    finally:
        rt.close()
