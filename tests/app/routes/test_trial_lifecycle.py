"""The trial life cycle as a client sees it: a script that follows ``GET /api/status``
can run trials back to back (the status and the runtime's refusals agree)."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

from tests.app.conftest import wait_for

POINT_MM = [20.0, 30.0, -380.0]


def status(client: TestClient) -> dict:
    r = client.get("/api/status")
    assert r.status_code == 200, r.text
    return r.json()


def test_trials_back_to_back_following_the_status(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    runtime = client.app.state.runtime
    step = runtime.controller.step

    def heavy_step(obs):  # a cycle as busy as a real rig's (detection at full size)
        time.sleep(0.02)
        return step(obs)

    # a trial starts at the beginning of a cycle and the cycle's snapshot is published at
    # its end: the heavier the cycle, the longer a status read from the snapshot lagged
    monkeypatch.setattr(runtime.controller, "step", heavy_step)
    # the fastest protocol: a short trial on the current target (no scene to set up)
    assert client.post("/api/target", json={"point_mm": POINT_MM}).status_code == 200
    ids = []
    for i in range(8):
        r = client.post("/api/trials", json={"protocol": "current", "duration_s": 0.25})
        assert r.status_code == 202, (i, r.text)
        trial_id = r.json()["id"]
        # once its POST has returned, the status names the trial (never a stale null)
        st = status(client)
        assert st["trial"] is not None and st["trial"]["id"] == trial_id, (i, st["trial"])
        if st["trial"] is not None:
            assert "trial_start" not in st["allowed"], st["refused"]
        # a client that waits for "trial": null may start the next one at once
        st = wait_for(lambda: (s := status(client))["trial"] is None and s, 10.0, 0.005)
        assert st["last_trial"] == {"id": trial_id, "status": "complete", "message": ""}, st[
            "last_trial"
        ]
        # the allowed actions follow the same rules: the next trial may start
        assert "trial_start" in st["allowed"] and "trial_cancel" not in st["allowed"], st
        ids.append(trial_id)
    trials = {t["id"]: t for t in client.get("/api/trials").json()}
    assert [trials[i]["status"] for i in ids] == ["complete"] * len(ids)
    # 0.25 s of 48 ms cycles: five, fewer when a loaded machine makes cycles overrun
    assert all(trials[i]["n_samples"] >= 2 for i in ids)


@pytest.mark.parametrize("protocol", ["current", "conveyor"])
def test_stop_tracking_during_a_trial_ends_it(client: TestClient, protocol: str) -> None:
    """A trial's motion is the trial: Stop tracking brings the robot to rest and ends the
    trial, kept and marked cancelled — in its move to the start pose (conveyor) as well
    as on the target ("current") — instead of leaving it to record a robot at rest."""
    assert client.post("/api/target", json={"point_mm": POINT_MM}).status_code == 200
    body = {"protocol": protocol, "duration_s": 5.0}
    r = client.post(
        "/api/trials", json={**body, "speed_mm_s": 95} if protocol == "conveyor" else body
    )
    assert r.status_code == 202, r.text
    trial_id = r.json()["id"]
    wait_for(lambda: status(client)["state"] in ("homing", "approaching", "tracking"), 10.0)
    r = client.post("/api/tracking/stop")
    assert r.status_code == 200, r.text
    st = wait_for(lambda: (s := status(client))["trial"] is None and s, 5.0)
    assert {k: st["last_trial"][k] for k in ("id", "status")} == {
        "id": trial_id,
        "status": "cancelled",
    }
    assert st["last_trial"]["message"] == "tracking stopped by the operator"
    trial = client.get(f"/api/trials/{trial_id}").json()
    assert trial["status"] == "cancelled" and "tracking stopped" in trial["message"]
    st = wait_for(lambda: (s := status(client))["state"] == "idle" and s, 10.0)
    assert not st["stopped"] and "trial_start" in st["allowed"]  # not latched
