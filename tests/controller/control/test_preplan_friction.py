"""The pre-plan on a robot that static friction holds off its pose
(csm_console.controller.control.preplan.PreplanRunner): a correction waits a period for
its effect, and a robot standing still after it, within ``stuck_tolerance_rad``, is
sampled where it stands (docs/mujoco.md)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.control.preplan import PreplanRunner, preplan_grid
from csm_console.controller.control.rig import Observation
from csm_console.controller.math.kinematics import forward_kinematics
from csm_console.controller.sim.rig import RigConfig
from csm_console.controller.vision.markers import FrameDetections, MarkerDetection, MarkerStatus

GEOM = RigConfig().nominal


class _SeesTheDisc:
    """A detector that finds the disc at the image's centre in every frame."""

    def detect(
        self,
        image: NDArray[np.uint8],
        disc_hint: ArrayLike | None = None,
        ring_hint: ArrayLike | None = None,
    ) -> FrameDetections:
        disc = MarkerDetection(MarkerStatus.FOUND_FULL_FRAME, np.array([320.0, 240.0]), 200.0)
        return FrameDetections(disc, MarkerDetection(MarkerStatus.LOST, None, 0.0))


def _run(offset_rad: float, cycles: int = 80) -> tuple[PreplanRunner, list[np.ndarray]]:
    """The runner on a robot that never moves: its encoders read the first pose's goal
    plus ``offset_rad`` on joint 0. Returns the runner and the commands it sent."""
    runner = PreplanRunner(
        GEOM,
        preplan_grid(GEOM)[:1],
        _SeesTheDisc(),
        max_joint_speed=2.0,
        identify=False,
        noise_frames=0,
    )
    theta = runner.goals[0] + np.array([offset_rad, 0.0, 0.0])
    frames = (np.zeros((480, 640), np.uint8),) * 2
    sent = []
    for k in range(cycles):
        if runner.done:
            break
        t = 0.048 * k
        r = runner.step(Observation(t, frames, (t, t), theta.copy()))
        sent.append(r.q_dot)
    return runner, sent


def test_a_robot_held_by_friction_is_sampled_where_it_stands() -> None:
    runner, sent = _run(6e-3)  # beyond tolerance_rad (3 mrad), within stuck_tolerance_rad
    log = runner.log()
    assert runner.done and runner.skipped == 0 and log.X.shape[0] == 1
    theta = runner.goals[0] + np.array([6e-3, 0.0, 0.0])
    assert np.allclose(log.X[0], forward_kinematics(theta, GEOM))
    corrections = [q for q in sent[2:] if np.any(q != 0.0)]  # after the planned move
    assert len(corrections) == 1  # one correction, then a period for it to act
    assert len(sent) <= 6


def test_a_robot_further_off_is_corrected_until_it_times_out() -> None:
    runner, sent = _run(2e-2)  # beyond stuck_tolerance_rad: friction does not excuse it
    assert runner.done and runner.skipped == 1 and runner.log().X.shape[0] == 0
    corrections = [k for k, q in enumerate(sent) if k >= 2 and np.any(q != 0.0)]
    assert np.all(np.diff(corrections) >= 2)  # each waits for the one before to act
