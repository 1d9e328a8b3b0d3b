"""Protocol construction and rig overrides."""

from pathlib import Path

import pytest

from csm_console.controller.math.kinematics import DeltaGeometry
from csm_console.controller.study.experiments import profile_config, protocol_trials, with_overrides

README = Path(__file__).resolve().parents[3] / "README.md"


def test_full_protocol_has_the_papers_trial_counts():
    specs = protocol_trials(["paper"], DeltaGeometry(), seed=0)
    by = {p: [s for s in specs if s.protocol == p] for p in ("static", "conveyor", "freehand")}
    assert (len(by["static"]), len(by["conveyor"]), len(by["freehand"])) == (30, 180, 6)
    assert {s.gain for s in by["static"]} == {2.3}
    assert {s.gain for s in by["freehand"]} == {2.7}
    assert {(s.speed, s.gain) for s in by["conveyor"]} == {
        (v, k) for v in (70.0, 95.0, 120.0) for k in (2.3, 2.7, 3.1)
    }


def test_controllers_share_trial_seeds():
    specs = protocol_trials(["paper", "improved"], DeltaGeometry(), seed=3)

    def seeds(name):
        return {
            (s.protocol, s.group, s.speed, s.path, s.kalman, s.target, s.seed)
            for s in specs
            if s.controller == name and s.gain_key != "own"
        }

    assert seeds("paper") == seeds("improved")
    assert len({s.seed for s in specs if s.protocol == "static"}) == 30


@pytest.mark.parametrize(
    "overrides",
    [
        {"nope": 1},
        {"dynamics": {"nope": 1}},
        {"period_s": {"x": 1}},
        {"dynamics": {"tau_s": -1.0}},
        {"exposure_s": 0.5},
    ],
)
def test_bad_rig_overrides_are_refused(overrides):
    with pytest.raises(ValueError):
        with_overrides(profile_config("paper"), overrides)


def test_unknown_profile_is_refused():
    with pytest.raises(ValueError, match="profile"):
        profile_config("turbo")
