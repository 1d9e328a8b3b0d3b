"""The jog part: hold to move through the supervisor, stop on release, on a missed
refresh, at a soft limit, on STOP and with the lease; drives; homing only where the rig
has endstops."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from csm_console.app.runtime import ConflictError, Runtime
from csm_console.app.runtime.actions import HOMING_UNSUPPORTED, refusals
from csm_console.app.runtime.jog_part import JOG_LEASE_S
from csm_console.app.snapshot import StopReason
from tests.app.conftest import console_settings

EXPIRED = StopReason("lease_expired", "2026-01-01T00:00:00+00:00", "pytest", 3.0)


@pytest.fixture
def rt(data_dir: Path) -> Iterator[Runtime]:
    runtime = Runtime(console_settings(data_dir))
    runtime.run_virtual(lambda: True, max_s=0.1)  # a first snapshot: the encoders
    yield runtime
    runtime.close()


def _theta(rt: Runtime) -> np.ndarray:
    assert rt.snapshot is not None
    return np.asarray(rt.snapshot.theta, dtype=np.float64)


def _hold(rt: Runtime, axis: str, direction: int, seconds: float, **kw: float) -> None:
    """Hold a jog for ``seconds`` of rig time, refreshed every 0.1 s as the page does."""
    t_end = rt.rig.t + seconds
    while rt.rig.t < t_end:
        rt.jog.jog(axis, direction, **kw)  # type: ignore[arg-type]
        t_next = rt.rig.t + 0.1
        rt.run_virtual(lambda t_next=t_next: rt.rig.t >= t_next, max_s=0.2)


def _settle(rt: Runtime) -> None:
    """The command ramps to rest, and the drives (their lag) follow."""
    rt.run_virtual(lambda: not rt.motion.ramping, max_s=3.0)
    rt.run_virtual(lambda: False, max_s=0.5)


def test_a_jog_needs_the_drives_on_then_moves_its_joint_and_stops_on_release(
    rt: Runtime,
) -> None:
    with pytest.raises(ConflictError, match="drives are off"):
        rt.jog.jog("joint0", 1)
    assert "jog" in refusals(rt.action_state())
    rt.jog.set_drives(True)
    assert "jog" not in refusals(rt.action_state())
    before = _theta(rt)
    _hold(rt, "joint0", 1, 0.5, speed=0.3)
    moved = _theta(rt) - before
    assert moved[0] > 0.05 and abs(moved[1]) < 1e-3 and abs(moved[2]) < 1e-3
    assert rt.motion.moving and rt.jog.active
    assert rt.snapshot is not None and rt.snapshot.state == "jogging"
    assert rt.snapshot.message.startswith("jogging joint 0 + at 0.30 rad/s")
    # the supervisor's limits hold: never faster than the jog asked
    assert np.max(np.abs(rt.motion.supervisor.last_q_dot)) <= 0.3 + 1e-9
    assert rt.jog.release()
    _settle(rt)
    at_rest = _theta(rt)
    rt.run_virtual(lambda: False, max_s=0.3)
    assert np.allclose(_theta(rt), at_rest, atol=1e-4)
    assert not rt.motion.moving and not rt.motion.stopped  # a release is not latched


def test_a_jog_that_is_not_refreshed_ends(rt: Runtime) -> None:
    rt.jog.set_drives(True)
    rt.jog.jog("joint1", -1)
    rt.run_virtual(lambda: not rt.jog.active, max_s=2.0)
    assert not rt.jog.active and f"{JOG_LEASE_S:g} s" in rt.jog.note
    _settle(rt)
    assert not np.any(rt.motion.supervisor.last_q_dot)


def test_the_speed_is_capped_by_the_rigs_limits(rt: Runtime) -> None:
    rt.jog.set_drives(True)
    held = rt.jog.jog("joint2", 1, speed=500.0)
    assert held.speed == pytest.approx(rt.jog.max_joint_speed)
    assert rt.jog.max_joint_speed < rt.setup.safety.max_joint_speed


def test_a_jog_towards_a_limit_stops_at_it_and_says_why(rt: Runtime) -> None:
    rt.jog.set_drives(True)
    _, hi = rt.jog.soft_limits()
    with pytest.raises(ConflictError):  # a joint jogged up to its limit...
        _hold(rt, "joint0", 1, 8.0, speed=1.0)
    assert "joint 0 is at its soft limit" in rt.jog.note
    # at it (the drives' lag carries it a few mrad on, still well inside their range)
    assert hi - 0.05 < _theta(rt)[0] <= hi + 0.02 < rt.setup.safety.joint_limits[1]
    _settle(rt)
    # ... stays refused that way, and may move away
    with pytest.raises(ConflictError, match="soft limit"):
        rt.jog.jog("joint0", 1)
    rt.jog.jog("joint0", -1)
    assert rt.jog.active


def test_a_cartesian_jog_moves_along_its_axis(rt: Runtime) -> None:
    rt.jog.set_drives(True)
    p0 = rt.p_nom.copy()
    _hold(rt, "z", -1, 0.6, speed=30.0)
    d = rt.p_nom - p0
    assert d[2] < -5.0 and abs(d[0]) < 0.2 * abs(d[2]) and abs(d[1]) < 0.2 * abs(d[2])


def test_a_stop_or_a_lost_lease_ends_a_jog_latched(rt: Runtime) -> None:
    rt.jog.set_drives(True)
    rt.jog.jog("joint0", 1)
    assert rt.motion.halt_if_moving(EXPIRED)  # jogging is motion: the lease halts it
    assert not rt.jog.active and rt.motion.stopped
    with pytest.raises(ConflictError, match="stopped"):
        rt.jog.jog("joint0", 1)


def test_a_jog_is_refused_while_tracking_or_a_preplan_runs(rt: Runtime) -> None:
    rt.jog.set_drives(True)
    rt.preplan.start(60.0, 60.0)
    with pytest.raises(ConflictError, match="pre-plan"):
        rt.jog.jog("x", 1)
    rt.preplan.cancel()
    rt.jog.jog("x", 1)
    # and while a jog is held, the idle-only actions are refused
    refused = refusals(rt.action_state())
    assert "jogging" in refused["track_start"] and "jogging" in refused["preplan_start"]
    with pytest.raises(ConflictError, match="jogging"):
        rt.preplan.start(60.0, 60.0)


def test_disabling_the_drives_while_jogging_stops_first(rt: Runtime) -> None:
    rt.jog.set_drives(True)
    _hold(rt, "joint0", 1, 0.3)
    detail = rt.jog.set_drives(False)
    assert "stopping" in detail and rt.motion.stopped and not rt.jog.active
    _settle(rt)
    rt.run_virtual(lambda: not rt.jog.drives_enabled, max_s=1.0)
    assert not rt.jog.drives_enabled
    with pytest.raises(ConflictError, match="Reset"):
        rt.jog.set_drives(True)


def test_homing_is_refused_on_a_rig_without_endstops(rt: Runtime) -> None:
    assert refusals(rt.action_state())["home"] == HOMING_UNSUPPORTED
    with pytest.raises(ConflictError, match="cannot home"):
        rt.jog.home()
    status = rt.status()
    assert status.jog is not None and not status.jog.can_home
    lo, hi = rt.setup.safety.joint_limits
    assert status.jog.soft_limits_rad == pytest.approx(rt.jog.soft_limits())
    assert lo < status.jog.soft_limits_rad[0] < status.jog.soft_limits_rad[1] < hi
