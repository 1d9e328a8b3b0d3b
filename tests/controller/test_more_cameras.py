"""More cameras must never make the controller worse. A third camera (the rig of
docs/rig-sim-3cams.toml) that sees the target ring behind the end-effector's disc at the
start pose (the two overlap in its image, so it finds the disc and loses the ring) stops
the servo for the whole trial, although the first two cameras see both markers: the
controller goes "lost" when a marker is missing in any camera. With the first two
cameras alone the same trial converges."""

from __future__ import annotations

import dataclasses

import pytest

from controller.experiments import (
    OWN,
    TrialSpec,
    profile_config,
    run_preplan,
    run_trial,
    static_targets,
)
from controller.preplan import preplan_grid
from controller.sim.rig import SimRig

SIDE_CAMERA = (1350.0, -300.0, 650.0)  # the third camera of docs/rig-sim-3cams.toml


@pytest.mark.xfail(
    strict=True,
    reason="a marker missing in one camera stops the servo (LoopState.LOST in "
    "controller/controllers.py) even when two other cameras see both markers",
)
def test_a_third_camera_that_loses_the_ring_does_not_stop_the_servo() -> None:
    two = profile_config("paper")
    three = dataclasses.replace(two, camera_offsets=(*two.camera_offsets, SIDE_CAMERA))
    target = tuple(float(v) for v in static_targets(two.nominal, 4, 1)[3])
    spec = TrialSpec("improved", "static", 8, 0.0, OWN, target=target)
    scores = {}
    for name, config in (("two", two), ("three", three)):
        robot = SimRig.draw_robot(config, 0)
        grid = preplan_grid(config.nominal, 62.5, 37.5)
        samples, _ = run_preplan(config, robot, 1, rig_id=name, grid=grid)
        result = run_trial(spec, config, robot, samples)
        scores[name] = (result.metrics["error_mm"], result.states.count("lost"))
    assert scores["two"][0] < 0.5, scores
    assert scores["three"][0] <= 1.1 * scores["two"][0] + 0.05, scores
