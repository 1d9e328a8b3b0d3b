"""Why the robot is stopped, as the server states it (``stop_reason`` in the status and
the telemetry, ``control.ended`` for a lost lease): structured, so a page renders it."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

from fastapi.testclient import TestClient

from csm_console.app.main import create_app
from tests.app.conftest import acquire_lease, console_settings, operator_client, wait_for

POINT_MM = [20.0, 30.0, -380.0]


def status(client: TestClient) -> dict:
    r = client.get("/api/status")
    assert r.status_code == 200, r.text
    return r.json()


def test_a_lost_lease_says_whose_lease_expired_and_when(data_dir: Path) -> None:
    settings = console_settings(data_dir, lease_timeout_s=1.0)
    with operator_client(create_app(settings)) as client:
        token = client.headers["X-CSM-Lease"]
        assert client.post("/api/target", json={"point_mm": POINT_MM}).status_code == 200
        assert client.post("/api/tracking/start").status_code == 200
        # the operator's page goes away: no more heartbeats
        st = wait_for(lambda: (s := status(client))["state"] == "stopped" and s, 5.0)
        reason = st["stop_reason"]
        assert reason["kind"] == "lease_expired" and reason["holder"] == "pytest", reason
        assert reason["timeout_s"] == 1.0
        assert (
            abs(
                (datetime.now().astimezone() - datetime.fromisoformat(reason["at"])).total_seconds()
            )
            < 10
        )
        assert "control lease of 'pytest' expired" in st["message"]
        assert "by the operator" not in st["message"]
        # the page that held it is told, structurally, how its lease ended
        ended = st["control"]["ended"]
        assert ended["kind"] == "expired" and ended["holder"] == "pytest", ended
        assert ended["timeout_s"] == 1.0
        # the next page (no lease of its own yet) sees the same reason, in the status
        # and in the telemetry
        del client.headers["X-CSM-Lease"]
        st = status(client)
        assert st["stop_reason"] == reason and st["control"]["ended"] is None
        with client.websocket_connect("/ws/telemetry") as ws:
            assert ws.receive_json()["stop_reason"] == reason
        # Reset clears it
        acquire_lease(client, "next page")
        assert client.post("/api/reset").status_code == 200
        st = status(client)
        assert not st["stopped"] and st["stop_reason"] is None
        client.headers["X-CSM-Lease"] = token
        assert status(client)["control"]["ended"]["kind"] == "expired"


def test_the_operators_stop_says_who_pressed_it(client: TestClient) -> None:
    assert client.post("/api/stop").status_code == 200
    st = wait_for(lambda: (s := status(client))["state"] == "stopped" and s, 5.0)
    assert st["stop_reason"]["kind"] == "operator" and st["stop_reason"]["holder"] == "pytest"
    assert "stopped by the operator ('pytest')" in st["message"]
    # a second stop keeps the first reason; an operator without the lease is nobody named
    lease = client.headers.pop("X-CSM-Lease")
    assert client.post("/api/stop").status_code == 200
    assert status(client)["stop_reason"] == st["stop_reason"]
    client.headers["X-CSM-Lease"] = lease
    assert client.post("/api/reset").status_code == 200
    del client.headers["X-CSM-Lease"]
    assert client.post("/api/stop").status_code == 200
    reason = wait_for(lambda: status(client)["stop_reason"], 5.0)
    assert reason["kind"] == "operator" and reason["holder"] is None


def test_giving_the_lease_up_while_the_robot_moves_halts_it(client: TestClient) -> None:
    """A page gives its lease up when it closes: with the robot moving, nobody would be
    left in control, so the console halts it (latched) and says whose lease it was."""
    assert client.post("/api/target", json={"point_mm": POINT_MM}).status_code == 200
    assert client.post("/api/tracking/start").status_code == 200
    r = client.delete("/api/session/lease")
    assert r.status_code == 200 and "halted" in r.json()["detail"], r.text
    st = wait_for(lambda: (s := status(client))["state"] == "stopped" and s, 5.0)
    reason = st["stop_reason"]
    assert reason["kind"] == "lease_released" and reason["holder"] == "pytest", reason
    assert "control lease of 'pytest' was given up" in st["message"]
    assert not st["tracking"]["active"]
