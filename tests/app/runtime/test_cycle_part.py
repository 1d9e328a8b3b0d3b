"""The cycle part: the measurements a snapshot carries (the target and the vision
system's error from one triangulation, the plan's meeting point in every camera) and the
state the operator is told."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from csm_console.app.runtime import Runtime
from csm_console.app.runtime.cycle_part import measure, plan_pixels
from csm_console.controller.control.cycle import CyclePlan
from csm_console.controller.math.camera_space import project_views
from tests.app.conftest import console_settings

POINT_MM = np.array([10.0, -20.0, -400.0])


@pytest.fixture
def rt(data_dir: Path) -> Iterator[Runtime]:
    runtime = Runtime(console_settings(data_dir))
    yield runtime
    runtime.close()


def test_measure_triangulates_the_target_and_the_error(rt: Runtime) -> None:
    Ps = rt.targets.view_parameters()
    s_star = project_views(Ps, POINT_MM)
    s = project_views(Ps, POINT_MM + np.array([0.0, 3.0, 4.0]))
    target, err = measure(Ps, s, s_star)
    assert target is not None and np.linalg.norm(target - POINT_MM) < 1e-6
    assert err == pytest.approx(5.0, abs=1e-6)
    target, err = measure(Ps, None, s_star)  # no end-effector seen: no error
    assert target is not None and np.isnan(err)
    assert measure(None, s, s_star) == (None, pytest.approx(np.nan, nan_ok=True))


def test_the_plan_is_drawn_where_its_meeting_point_projects(rt: Runtime) -> None:
    Ps = rt.targets.view_parameters()
    plan = CyclePlan(t_act=0.1, t_meet=0.5, meeting_mm=POINT_MM, landing=False, weight=1.0)
    np.testing.assert_allclose(plan_pixels(plan, Ps), project_views(Ps, POINT_MM))
    assert plan_pixels(None, Ps) is None and plan_pixels(plan, None) is None


def test_each_cycle_publishes_a_snapshot_with_its_state(rt: Runtime) -> None:
    rt.run_virtual(lambda: True, max_s=0.2)
    snap = rt.snapshot
    assert snap is not None and snap.state == "idle" and len(snap.cameras) == rt.n_cameras
    assert len(rt.cycle.cycle_ms) == len(rt.cycle.loop_ms) >= 1
    rt.targets.set_point(POINT_MM)
    rt.motion.start_tracking()
    rt.motion.fault = "drive fault: overload"
    rt.run_virtual(lambda: True, max_s=0.2)
    assert rt.snapshot is not None and rt.snapshot.seq > snap.seq
    assert rt.snapshot.state in ("stopping", "fault")
    assert "overload" in rt.snapshot.message or "decelerating" in rt.snapshot.message
