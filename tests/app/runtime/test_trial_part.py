"""The trial part: a trial runs to its end and is stored with its score; a trial that
could not be stored is refused before it begins, and one that can no longer be stored
ends at once, failed, with why."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from csm_console.app.runtime import ConflictError, Runtime
from csm_console.app.schemas import TrialRequest
from tests.app.conftest import console_settings


@pytest.fixture
def rt(data_dir: Path) -> Iterator[Runtime]:
    runtime = Runtime(console_settings(data_dir))
    yield runtime
    runtime.close()


def test_a_current_trial_runs_to_its_end_and_is_stored_scored(rt: Runtime) -> None:
    rt.targets.set_point(np.array([0.0, 0.0, -400.0]))
    trial_id = rt.trials.start(TrialRequest(protocol="current", duration_s=0.5))
    assert rt.trials.running is not None and rt.motion.tracking
    rt.run_virtual(lambda: rt.trials.running is None, max_s=3.0)
    last = rt.trials.life.last
    assert last is not None and (last.id, last.status) == (trial_id, "complete")
    assert not rt.motion.tracking  # the motion ended with the trial
    rt.store.flush()
    trial = rt.store.get_trial(trial_id)
    assert trial is not None and trial["status"] == "complete"
    assert trial["rig"]["id"] == rt.rig_id
    assert len(rt.store.series(trial_id)["t"]) > 5


def test_a_static_trial_first_moves_to_the_start_pose(rt: Runtime) -> None:
    rt.trials.start(TrialRequest(protocol="static", seed=3))
    run = rt.trials.running
    assert run is not None and run.mover is not None and run.phase == "homing"
    rt.run_virtual(lambda: rt.trials.running is None or rt.trials.running.mover is None, 20.0)
    run = rt.trials.running
    assert run is not None and run.phase == "running"
    assert rt.targets.target.mode == "marker"  # the protocol's ring
    rt.trials.cancel()
    last = rt.trials.life.last
    assert last is not None and last.status == "cancelled"


def test_a_trial_that_could_not_be_stored_is_refused(
    rt: Runtime, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(rt.disk, "refusal", lambda: "12 MB free, below 200 MB")
    rt.targets.set_point(np.array([0.0, 0.0, -400.0]))
    with pytest.raises(ConflictError, match="12 MB free"):
        rt.trials.start(TrialRequest(protocol="current", duration_s=0.5))
    assert rt.trials.running is None and not rt.motion.tracking
    assert rt.store.list_trials() == []


def test_a_trial_that_can_no_longer_be_stored_ends_failed(
    rt: Runtime, monkeypatch: pytest.MonkeyPatch
) -> None:
    rt.targets.set_point(np.array([0.0, 0.0, -400.0]))
    trial_id = rt.trials.start(TrialRequest(protocol="current", duration_s=5.0))
    rt.run_virtual(lambda: True, max_s=0.2)
    monkeypatch.setattr(rt.disk, "refusal", lambda: "the disk is full")
    rt.trials.end_if_unstorable()
    last = rt.trials.life.last
    assert last is not None and (last.id, last.status) == (trial_id, "failed")
    assert "the disk is full" in last.message and not rt.motion.tracking


def test_cancelling_without_a_trial_is_refused(rt: Runtime) -> None:
    with pytest.raises(ConflictError, match="no trial"):
        rt.trials.cancel()
