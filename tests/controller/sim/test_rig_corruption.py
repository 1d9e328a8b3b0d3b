"""RigConfig.corruption (``bench --corrupt NAME:SEVERITY``): the simulated rig's frames
through a real camera's corruption (csm_console.controller.sim.corruptions); without one
the frames are as before, to the bit."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("albumentations")

from csm_console.controller.sim.rig import RigConfig, SimRig
from csm_console.tools.cli import main
from csm_console.tools.cli.bench import _corruption


def _frames(config: RigConfig) -> tuple[np.ndarray, ...]:
    rig = SimRig(config, true_robot=SimRig.draw_robot(config, 0), noise_seed=1)
    rig.advance_to(0.1)
    return rig.capture(0.05).frames


def test_no_corruption_leaves_the_frames_alone() -> None:
    a, b = _frames(RigConfig()), _frames(RigConfig(corruption=None))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("name", ["gauss_noise", "shadow", "coarse_dropout", "bright_blobs"])
def test_a_corruption_changes_every_camera_and_is_reproducible(name: str) -> None:
    clean = _frames(RigConfig())
    once, again = _frames(RigConfig(corruption=(name, 2))), _frames(RigConfig(corruption=(name, 2)))
    for c, x, y in zip(clean, once, again, strict=True):
        assert x.shape == c.shape and x.dtype == np.uint8
        assert not np.array_equal(x, c)
        np.testing.assert_array_equal(x, y)


def test_coarse_dropout_acts_on_the_markers_only() -> None:
    """The dropout's holes are in each marker's patch: the changed pixels lie near the
    markers' true image points, nowhere else."""
    config = RigConfig(corruption=("coarse_dropout", 3))
    rig = SimRig(config, true_robot=SimRig.draw_robot(config, 0), noise_seed=1)
    clean_rig = SimRig(RigConfig(), true_robot=SimRig.draw_robot(config, 0), noise_seed=1)
    for r in (rig, clean_rig):
        r.advance_to(0.1)
    frames, clean = rig.capture(0.05).frames, clean_rig.capture(0.05).frames
    truth = rig.truth_at(0.05)
    for cam, x, c in zip(rig.cameras, frames, clean, strict=True):
        vv, uu = np.nonzero(x != c)
        assert len(uu) > 0
        points = np.stack([cam.project(truth.end_effector), cam.project(truth.target)])
        d = np.min(np.hypot(uu[:, None] - points[:, 0], vv[:, None] - points[:, 1]), axis=1)
        assert d.max() < 40.0


@pytest.mark.parametrize(
    "bad", [("fog", 2), ("second_ring", 2), ("motion_blur", 0), ("motion_blur", 4), "blur"]
)
def test_bad_corruptions_raise(bad: object) -> None:
    with pytest.raises(ValueError):
        RigConfig(corruption=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        RigConfig(corruption=("gauss_noise", 2), engine="mujoco")


def test_the_switch_parses_name_and_severity() -> None:
    assert _corruption("motion_blur:2") == ["motion_blur", 2]
    for bad in ("motion_blur", "motion_blur:x", "motion_blur:"):
        with pytest.raises(ValueError):
            _corruption(bad)
    assert main(["bench", "--quick", "--corrupt", "fog:2"]) == 2
