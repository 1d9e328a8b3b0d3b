"""The pre-plan fit in its worker process (csm_console.app.runtime.fitter): a real spawned
process."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from csm_console.app.runtime.fitter import PreplanFitError, PreplanFitter
from csm_console.controller.control.preplan import PreplanLog, PreplanSamples, fit_preplan


def _wait(fitter: PreplanFitter, timeout_s: float = 60.0) -> PreplanSamples:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        samples = fitter.result()
        if samples is not None:
            return samples
        time.sleep(0.01)
    raise AssertionError("the fit did not end")


@pytest.fixture
def fitter():
    f = PreplanFitter()
    yield f
    f.close()


@pytest.fixture
def log(sim_rig_and_preplan) -> PreplanLog:
    config, _, samples = sim_rig_and_preplan
    return PreplanLog(config.nominal, config.period_s, samples.X, samples.uv, steps=None)


def test_the_worker_fits_as_the_pure_function_does(fitter, log) -> None:
    fitter.submit(log, "rig-a", ("cam0", "cam1"))
    assert fitter.pending and fitter.result() is None  # the fit has just started
    got = _wait(fitter)
    assert not fitter.pending and fitter.result() is None  # taken once
    want = fit_preplan(log, "rig-a", ("cam0", "cam1"), created=got.created)
    np.testing.assert_array_equal(got.X, want.X)
    np.testing.assert_array_equal(got.uv, want.uv)
    assert (got.rig_id, got.camera_ids) == ("rig-a", ("cam0", "cam1"))
    assert got.loop is None and got.loop_note == "the pre-plan ran without identification steps"


def test_unusable_samples_are_a_fit_error_with_the_reason(fitter, log) -> None:
    empty = PreplanLog(log.geom, log.period_s, np.zeros((0, 3)), np.zeros((2, 0, 2)), None)
    fitter.submit(empty, "rig-a", ("cam0", "cam1"))
    with pytest.raises(PreplanFitError, match="recorded no samples"):
        _wait(fitter)
    assert not fitter.pending


def test_a_dead_worker_is_a_fit_error_and_the_next_fit_gets_a_new_one(fitter, log) -> None:
    fitter.submit(log, "rig-a", ("cam0", "cam1"))
    _wait(fitter)  # the worker is up
    pool = fitter._pool
    assert pool is not None
    pids = list(pool._processes)  # type: ignore[attr-defined]
    fitter.submit(log, "rig-a", ("cam0", "cam1"))
    for pid in pids:
        os.kill(pid, signal.SIGKILL)
    with pytest.raises(PreplanFitError, match="ended unexpectedly"):
        _wait(fitter)
    fitter.submit(log, "rig-b", ("cam0", "cam1"))
    assert _wait(fitter).rig_id == "rig-b"


def test_a_discarded_fit_is_never_taken(fitter, log) -> None:
    fitter.submit(log, "rig-a", ("cam0", "cam1"))
    fitter.discard()
    assert not fitter.pending and fitter.result() is None
