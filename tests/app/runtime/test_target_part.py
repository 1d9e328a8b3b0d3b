"""The target part: two clicks in two cameras make a target (the second moved onto the
first's epipolar line), a 3D point is projected into every camera, and refusals change
nothing."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from csm_console.app.runtime import ConflictError, Runtime
from csm_console.app.runtime.targets import PendingClick
from csm_console.app.schemas import TargetInfo
from csm_console.controller.math.camera_space import project
from csm_console.controller.math.validation import InputError
from tests.app.conftest import console_settings

POINT_MM = np.array([10.0, -20.0, -400.0])


@pytest.fixture
def rt(data_dir: Path) -> Iterator[Runtime]:
    runtime = Runtime(console_settings(data_dir))
    yield runtime
    runtime.close()


def test_two_clicks_in_two_cameras_give_the_point_and_its_projections(rt: Runtime) -> None:
    Ps = rt.targets.view_parameters()
    uv = [project(P, POINT_MM) for P in Ps]
    first = rt.targets.click(0, *uv[0])
    assert first.mode == "none" and isinstance(first.pending, PendingClick)
    assert first.pending.camera == 0 and [c for c, _ in first.pending.epipolar] == [1]
    a, b, c = first.pending.line_in(1)
    assert a * a + b * b == pytest.approx(1.0)
    assert abs(a * uv[1][0] + b * uv[1][1] + c) < 1.0  # the true point lies on the line
    # the status schema reads the pending click as the API documents it
    TargetInfo.model_validate(first.to_json())
    # a second click 3 px off the line is moved onto it
    second = rt.targets.click(1, uv[1][0] + 3 * a, uv[1][1] + 3 * b)
    assert second.mode == "pixels" and second.source == "clicks" and second.pending is None
    assert second.point_mm is not None
    assert np.linalg.norm(second.point_mm - POINT_MM) < 2.0
    assert second.s_star is not None and second.s_star.shape == (2 * rt.n_cameras,)


def test_a_second_click_in_the_same_camera_starts_again(rt: Runtime) -> None:
    rt.targets.click(0, 100.0, 100.0)
    again = rt.targets.click(0, 200.0, 150.0)
    assert again.pending is not None and again.pending.uv == (200.0, 150.0)


def test_refused_clicks_and_points_change_nothing(rt: Runtime) -> None:
    before = rt.targets.target
    w, _ = rt.setup.image_size
    with pytest.raises(InputError, match="outside camera 0"):
        rt.targets.click(0, w + 5.0, 10.0)
    with pytest.raises(InputError, match="camera must be"):
        rt.targets.click(rt.n_cameras, 10.0, 10.0)
    with pytest.raises(InputError, match="outside the workspace"):
        rt.targets.set_point(np.array([0.0, 0.0, -100.0]))
    assert rt.targets.target is before


def test_a_point_is_projected_into_every_camera_and_given_to_the_controller(rt: Runtime) -> None:
    target = rt.targets.set_point(POINT_MM)
    Ps = rt.targets.view_parameters()
    want = np.concatenate([project(P, POINT_MM) for P in Ps])
    assert target.s_star is not None
    np.testing.assert_allclose(target.s_star, want)
    assert rt.controller is not None
    assert rt.controller.tracker.mode == "pixels"
    np.testing.assert_allclose(rt.controller.tracker.fixed_s_star, want)


def test_the_target_cannot_be_cleared_under_a_tracking_robot(rt: Runtime) -> None:
    rt.targets.set_point(POINT_MM)
    rt.motion.start_tracking()
    with pytest.raises(ConflictError, match="stop tracking"):
        rt.targets.clear()
    rt.motion.stop_tracking()
    assert rt.targets.clear().mode == "none"


def test_without_a_preplan_there_is_no_model_to_click_through(tmp_path: Path) -> None:
    rt = Runtime(console_settings(tmp_path / "empty"))
    try:
        with pytest.raises(ConflictError, match="no pre-plan"):
            rt.targets.click(0, 10.0, 10.0)
        assert rt.targets.target.pending is None
    finally:
        rt.close()
