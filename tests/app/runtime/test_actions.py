"""The rules of the allowed actions (csm_console.app.runtime.actions), without a runtime."""

from __future__ import annotations

from csm_console.app.runtime.actions import ACTIONS, ActionState, allowed, idle_refusal, refusals

READY = ActionState(
    modelled=True, has_target=True, saved_preplans=1, drives_enabled=True, can_home=True
)


def test_an_idle_modelled_robot_with_a_target_may_do_all_but_cancel_and_stop_tracking() -> None:
    assert set(ACTIONS) - set(allowed(READY)) == {"preplan_cancel", "track_stop", "trial_cancel"}


def test_stop_is_always_allowed() -> None:
    for state in (
        ActionState(),
        ActionState(fault="x", stopped=True, ramping=True),
        ActionState(trial_id=3, tracking=True, modelled=True),
    ):
        assert "stop" in allowed(state)


def test_a_running_trial_refuses_what_the_runtime_refuses() -> None:
    state = ActionState(trial_id=6, tracking=True, modelled=True, has_target=True)
    refused = refusals(state)
    assert refused["trial_start"] == "cannot start a trial while trial 6 runs"
    assert "config_set" in refused and "target_clear" in refused
    assert {"trial_cancel", "track_stop", "target_set", "stop", "reset"} <= set(allowed(state))


def test_the_first_cause_is_named() -> None:
    state = ActionState(fault="drive fault", stopped=True, trial_id=2)
    assert idle_refusal(state, "start tracking") == (
        "cannot start tracking: fault (drive fault); press Reset first"
    )
    assert idle_refusal(READY, "start tracking") is None


def test_without_a_preplan_or_target() -> None:
    refused = refusals(ActionState())
    assert refused["track_start"].startswith("no pre-plan yet")
    assert refused["preplan_load"].startswith("no saved pre-plan")
    assert "target_set" in refused
    no_target = refusals(ActionState(modelled=True))
    assert no_target["track_start"].startswith("no target")
    assert "trial_start" not in no_target


def test_reset_waits_for_the_ramp() -> None:
    assert "reset" in refusals(ActionState(stopped=True, ramping=True))
    assert "reset" in allowed(ActionState(stopped=True))


def test_target_checks() -> None:
    import numpy as np
    import pytest

    from csm_console.app.runtime.targets import check_in_images, check_workspace
    from csm_console.controller.math.kinematics import DeltaGeometry
    from csm_console.controller.math.validation import InputError

    geom = DeltaGeometry()
    lo, hi = geom.workspace_bounds()
    check_workspace(0.5 * (lo + hi), geom, "the target")
    with pytest.raises(InputError, match="outside the workspace box"):
        check_workspace(hi + 10.0, geom, "the target")
    check_in_images(np.array([[0.0, 0.0], [639.0, 479.0]]), (640, 480), "the target")
    with pytest.raises(InputError, match="outside a camera's image"):
        check_in_images(np.array([[0.0, 0.0], [640.0, 10.0]]), (640, 480), "the target")


def test_a_jog_needs_the_drives_and_an_idle_robot_and_holds_the_idle_actions() -> None:
    assert "drives are off" in refusals(ActionState())["jog"]
    assert "tracking" in refusals(ActionState(tracking=True, drives_enabled=True))["jog"]
    assert "pre-plan" in refusals(ActionState(preplan_running=True, drives_enabled=True))["jog"]
    jogging = refusals(ActionState(modelled=True, jogging=True, drives_enabled=True))
    assert "jog" not in jogging  # a held jog is refreshed
    assert "jogging" in jogging["track_start"] and "jogging" in jogging["trial_start"]
    assert "endstops" in refusals(ActionState())["home"]
