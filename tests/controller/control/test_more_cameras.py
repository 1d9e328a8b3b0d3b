"""More cameras must never make the controller worse. A third camera (the rig of
docs/rig-sim-3cams.toml) that sees the target ring behind the end-effector's disc at the
start pose (the two overlap in its image, so it finds the disc and loses the ring) stopped
the servo for the whole trial, although the first two cameras see both markers: the
controller went "lost" when a marker was missing in any camera. The tracker now gives
that camera the ring's image through the other two
(csm_console.controller.control.tracking.transfer_hidden). With the first two cameras alone the same
trial converges."""

from __future__ import annotations

import dataclasses

import numpy as np

from csm_console.controller.control.preplan import preplan_grid
from csm_console.controller.control.tracking import transfer_hidden
from csm_console.controller.math.camera_space import project
from csm_console.controller.sim.rig import SimRig
from csm_console.controller.study.experiments import (
    OWN,
    TrialSpec,
    profile_config,
    run_preplan,
    run_trial,
    static_targets,
)

SIDE_CAMERA = (1350.0, -300.0, 650.0)  # the third camera of docs/rig-sim-3cams.toml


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
    # the ring's image in the third camera comes from the other two until it is seen
    # there again: the servo runs, and converges (before: 253.6 mm, 250 cycles lost)
    assert scores["three"][1] == 0 and scores["three"][0] < 0.25, scores


def _view(eye: tuple[float, float, float]) -> np.ndarray:
    """A pinhole camera at ``eye`` (mm) looking at the origin, as view parameters."""
    z = -np.asarray(eye) / np.linalg.norm(eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
    return K @ np.hstack([R, -R @ np.asarray(eye)[:, None]])


def test_transfer_hidden() -> None:
    Ps = [_view(e) for e in ((-450.0, -1430.0, 300.0), (450.0, -1430.0, 300.0), SIDE_CAMERA)]
    X = np.array([20.0, -35.0, 40.0])
    uv = np.stack([project(P, X) for P in Ps])
    hidden = uv.copy()
    hidden[2] = np.nan
    seen = np.array([True, True, False])
    filled = transfer_hidden(Ps, hidden, seen)
    assert filled is not None
    np.testing.assert_allclose(filled, uv, atol=1e-6)
    assert transfer_hidden(Ps, hidden, np.array([True, False, False])) is None
