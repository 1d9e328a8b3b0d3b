"""What the console says runs is what runs: the gain a trial is stored with (the loop
model's k, not the settings' unused one) and the loaded pre-plan's sample count in the
pre-plan progress (status and the 3D view's "pre-plan: n/n")."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from csm_console.app.runtime import Runtime
from csm_console.app.schemas import TrialRequest
from csm_console.controller.control.controllers import CSMController
from tests.app.conftest import console_settings


@pytest.mark.parametrize(
    ("controller", "source"), [("improved", "loop model"), ("paper", "configured")]
)
def test_a_trial_is_stored_with_the_gain_that_ran(
    data_dir: Path, controller: str, source: str
) -> None:
    rt = Runtime(console_settings(data_dir, controller=controller, gain=4.0))
    try:
        assert isinstance(rt.controller, CSMController)
        rt.targets.set_point(np.array([0.0, 0.0, -400.0]))
        trial_id = rt.trials.start(TrialRequest(protocol="current", duration_s=0.5))
        rt.run_virtual(lambda: rt.trials.running is None, max_s=2.0)
        rt.store.flush()
        trial = rt.store.get_trial(trial_id)
        assert trial is not None
        config = trial["config"]
        assert config["gain"] == 4.0  # the setting, as it was
        assert config["gain_source"] == source
        assert config["gain_run"] == pytest.approx(rt.controller.k)
        if controller == "improved":  # the loop model's k, not the unused setting
            assert config["gain_run"] != pytest.approx(4.0)
        else:
            assert config["gain_run"] == pytest.approx(4.0)
    finally:
        rt.close()


def test_the_loaded_preplans_samples_are_its_progress(data_dir: Path) -> None:
    rt = Runtime(console_settings(data_dir))
    try:
        assert rt.samples is not None
        n = len(rt.samples.X)
        pre = rt.status().preplan
        assert (pre.index, pre.total, pre.n_samples, pre.progress) == (n, n, n, 1.0)
        rt.run_virtual(lambda: True, max_s=0.2)
        assert rt.snapshot is not None
        assert (rt.snapshot.preplan.index, rt.snapshot.preplan.total) == (n, n)
    finally:
        rt.close()
    empty = Runtime(console_settings(data_dir.parent / "empty"))
    try:
        assert empty.status().preplan.total == 0  # nothing loaded: 0/0
    finally:
        empty.close()
