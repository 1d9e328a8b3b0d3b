"""Errors: only the project's input errors (and pydantic's request validation) are 422;
any other exception is a 500, logged with its traceback, and never moves the robot."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from fastapi.testclient import TestClient

from csm_console.controller.math.validation import InputError
from tests.app.conftest import wait_for

POINT_MM = [20.0, 30.0, -380.0]


def status(client: TestClient) -> dict:
    r = client.get("/api/status")
    assert r.status_code == 200, r.text
    return r.json()


def test_input_errors_are_422_with_their_reason(client: TestClient) -> None:
    r = client.post("/api/preplan/load", json={"name": "nothing-here.json"})
    assert r.status_code == 422 and "no saved pre-plan named" in r.json()["detail"]
    r = client.post("/api/trials", json={"protocol": "conveyor"})
    assert r.status_code == 422 and "speed_mm_s" in r.json()["detail"]
    r = client.post("/api/target", json={"point_mm": [0.0, 0.0, -100.0]})
    assert r.status_code == 422 and "outside the workspace" in r.json()["detail"]
    assert issubclass(InputError, ValueError)  # callers that catch ValueError still do
    st = status(client)
    assert st["fault"] is None and st["target"]["mode"] == "none"


def test_a_bug_in_a_read_is_a_500_not_a_client_error(
    client: TestClient, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    def broken() -> list[dict]:
        raise ValueError("a bug deep inside")  # a ValueError that is no input error

    monkeypatch.setattr(client.app.state.runtime.store, "list_trials", broken)
    with caplog.at_level(logging.ERROR, logger="csm_console.app.main"):
        r = client.get("/api/trials")
    assert r.status_code == 500, r.text
    assert "internal error" in r.json()["detail"] and "log" in r.json()["detail"]
    logged = [rec for rec in caplog.records if rec.name == "csm_console.app.main"]
    assert logged and logged[-1].exc_info is not None  # with its traceback
    assert "a bug deep inside" in caplog.text


def test_a_bug_in_an_action_is_a_500_and_halts_the_robot(
    client: TestClient, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    runtime = client.app.state.runtime
    assert client.post("/api/target", json={"point_mm": POINT_MM}).status_code == 200
    assert client.post("/api/tracking/start").status_code == 200
    wait_for(lambda: np.any(client.app.state.runtime.snapshot.q_dot != 0), 5.0)

    def broken() -> None:
        runtime.motion.tracking = True  # half done, then a bug
        raise ValueError("a bug in the action")

    monkeypatch.setattr(runtime.targets, "track_ring", broken)
    with caplog.at_level(logging.ERROR):
        r = client.post("/api/target", json={"marker": "ring"})
    assert r.status_code == 500, r.text
    assert "a bug in the action" in caplog.text
    # a latched fault: the robot ramps to rest and stays there until Reset
    st = status(client)
    assert st["fault"] and "internal error" in st["fault"]
    # the cycle after the fault ends the tracking (Runtime._halt_on_bug): under load the
    # status can come before it
    wait_for(lambda: not status(client)["tracking"]["active"], 5.0)
    assert not status(client)["tracking"]["active"]
    wait_for(lambda: not np.any(runtime.snapshot.q_dot), 5.0)
    for _ in range(5):
        snap = runtime.wait_snapshot(runtime.snapshot.seq, 1.0)
        assert snap is not None and not np.any(snap.q_dot)
    r = client.post("/api/tracking/start")
    assert r.status_code == 409 and "Reset" in r.json()["detail"]
