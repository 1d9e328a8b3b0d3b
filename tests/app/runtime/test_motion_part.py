"""The motion part: STOP reaches everything that moves (a pre-plan, a trial, tracking),
is latched until Reset, and Reset waits for the robot to come to rest."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from csm_console.app.runtime import ConflictError, Runtime
from csm_console.app.schemas import TrialRequest
from csm_console.app.snapshot import StopReason
from tests.app.conftest import console_settings


@pytest.fixture
def rt(data_dir: Path) -> Iterator[Runtime]:
    runtime = Runtime(console_settings(data_dir))
    yield runtime
    runtime.close()


EXPIRED = StopReason("lease_expired", "2026-01-01T00:00:00+00:00", "pytest", 3.0)


def _at_rest(rt: Runtime) -> bool:
    return rt.snapshot is not None and not rt.motion.ramping


def test_a_stop_ends_a_trial_latches_and_reset_waits_for_rest(rt: Runtime) -> None:
    rt.targets.set_point(np.array([0.0, 0.0, -400.0]))
    trial_id = rt.trials.start(TrialRequest(protocol="current", duration_s=5.0))
    rt.run_virtual(lambda: True, max_s=0.3)
    assert rt.motion.moving and rt.motion.tracking
    rt.motion.stop(StopReason("operator", "2026-01-01T00:00:00+00:00"))
    assert rt.motion.stopped and rt.motion.ramping and not rt.motion.tracking
    assert rt.trials.running is None
    last = rt.trials.life.last
    assert last is not None and (last.id, last.status) == (trial_id, "cancelled")
    with pytest.raises(ConflictError, match="decelerating"):
        rt.motion.reset()
    rt.run_virtual(lambda: _at_rest(rt), max_s=5.0)
    assert not rt.motion.ramping
    rt.motion.reset()
    assert not rt.motion.stopped and rt.motion.fault is None


def test_a_second_stop_keeps_the_first_reason(rt: Runtime) -> None:
    rt.motion.stop(StopReason("operator", "2026-01-01T00:00:00+00:00"))
    rt.motion.stop(StopReason("lease_expired", "2026-01-01T00:00:05+00:00"))
    assert rt.motion.stop_reason is not None and rt.motion.stop_reason.kind == "operator"


def test_halt_if_moving_leaves_an_idle_robot_alone(rt: Runtime) -> None:
    assert not rt.motion.halt_if_moving(EXPIRED)
    assert not rt.motion.stopped
    rt.targets.set_point(np.array([0.0, 0.0, -400.0]))
    rt.motion.start_tracking()
    assert rt.motion.halt_if_moving(EXPIRED)
    assert rt.motion.stopped and not rt.motion.tracking


def test_a_stop_ends_a_preplan(rt: Runtime) -> None:
    rt.preplan.start(60.0, 60.0)
    assert rt.preplan.running and rt.motion.moving
    rt.motion.stop()
    assert not rt.preplan.running and rt.motion.ramping


def test_a_fault_ends_whatever_moves(rt: Runtime) -> None:
    rt.targets.set_point(np.array([0.0, 0.0, -400.0]))
    rt.trials.start(TrialRequest(protocol="current", duration_s=5.0))
    rt.motion.fault = "drive fault: overload"
    rt.motion.halt_on_fault()
    last = rt.trials.life.last
    assert last is not None and last.status == "failed" and "overload" in last.message
    assert not rt.motion.tracking and rt.motion.ramping


def test_tracking_needs_a_target(rt: Runtime) -> None:
    with pytest.raises(ConflictError, match="no target"):
        rt.motion.start_tracking()
    assert not rt.motion.tracking
    with pytest.raises(ConflictError, match="not tracking"):
        rt.motion.stop_tracking()
