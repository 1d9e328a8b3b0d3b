"""Replay: the console served read-only from a recorded trial (no rig is opened, the
control routes refuse), and its cursor: seek, play, speed."""

from __future__ import annotations

import dataclasses
import json
import math
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from csm_console.app import rigs
from csm_console.app.control_schemas import controller_infos
from csm_console.tools.replay import create_replay_app
from tests.app.conftest import console_settings, wait_for
from tests.app.routes.test_recording import record_trial


@pytest.fixture
def recording(client: TestClient, tmp_path: Path) -> Path:
    path = tmp_path / "trial.mcap"
    path.write_bytes(record_trial(client, duration_s=1.0))
    return path


def test_replay_is_read_only_and_seeks(
    recording: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_rig(*args: object, **kwargs: object) -> None:
        raise AssertionError("replay opened a rig")

    monkeypatch.setattr(rigs, "build_rig", no_rig)
    settings = console_settings(tmp_path / "replay-data")
    with TestClient(create_replay_app(recording, settings)) as c:
        st = c.get("/api/status").json()
        assert st["role"] == "monitor" and st["rig"]["kind"] == "replay"
        n = st["replay"]["count"]
        assert n >= 10 and st["replay"]["index"] == 0 and not st["replay"]["playing"]
        # what the page reads is there (a 404 it would ask again and again)
        assert [x["name"] for x in c.get("/api/controllers").json()] == [
            x.name for x in controller_infos()
        ]
        for method, path, body in [
            ("POST", "/api/session/lease", {"name": "x"}),
            ("POST", "/api/target", {"point_mm": [0, 0, -380]}),
            ("POST", "/api/tracking/start", None),
            ("POST", "/api/trials", {"protocol": "current"}),
            ("POST", "/api/preplan", {}),
            ("PUT", "/api/config", {"controller": "paper"}),
            ("POST", "/api/recording", {"on": True}),
            ("DELETE", "/api/trials/1", None),
        ]:
            r = c.request(method, path, json=body)
            assert r.status_code == 403, (path, r.status_code)
            assert "read-only" in r.json()["detail"]

        r = c.post("/api/replay", json={"index": 5})
        assert r.status_code == 200 and r.json()["index"] == 5
        with c.websocket_connect("/ws/telemetry") as ws:
            tel = json.loads(ws.receive_text())
            assert tel["replay"]["index"] == 5 and tel["type"] == "telemetry"
        with c.websocket_connect("/ws/camera/1") as ws:
            msg = ws.receive_bytes()
            (k,) = struct.unpack(">I", msg[:4])
            meta = json.loads(msg[4 : 4 + k])
            assert meta["camera"] == 1
            img = cv2.imdecode(np.frombuffer(msg[4 + k :], np.uint8), cv2.IMREAD_UNCHANGED)
            assert img.shape[:2] == (meta["height"], meta["width"])
        hist = c.get("/api/replay/telemetry", params={"start": 0, "end": 5}).json()
        assert len(hist) == 6 and hist[5]["seq"] == tel["seq"]
        # a cycle of the approach: the camera message draws the recorded plan's meeting point
        planned = [i for i, h in enumerate(hist) if h["plan"] is not None]
        assert planned, "the approach's first cycles were not shaped by the planner"
        c.post("/api/replay", json={"index": planned[-1]})
        with c.websocket_connect("/ws/camera/1") as ws:
            msg = ws.receive_bytes()
            (k,) = struct.unpack(">I", msg[:4])
            meta = json.loads(msg[4 : 4 + k])
        assert meta["plan_uv"] == hist[planned[-1]]["cameras"][1]["plan_uv"] is not None

        c.post("/api/replay", json={"speed": 8, "playing": True})
        end = wait_for(lambda: (s := c.get("/api/replay").json())["index"] == n - 1 and s, 10)
        assert not end["playing"]  # it stops at the end
        assert c.post("/api/replay", json={"speed": 100}).status_code == 422
        # non-finite numbers are a 422, never a 500 (JSON's Infinity, NaN; 1e400 parses
        # as infinity)
        for body in (
            '{"speed": Infinity}',
            '{"speed": NaN}',
            '{"speed": 1e400}',
            '{"index": 1e400}',
        ):
            r = c.post("/api/replay", content=body, headers={"content-type": "application/json"})
            assert r.status_code == 422, (body, r.status_code, r.text)
        assert c.get("/api/replay").json()["speed"] == 8


def test_the_player_refuses_non_finite_speeds() -> None:
    """The player itself, whatever its caller validated: a speed that is not a finite
    number within range is refused, a far index is clamped."""
    from csm_console.controller.math.validation import InputError
    from csm_console.tools.replay import Player, Recording

    rec = Recording(Path("x.mcap"), [0.0, 0.05], [{}, {}], [[b""], [b""]], ("c0",), {})
    player = Player(rec)
    for speed in (math.inf, -math.inf, math.nan, 0.0, -1.0, 1e400, 100.0):
        with pytest.raises(InputError):
            player.control(speed=speed)
    player.control(index=10**30, speed=2.0)
    assert player.index == 1 and player.speed == 2.0


def test_the_3d_view_draws_the_replayed_cycles(recording: Path) -> None:
    from csm_console.app.scene import SceneView
    from csm_console.tools.replay import Recording, _geometry, snapshot_of

    rec = Recording.load(recording)
    scene = SceneView(_geometry(rec), port=0)
    try:
        for i in (0, len(rec.t) // 2, len(rec.t) - 1):
            snap = snapshot_of(rec, i)
            assert snap.theta.shape == (3,) and np.all(np.isfinite(snap.theta))
            assert snap.cameras[0].frame.shape[:2] == rec.image_size()[::-1]
            scene.draw(snap)
        # the recorded intercept plan comes back, and the view marks its meeting point
        i = next(i for i, tel in enumerate(rec.telemetry) if tel["plan"] is not None)
        snap = snapshot_of(rec, i)
        assert snap.plan is not None
        assert snap.plan.meeting_mm.tolist() == rec.telemetry[i]["plan"]["meeting_mm"]
        scene.draw(snap)
        assert scene._robot.plan.visible
        scene.draw(dataclasses.replace(snap, plan=None))  # a cycle without one
        assert not scene._robot.plan.visible
        # a recording made before plans were recorded: no plan, no meeting point
        old = {k: v for k, v in rec.telemetry[i].items() if k != "plan"}
        old["cameras"] = [{k: v for k, v in c.items() if k != "plan_uv"} for c in old["cameras"]]
        rec.telemetry[i] = old
        assert snapshot_of(rec, i).plan is None
        assert snapshot_of(rec, i).cameras[0].plan_uv is None
        msg = rec.camera_payload(i, 0)
        (k,) = struct.unpack(">I", msg[:4])
        assert json.loads(msg[4 : 4 + k])["plan_uv"] is None
    finally:
        scene.close()


def test_the_replay_button_serves_a_recorded_trial(client: TestClient) -> None:
    import urllib.error
    import urllib.request

    record_trial(client, duration_s=0.5)
    trial = client.get("/api/trials").json()[0]
    assert trial["recording"] is True
    r = client.post(f"/api/trials/{trial['id']}/replay")
    assert r.status_code == 200, r.text
    # the TestClient's host is "testserver": the replay listens on the console's host
    url = r.json()["url"].replace("testserver", "127.0.0.1")
    with urllib.request.urlopen(url + "api/replay", timeout=5) as resp:
        state = json.loads(resp.read())
    assert state["file"] == f"trial-{trial['id']}.mcap" and state["count"] >= 5
    req = urllib.request.Request(url + "api/tracking/start", method="POST")
    with pytest.raises(urllib.error.HTTPError) as refused:
        urllib.request.urlopen(req, timeout=5)
    assert refused.value.code == 403
    assert client.post("/api/trials/999/replay").status_code == 404


def test_a_replay_child_ends_once_its_tab_closed_and_takes_the_consoles_viser_port(
    recording: Path,
) -> None:
    """The Replay button's child: its 3D view starts at the console's viser port (not
    8080), and it ends once no page has watched it for ``unwatched_exit_s``."""
    import time
    import urllib.request

    from websockets.sync.client import connect

    from csm_console.app.replay_servers import ReplayServers
    from tests.app.conftest import free_port

    with pytest.raises(ValueError, match="unwatched_exit_s must be > 0"):
        ReplayServers("127.0.0.1", unwatched_exit_s=0.0)
    viser_port = free_port()
    servers = ReplayServers("127.0.0.1", viser=True, viser_port=viser_port, unwatched_exit_s=2.0)
    try:
        port = servers.open(recording, timeout_s=90.0)  # a loaded machine starts it slowly
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/status", timeout=5) as r:
            url = json.loads(r.read())["viser"]["url"]
        assert viser_port <= int(url.rsplit(":", 1)[1]) < viser_port + 20, url
        # a page watches it (its telemetry socket; paused: nothing is sent) for longer
        # than the limit: it stays
        with connect(f"ws://127.0.0.1:{port}/ws/telemetry"):
            time.sleep(4.0)
            assert servers.running
        # the tab closed: it ends by itself
        wait_for(lambda: not servers.running, timeout=30)
    finally:
        servers.close()
