"""A simulated rig with three cameras (docs/rig-sim-3cams.toml) through the API: the
status lists three cameras, the first click gives an epipolar line in each of the other
two, a second click in any other camera sets s* in all three, and tracking brings the
camera-space error below 1 px in every camera."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from csm_console.app.main import create_app
from csm_console.app.rigfile import load_rig_file
from csm_console.app.settings import Settings
from tests.app.conftest import console_settings, operator_client

RIG_FILE = Path(__file__).resolve().parents[2] / "docs" / "rig-sim-3cams.toml"
RIG_ID = "sim-paper-seed0-3cams"
POINT_MM = np.array([-20.0, 25.0, -370.0])


@pytest.fixture(scope="module")
def three_camera_preplan():
    """A coarse pre-plan of the three-camera rig, taken in virtual time."""
    from csm_console.app.rigs import sim_world_config
    from csm_console.controller.control.preplan import preplan_grid
    from csm_console.controller.sim.rig import SimRig
    from csm_console.controller.study.experiments import run_preplan

    config, seed, _ = sim_world_config(load_rig_file(RIG_FILE), Settings(viser=False))
    assert len(config.camera_offsets) == 3
    robot = SimRig.draw_robot(config, seed)
    grid = preplan_grid(config.nominal, 125.0, 75.0)
    samples, _ = run_preplan(config, robot, seed + 1, rig_id=RIG_ID, grid=grid)
    return dataclasses.replace(samples, camera_ids=("sim-cam0", "sim-cam1", "sim-cam2"))


@pytest.fixture
def client3(tmp_path: Path, three_camera_preplan) -> Iterator[TestClient]:
    folder = tmp_path / "data"
    (folder / "preplans").mkdir(parents=True)
    three_camera_preplan.save(folder / "preplans" / f"{RIG_ID}-20260101T000000.json")
    app = create_app(console_settings(folder, rig_file=RIG_FILE))
    with operator_client(app) as c:
        yield c


def test_three_cameras_through_the_api(client3: TestClient) -> None:
    st = client3.get("/api/status").json()
    assert st["rig"]["id"] == RIG_ID
    assert [c["id"] for c in st["rig"]["cameras"]] == ["sim-cam0", "sim-cam1", "sim-cam2"]
    assert st["preplan"]["loaded"]

    uv = client3.app.state.runtime.world.true_image_points(POINT_MM)
    assert uv.shape == (3, 2)
    # the first click, in camera 2: its epipolar line in cameras 0 and 1
    r = client3.post("/api/target", json={"camera": 2, "u": uv[2, 0], "v": uv[2, 1]})
    assert r.status_code == 200, r.text
    lines = r.json()["pending"]["epipolar"]
    assert [e["camera"] for e in lines] == [0, 1]
    for e in lines:
        a, b, c = e["line"]
        assert abs(a * uv[e["camera"], 0] + b * uv[e["camera"], 1] + c) < 5.0
    # the second, in camera 0: the target, with s* in all three cameras
    r = client3.post("/api/target", json={"camera": 0, "u": uv[0, 0], "v": uv[0, 1]})
    assert r.status_code == 200, r.text
    target = r.json()
    assert target["mode"] == "pixels" and target["pending"] is None
    assert len(target["s_star"]) == 3
    assert np.linalg.norm(np.asarray(target["point_mm"]) - POINT_MM) < 10.0
    # camera 1 was not clicked: its s* is the point's projection, near the true image
    assert np.linalg.norm(np.asarray(target["s_star"][1]) - uv[1]) < 10.0

    assert client3.post("/api/tracking/start").status_code == 200
    with client3.websocket_connect("/ws/telemetry") as ws:
        for _ in range(400):
            msg = ws.receive_json()
            es = [c["e_norm"] for c in msg["cameras"]]
            if len(es) == 3 and all(e is not None and e < 1.0 for e in es):
                break
        else:
            raise AssertionError(f"tracking did not converge below 1 px: {es}")
    assert msg["state"] in ("holding", "approaching", "tracking"), msg["state"]
    for c in range(3):
        with client3.websocket_connect(f"/ws/camera/{c}") as ws:
            assert len(ws.receive_bytes()) > 1000
