"""The jog's routes: lease-gated, strict (a bad body is a 422 and changes nothing), a
jog that the page stops refreshing ends, a lost lease halts a jog."""

from __future__ import annotations

import json
import time
from pathlib import Path

from fastapi.testclient import TestClient

from csm_console.app.main import create_app
from tests.app.conftest import console_settings, operator_client, wait_for

JSON = {"Content-Type": "application/json"}


def status(client: TestClient) -> dict:
    r = client.get("/api/status")
    assert r.status_code == 200, r.text
    return r.json()


def test_jog_routes_are_lease_gated_and_strict(client: TestClient) -> None:
    token = client.headers.pop("X-CSM-Lease")
    for path, body in (
        ("/api/jog", {"axis": "joint0", "direction": 1}),
        ("/api/drives", {"enabled": True}),
        ("/api/home", None),
    ):
        r = client.post(path, json=body)
        assert r.status_code == 409 and "lease" in r.json()["detail"], (path, r.text)
    client.headers["X-CSM-Lease"] = token
    for bad in (
        {"axis": "joint3", "direction": 1},
        {"axis": "x", "direction": 2},
        {"axis": "x", "direction": "1"},
        {"axis": "x", "direction": True},
        {"axis": "x", "direction": 1.0},
        {"axis": "x", "direction": 0},
        {"axis": "x", "direction": 1, "speed": True},
        {"axis": "x"},
        {"axis": "x", "direction": 1, "speed": -1},
        {"axis": "x", "direction": 1, "speed": float("nan")},
        {"axis": "x", "direction": 1, "extra": 0},
    ):
        r = client.post("/api/jog", content=json.dumps(bad), headers=JSON)
        assert r.status_code == 422, (bad, r.text)
    # the same way, a good body is no 422 (refused: the drives are off)
    good = json.dumps({"axis": "x", "direction": -1, "speed": 5})
    assert client.post("/api/jog", content=good, headers=JSON).status_code == 409
    assert client.post("/api/drives", json={"enabled": "yes"}).status_code == 422
    st = status(client)
    assert not st["jog"]["active"] and not st["jog"]["drives_enabled"]
    # homing: refused on the simulated rig, with the reason the status gives
    r = client.post("/api/home")
    assert r.status_code == 409 and "cannot home" in r.json()["detail"]
    assert st["refused"]["home"] == r.json()["detail"]


def test_a_held_jog_moves_and_ends_without_refreshes(client: TestClient) -> None:
    r = client.post("/api/jog", json={"axis": "joint0", "direction": 1})
    assert r.status_code == 409 and "drives are off" in r.json()["detail"]
    assert client.post("/api/drives", json={"enabled": True}).status_code == 200
    assert "jog" in status(client)["allowed"]
    for _ in range(5):
        r = client.post("/api/jog", json={"axis": "joint1", "direction": -1, "speed": 0.3})
        assert r.status_code == 200, r.text
        time.sleep(0.1)
    st = status(client)
    assert st["jog"]["active"] and st["jog"]["axis"] == "joint1"
    assert "jogging" in st["refused"]["track_start"]
    # the page stops refreshing: the jog ends by itself
    wait_for(lambda: not status(client)["jog"]["active"], 2.0)
    assert "not refreshed" in status(client)["jog"]["note"]
    assert not status(client)["stopped"]
    # a jog's end by the route, any time
    assert client.post("/api/jog/stop").status_code == 200


def test_a_lost_lease_halts_a_jog(data_dir: Path) -> None:
    settings = console_settings(data_dir, lease_timeout_s=1.0)
    with operator_client(create_app(settings)) as client:
        assert client.post("/api/drives", json={"enabled": True}).status_code == 200

        def refresh() -> bool:  # the jog is refreshed, the heartbeat is not
            r = client.post("/api/jog", json={"axis": "joint2", "direction": 1})
            return r.status_code == 409

        wait_for(refresh, 5.0, interval=0.1)
        # the lease is released first, then the halt reaches the loop's next cycle
        st = wait_for(lambda: (s := status(client))["stopped"] and s, 2.0)
        assert st["stopped"] and st["stop_reason"]["kind"] == "lease_expired", st
        assert not st["jog"]["active"]
