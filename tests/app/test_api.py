"""The console's REST and WebSocket API on the simulated rig (real-time loop thread)."""

from __future__ import annotations

import gc
import io
import json
import math
import struct
import time

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from fastapi.testclient import TestClient

from csm_console.app.main import create_app
from csm_console.controller.control.controllers import improved_config
from csm_console.controller.math.target_filter import NIS_RANGE
from tests.app.conftest import console_settings, operator_client, wait_for

POINT_MM = np.array([20.0, 30.0, -380.0])


def true_clicks(client: TestClient, X) -> np.ndarray:
    """Where the simulated cameras really see base-frame point X, shape (2, 2), px."""
    return client.app.state.runtime.world.true_image_points(np.asarray(X))


def status(client: TestClient) -> dict:
    r = client.get("/api/status")
    assert r.status_code == 200, r.text
    return r.json()


def test_status_reports_rig_preplan_and_role(client: TestClient) -> None:
    st = status(client)
    assert st["role"] == "operator"
    assert st["rig"]["id"] == "sim-paper-seed0"
    assert [c["width"] for c in st["rig"]["cameras"]] == [640, 640]
    assert st["preplan"]["loaded"] and st["preplan"]["n_samples"] > 300
    assert st["state"] == "idle" and not st["stopped"] and st["fault"] is None
    assert st["target"]["mode"] == "none"


def test_the_consoles_start_up_heap_is_out_of_the_collectors_reach(data_dir) -> None:
    """A full collection of the heap a console builds at start-up held the GIL for about
    100 ms, as long as a hardware rig's bus may go silent: while the console runs, that
    heap is frozen (a full collection walks only what came after); closed, it is not."""
    with operator_client(create_app(console_settings(data_dir))):
        assert gc.get_freeze_count() > 10 * len(gc.get_objects())
    assert gc.get_freeze_count() == 0


def test_status_shows_the_identified_loop_and_the_gains(client: TestClient) -> None:
    loop = status(client)["preplan"]["loop"]
    assert loop["identified"] and loop["note"] == ""
    assert len(loop["joints"]) == 3
    for joint in loop["joints"]:  # the default rig: one 48 ms period, a 40 ms servo
        assert abs(joint["delay_ms"] - 48.0) < 5.0
        assert joint["tau_ms"] == pytest.approx(40.0, rel=0.15)
        assert joint["max_speed_rad_s"] == pytest.approx(2.0, rel=0.15)
        assert joint["delay_sigma_ms"] >= 0
    assert abs(loop["camera_latency_ms"]) < 5.0
    assert loop["gain_k"] > 0 and loop["gain_k_i"] >= 0 and loop["feedforward_lead_ms"] > 0
    # the planner's limits: the speed the joints reached and a margin under the acceleration
    # limit they hit (drives rated 2 rad/s and 30 rad/s²), never above the rating
    assert loop["controller_loop"] == "identified"
    assert 0.8 * 2.0 < loop["planner_max_speed_rad_s"] <= 2.0
    assert 0.8 * 30.0 < loop["planner_max_accel_rad_s2"] < 0.95 * 30.0


def _saved_variant(client: TestClient, data_dir, suffix: str, edit) -> str:
    """A copy of the saved pre-plan, its JSON changed by ``edit``; its file name."""
    saved = status(client)["preplan"]["saved"][0]
    path = data_dir / "preplans" / saved
    doc = json.loads(path.read_text())
    edit(doc)
    other = path.with_name(saved.replace(".json", f"-{suffix}.json").replace("2026", "2027"))
    other.write_text(json.dumps(doc))
    return other.name


def test_an_old_preplan_loads_and_says_the_loop_was_not_identified(
    client: TestClient, data_dir
) -> None:
    def old_file(doc: dict) -> None:  # a file from before loop and noise identification
        del doc["loop"], doc["loop_note"], doc["noise"]

    r = client.post(
        "/api/preplan/load", json={"name": _saved_variant(client, data_dir, "old", old_file)}
    )
    assert r.status_code == 200, r.text
    st = status(client)
    loop = st["preplan"]["loop"]
    assert not loop["identified"] and "without loop identification" in loop["note"]
    assert loop["joints"] == [] and loop["gain_k"] > 0  # the assumed loop's gains
    assert loop["planner_max_accel_rad_s2"] > 0  # and the limits it assumes
    noise = st["preplan"]["noise"]
    assert (
        noise
        == {
            "identified": False,
            "note": noise["note"],
            "frames": None,
            "cameras": [],
        }
        and "without noise identification" in noise["note"]
    )
    # the filter then takes the configured measurement noise, and says why
    tf = st["target_filter"]
    assert tf["noise_source"] == "configured" and len(tf["measurement_noise_px"]) == 4
    assert tf["noise_note"] == "the pre-plan has no identified noise"


def test_a_ring_not_seen_in_one_camera_leaves_the_filter_on_the_configured_noise(
    client: TestClient, data_dir
) -> None:
    def no_ring_in_camera_1(doc: dict) -> None:  # the ring out of view during the holds
        doc["noise"]["ring"][1] = None

    name = _saved_variant(client, data_dir, "ring", no_ring_in_camera_1)
    assert client.post("/api/preplan/load", json={"name": name}).status_code == 200
    st = status(client)
    cams = st["preplan"]["noise"]["cameras"]
    assert st["preplan"]["noise"]["identified"]  # the disc's noise is known in both
    assert cams[0]["ring"] is not None and cams[1]["ring"] is None
    tf = st["target_filter"]
    assert tf["noise_source"] == "configured"
    assert tf["noise_note"] == "the pre-plan saw the ring still in no held frame of camera 1"


def test_status_shows_the_identified_noise_and_the_target_filter(client: TestClient) -> None:
    st = status(client)
    noise = st["preplan"]["noise"]
    assert noise["identified"] and noise["note"] == "" and noise["frames"] >= 3
    assert [c["id"] for c in noise["cameras"]] == [c["id"] for c in st["rig"]["cameras"]]
    for cam in noise["cameras"]:
        for marker in ("disc", "ring"):  # the simulated ring is in view on its stand
            m = cam[marker]
            assert 0 < m["sigma_px"] < 0.5 and m["area_px"] > 10 and m["poses"] >= 3
        assert cam["ring"]["area_px"] > cam["disc"]["area_px"]  # the ring is the larger
    # improved takes the ring's noise as its filter's measurement noise
    tf = st["target_filter"]
    ring = [cam["ring"]["sigma_px"] for cam in noise["cameras"]]
    assert tf["noise_source"] == "identified" and tf["noise_note"] == ""
    assert tf["measurement_noise_px"] == pytest.approx(np.repeat(ring, 2).tolist())
    assert tf["model"] == "ca" and tf["adapt"] and tf["process_noise_unit"] == "px²/s⁶"
    assert tf["process_noise_configured"] == improved_config().target_filter.process_noise
    assert not tf["tracking"]
    # its process noise is the filter's own, now (it runs on the ring, tracking or not)
    assert client.post("/api/target", json={"marker": "ring"}).status_code == 200
    assert client.post("/api/tracking/start").status_code == 200
    time.sleep(2.0)
    tf = status(client)["target_filter"]
    assert tf["tracking"] and tf["process_noise"] > 0
    # the consistency test moves it within its bounds about the configured one
    lo, hi = NIS_RANGE
    configured = tf["process_noise_configured"]
    assert lo * configured <= tf["process_noise"] <= hi * configured
    assert client.post("/api/tracking/stop").status_code == 200
    wait_for(lambda: status(client)["state"] == "idle", 20.0)
    # the paper's method does not take the identified noise; kinematic has no filter
    cfg = client.get("/api/config").json()
    assert client.put("/api/config", json={**cfg, "controller": "paper"}).status_code == 200
    tf = status(client)["target_filter"]
    assert tf["noise_source"] == "configured" and "paper's method" in tf["noise_note"]
    assert client.put("/api/config", json={**cfg, "controller": "kinematic"}).status_code == 200
    st = status(client)
    assert st["target_filter"] is None and st["preplan"]["noise"]["identified"]


def test_a_preplan_with_a_damaged_noise_model_is_refused_with_the_reason(
    client: TestClient, data_dir
) -> None:
    before = status(client)["preplan"]["name"]
    for n, (noise, says) in enumerate(
        (
            ({"disc": [{"sigma_px": 0.1}], "ring": [None], "frames": 6}, "unreadable noise model"),
            ([1, 2], "unreadable noise model"),
            ({"disc": "nonsense", "ring": [], "frames": 6}, "damaged"),  # not objects
        )
    ):

        def damage(doc: dict, noise=noise) -> None:
            doc["noise"] = noise

        name = _saved_variant(client, data_dir, f"bad{n}", damage)
        r = client.post("/api/preplan/load", json={"name": name})
        assert r.status_code == 422 and says in r.json()["detail"], r.text
        assert name in r.json()["detail"]
    assert status(client)["preplan"]["name"] == before  # the loaded one stays


def test_two_clicks_set_a_target_through_the_epipolar_line(client: TestClient) -> None:
    uv = true_clicks(client, POINT_MM)
    r = client.post("/api/target", json={"camera": 0, "u": uv[0, 0], "v": uv[0, 1]})
    assert r.status_code == 200, r.text
    pending = r.json()["pending"]
    assert r.json()["mode"] == "none" and [e["camera"] for e in pending["epipolar"]] == [1]
    a, b, c = pending["epipolar"][0]["line"]
    # the true image of the point in camera 1 lies on the line (the fitted cameras are
    # only a model of the distorted ones: a few px)
    assert abs(a * uv[1, 0] + b * uv[1, 1] + c) < 5.0
    # the second click, 4 px off the line, is moved onto it
    off = uv[1] + 4.0 * np.array([a, b])
    r = client.post("/api/target", json={"camera": 1, "u": off[0], "v": off[1]})
    assert r.status_code == 200, r.text
    target = r.json()
    assert target["mode"] == "pixels" and target["pending"] is None
    s1 = np.asarray(target["s_star"][1])
    assert abs(a * s1[0] + b * s1[1] + c) < 2e-3  # s* is reported to 0.001 px
    assert np.linalg.norm(np.asarray(target["point_mm"]) - POINT_MM) < 8.0


def test_bad_targets_are_rejected_and_change_nothing(client: TestClient) -> None:
    before = status(client)["target"]
    for body in (
        {"camera": 0, "u": 700.0, "v": 10.0},  # outside the 640×480 image
        {"camera": 5, "u": 10.0, "v": 10.0},  # no such camera
        {"camera": 0, "u": 10.0, "v": 10.0, "extra": 1},  # unknown field
        {"point_mm": [0.0, 0.0, -100.0]},  # above the workspace
        {"point_mm": [0.0, 0.0]},
        {"marker": "disc"},
    ):
        r = client.post("/api/target", json=body)
        assert r.status_code == 422, (body, r.text)
        assert r.json()["detail"]
    r = client.post(
        "/api/target",
        content='{"camera": 0, "u": NaN, "v": 1.0}',
        headers={"content-type": "application/json"},
    )
    assert r.status_code == 422
    assert status(client)["target"] == before


def test_a_click_pair_outside_the_workspace_is_refused(client: TestClient) -> None:
    # two clicks on the same epipolar line but far along it: a point off the workspace
    first = {"camera": 0, "u": 320.0, "v": 240.0}
    line = client.post("/api/target", json=first).json()["pending"]["epipolar"][0]["line"]
    a, b, c = line
    u = 5.0
    v = -(a * u + c) / b
    r = client.post("/api/target", json={"camera": 1, "u": u, "v": v})
    assert r.status_code == 422 and "workspace" in r.json()["detail"]
    assert status(client)["target"]["pending"]["camera"] == 0  # the first click is kept


def _telemetry_until(client: TestClient, predicate, timeout_cycles: int) -> dict:
    with client.websocket_connect("/ws/telemetry") as ws:
        for _ in range(timeout_cycles):
            msg = ws.receive_json()
            if predicate(msg):
                return msg
    raise AssertionError("telemetry never met the condition")


def _max_e(msg: dict) -> float:
    es = [c["e_norm"] for c in msg["cameras"]]
    return math.inf if any(e is None for e in es) else max(es)


def test_track_a_3d_target_then_stop_and_reset(client: TestClient) -> None:
    assert client.post("/api/tracking/start").status_code == 409  # no target yet
    r = client.post("/api/target", json={"point_mm": POINT_MM.tolist()})
    assert r.status_code == 200, r.text
    assert client.post("/api/tracking/start").status_code == 200
    # servo: the camera-space error falls below 1 px (≈ 10 s of real time at most)
    msg = _telemetry_until(client, lambda m: _max_e(m) < 1.0, 220)
    assert msg["state"] in ("holding", "approaching")
    # ground truth: the true end-effector near the point asked for. A 3D target is in the
    # nominal model's frame (the pre-plan samples are nominal FK of the encoders), so it is
    # reached only as well as the model matches the drawn robot (≈ 3 mm open loop)
    print("true 3D error at |e| < 1 px:", msg["err_3d_mm"])
    assert msg["err_3d_mm"]["true"] < 5.0
    assert client.put("/api/config", json={"controller": "paper"}).status_code == 409

    assert client.post("/api/stop").status_code == 200
    msg = _telemetry_until(client, lambda m: m["state"] == "stopped", 60)
    assert msg["stopped"] and msg["q_dot"] == [0.0, 0.0, 0.0]
    r = client.post("/api/tracking/start")
    assert r.status_code == 409 and "Reset" in r.json()["detail"]
    assert client.post("/api/reset").status_code == 200
    msg = _telemetry_until(client, lambda m: m["state"] == "idle", 20)
    assert msg["q_dot"] == [0.0, 0.0, 0.0]  # reset does not move
    assert not status(client)["tracking"]["active"]  # tracking needs a new start


def test_monitor_is_read_only(client: TestClient) -> None:
    monitor = {"X-CSM-Role": "monitor"}
    assert client.get("/api/status", headers=monitor).json()["role"] == "monitor"
    for method, path, body in (
        ("post", "/api/preplan", {}),
        ("post", "/api/target", {"marker": "ring"}),
        ("post", "/api/tracking/start", None),
        ("put", "/api/config", {"controller": "paper"}),
        ("post", "/api/trials", {"protocol": "static"}),
        ("post", "/api/reset", None),
        ("post", "/api/stop", None),
    ):
        r = client.request(method, path, json=body, headers=monitor)
        assert r.status_code == 403, (path, r.text)
    st = status(client)
    assert st["target"]["mode"] == "none" and not st["stopped"]


def test_config_round_trip_and_validation(client: TestClient) -> None:
    cfg = client.get("/api/config").json()
    assert cfg["controller"] == "improved"
    new = {**cfg, "controller": "paper", "gain": 2.3, "kalman": False}
    r = client.put("/api/config", json=new)
    assert r.status_code == 200 and r.json() == new
    assert client.get("/api/config").json() == new
    assert status(client)["config"] == new
    for bad in ({**new, "gain": 0}, {**new, "gain": 1e9}, {**new, "controller": "pid"}):
        assert client.put("/api/config", json=bad).status_code == 422
    assert client.get("/api/config").json() == new


def test_the_improved_switches_reach_the_controller(client: TestClient) -> None:
    """The ablation switches from the console: the nominal loop instead of the identified
    one, no planner, no prediction, no integral — the status's gains say which loop."""
    identified = status(client)["preplan"]["loop"]
    cfg = client.get("/api/config").json()
    off = {**cfg, "identify": False, "predict": False, "integral": False, "planner": False}
    assert client.put("/api/config", json=off).json() == off
    ctrl = client.app.state.runtime.controller  # type: ignore[attr-defined]
    assert ctrl.blend.planner is None and not ctrl.loop.identified
    assert not ctrl.config.predict and ctrl.k_i == 0.0
    loop = status(client)["preplan"]["loop"]
    assert loop["identified"]  # the pre-plan still holds it; the controller assumes the nominal
    assert loop["controller_loop"] == "nominal" and loop["gain_k_i"] == 0.0
    assert loop["gain_k"] != identified["gain_k"]
    assert loop["planner_max_speed_rad_s"] is None is loop["planner_max_accel_rad_s2"]
    assert client.put("/api/config", json=cfg).json() == cfg
    assert client.app.state.runtime.controller.blend.planner is not None  # type: ignore[attr-defined]


def test_preplan_runs_with_progress_and_can_be_cancelled(client: TestClient) -> None:
    r = client.post("/api/preplan", json={"spacing_xy_mm": 125, "spacing_z_mm": 75})
    assert r.status_code == 202 and r.json()["data"]["poses"] == 36
    msg = _telemetry_until(client, lambda m: m["preplan"]["index"] >= 2, 200)
    assert msg["state"] == "preplan" and 0 < msg["preplan"]["progress"] < 1
    assert client.post("/api/preplan", json={}).status_code == 409  # already running
    assert client.post("/api/preplan/cancel").status_code == 200
    wait_for(lambda: status(client)["state"] == "idle", 5.0)
    assert status(client)["preplan"]["loaded"]  # the previous samples stay loaded
    assert client.post("/api/preplan", json={"spacing_xy_mm": 1}).status_code == 422


def test_a_finished_preplan_is_fitted_while_the_loop_keeps_cycling(client: TestClient) -> None:
    """The samples' fit (view parameters and the loop identification, ~0.5 s of CPU)
    runs in a worker process, not in the loop's cycle: the cycles go on meanwhile (the
    drives' bus watchdog and the stale-frame rule need them), the status says so, and
    the fitted samples are taken on and saved after."""
    runtime = client.app.state.runtime
    before = status(client)["preplan"]["name"]
    r = client.post("/api/preplan", json={"spacing_xy_mm": 250, "spacing_z_mm": 112.5})
    assert r.status_code == 202, r.text
    fitting: set[int] = set()  # the cycles that showed the fit under way
    deadline = time.monotonic() + 90.0
    while time.monotonic() < deadline:
        snap = runtime._snapshot
        if snap is not None and "fitting" in snap.message:
            assert snap.state == "preplan"
            fitting.add(snap.seq)
        if runtime.preplan.name != before:
            break
        time.sleep(0.005)
    st = status(client)
    assert st["preplan"]["name"] != before, st
    assert st["preplan"]["loaded"] and st["fault"] is None
    assert st["preplan"]["loop"]["identified"]
    assert len(fitting) >= 5, fitting  # the loop cycled all through the fit
    assert st["preplan"]["name"] in st["preplan"]["saved"]
    # fitted to what the safety filter sent (it ramps the steps at the rig's 30 rad/s²),
    # the default drive's loop: one period of delay, τ 40 ms, 30 rad/s² not reached
    for joint in st["preplan"]["loop"]["joints"]:
        assert abs(joint["delay_ms"] - 48.0) < 5.0, joint
        assert joint["tau_ms"] == pytest.approx(40.0, rel=0.15), joint
        assert not joint["accel_limited"] and joint["max_accel_rad_s2"] >= 0.9 * 30.0, joint


def test_a_preplan_whose_samples_cannot_be_fitted_faults_and_keeps_the_old_ones(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The worker's fit fails (here: no pose was sampled): the console faults with the
    reason, saves nothing, and the samples loaded before stay loaded."""
    from csm_console.controller.control.preplan import PreplanLog, PreplanRunner

    def empty_log(self: PreplanRunner) -> PreplanLog:
        return PreplanLog(self.geom, self.period_s, np.zeros((0, 3)), np.zeros((2, 0, 2)), None)

    monkeypatch.setattr(PreplanRunner, "log", empty_log)
    before = status(client)["preplan"]
    r = client.post("/api/preplan", json={"spacing_xy_mm": 250, "spacing_z_mm": 112.5})
    assert r.status_code == 202, r.text
    st = wait_for(lambda: (s := status(client))["fault"] is not None and s, 90.0)
    assert st["fault"] == "pre-plan failed: the pre-plan recorded no samples", st
    assert st["preplan"]["name"] == before["name"] and st["preplan"]["loaded"]
    assert st["preplan"]["saved"] == before["saved"]
    assert not st["preplan"]["running"]


def test_load_a_saved_preplan(client: TestClient) -> None:
    saved = status(client)["preplan"]["saved"]
    r = client.post("/api/preplan/load", json={"name": saved[0]})
    assert r.status_code == 200 and r.json()["data"]["name"] == saved[0]
    r = client.post("/api/preplan/load", json={"name": "../etc/passwd"})
    assert r.status_code == 422  # not a file name (the schema's pattern)
    r = client.post("/api/preplan/load", json={"name": "missing.json"})
    assert r.status_code == 422 and "no saved pre-plan" in r.json()["detail"]
    samples = client.get("/api/preplan/samples").json()
    assert len(samples["X_mm"]) > 300 and len(samples["uv"]) == 2


def test_static_trial_is_recorded_and_exported(client: TestClient) -> None:
    r = client.post("/api/trials", json={"protocol": "static", "target_mm": [10, -20, -390]})
    assert r.status_code == 202, r.text
    trial_id = r.json()["id"]
    assert client.delete(f"/api/trials/{trial_id}").status_code == 409  # still running
    assert client.post("/api/trials", json={"protocol": "static"}).status_code == 409
    trial = wait_for(
        lambda: (t := client.get(f"/api/trials/{trial_id}").json())["status"] != "running" and t,
        25.0,
        0.5,
    )
    assert trial["status"] == "complete", trial
    assert trial["metrics"]["final_mm"] < 2.0
    assert trial["n_samples"] > 50 and len(trial["series"]["t"]) == trial["n_samples"]
    assert trial["config"]["controller"] == "improved"
    # the sent command's smoothness, and the cycles the safety filter clipped
    m = trial["metrics"]
    assert 0 <= m["dq_mean_rad_s"] <= m["dq_p99_rad_s"] <= m["dq_max_rad_s"]
    assert m["dq_max_rad_s"] <= 30.0 * 0.048 + 1e-9  # the filter's per-cycle limit
    assert m["qddot_rms_rad_s2"] >= 0 and m["sent_over_limit_cycles"] == 0
    assert 0 <= m["filter_clipped_cycles"] and 0 <= m["filter_clipped_share"] <= 1
    assert "clipped_cycles" not in m  # the bench's name, a different count
    listed = client.get("/api/trials").json()
    assert listed[0]["id"] == trial_id and listed[0]["metrics"] == m
    csv = client.get(f"/api/trials/{trial_id}.csv")
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    lines = csv.text.strip().splitlines()
    header = lines[0].split(",")
    assert header[:5] == ["k", "t_s", "captured_at_unix_s", "captured_at_iso", "state"]
    assert "err_true_mm" in header and "qdot0_rad_s" in header
    assert len(lines) == trial["n_samples"] + 1
    first = dict(zip(header, lines[1].split(","), strict=True))
    assert abs(float(first["captured_at_unix_s"]) - time.time()) < 120  # the wall clock
    meta = client.get(f"/api/trials/{trial_id}.json").json()
    assert meta["controller"] == "improved" and meta["protocol"] == "static"
    assert meta["seed"] == trial["params"]["seed"] and meta["rig"]["kind"] == "sim"
    assert meta["rig_id"] == trial["rig_id"] and meta["config"] == trial["config"]
    assert meta["rig"]["max_joint_accel_rad_s2"] == 30.0  # the smoothness's threshold
    assert [c["name"] for c in meta["columns"]] == header
    table = client.get("/api/trials.csv")
    assert table.status_code == 200 and table.headers["content-type"].startswith("text/csv")
    rows = table.text.strip().splitlines()
    assert len(rows) == 2 and "config_gain" in rows[0] and "metric_final_mm" in rows[0]
    assert "metric_dq_p99_rad_s" in rows[0] and "metric_filter_clipped_cycles" in rows[0]
    parquet = client.get("/api/trials.parquet")
    assert parquet.status_code == 200 and parquet.content[:4] == b"PAR1"
    assert pq.read_table(io.BytesIO(parquet.content)).column("id").to_pylist() == [trial_id]
    assert client.delete(f"/api/trials/{trial_id}").status_code == 200
    assert client.get(f"/api/trials/{trial_id}").status_code == 404
    assert client.get(f"/api/trials/{trial_id}.csv").status_code == 404


@pytest.mark.parametrize(
    "body",
    [
        {"protocol": "conveyor"},  # no speed
        {"protocol": "conveyor", "speed_mm_s": 500},
        {"protocol": "freehand", "path": "triangle"},
        {"protocol": "freehand"},
        {"protocol": "static", "target_mm": [0, 0, 0]},
        {"protocol": "current"},  # no target set
        {"protocol": "warp"},
    ],
)
def test_bad_trial_requests(client: TestClient, body: dict) -> None:
    r = client.post("/api/trials", json=body)
    assert r.status_code in (409, 422), r.text
    assert r.json()["detail"]
    assert client.get("/api/trials").json() == []


def test_the_streams_show_the_intercept_plan_of_the_approach(client: TestClient) -> None:
    """While the planner shapes the approach, the camera stream marks the plan's meeting
    point and the telemetry says when it meets the target."""
    assert client.post("/api/target", json={"point_mm": [20.0, 30.0, -380.0]}).status_code == 200
    s_star = client.get("/api/status").json()["target"]["s_star"][0]
    with (
        client.websocket_connect("/ws/camera/0") as cam,
        client.websocket_connect("/ws/telemetry") as tel,
    ):
        r = client.post("/api/trials", json={"protocol": "current", "duration_s": 1.0})
        assert r.status_code == 202, r.text
        for _ in range(60):
            data = cam.receive_bytes()
            (n,) = struct.unpack(">I", data[:4])
            meta = json.loads(data[4 : 4 + n])
            if meta["plan_uv"] is not None:
                break
        else:
            raise AssertionError("no camera frame of the approach carried the plan")
        assert np.linalg.norm(np.subtract(meta["plan_uv"], s_star)) < 15.0  # at the target
        for _ in range(60):
            msg = json.loads(tel.receive_text())
            if msg["plan"] is not None:
                break
        else:
            raise AssertionError("no telemetry of the approach carried the plan")
        plan = msg["plan"]
        # the step of the sent command, under the safety filter's per-cycle limit
        assert msg["dq_clip_rad_s"] == pytest.approx(30.0 * 0.048)
        assert 0.0 <= msg["dq_rad_s"] <= msg["dq_clip_rad_s"] + 1e-6
        assert isinstance(msg["accel_limited"], bool)
        assert plan["eta_s"] > 0.0 and abs(plan["eta_s"] - (plan["t_meet"] - msg["t"])) < 2e-3
        assert 0.0 < plan["weight"] <= 1.0
        assert msg["cameras"][0]["plan_uv"] is not None
    wait_for(lambda: client.get("/api/status").json()["trial"] is None, 20.0)


def test_camera_stream_sends_jpeg_with_detections(client: TestClient) -> None:
    with client.websocket_connect("/ws/camera/1") as ws:
        seqs = []
        for _ in range(3):
            data = ws.receive_bytes()
            (n,) = struct.unpack(">I", data[:4])
            meta = json.loads(data[4 : 4 + n])
            image = cv2.imdecode(np.frombuffer(data[4 + n :], np.uint8), cv2.IMREAD_GRAYSCALE)
            assert image.shape == (meta["height"], meta["width"]) == (480, 640)
            assert meta["camera"] == 1 and meta["disc"]["status"] == "found"
            assert meta["plan_uv"] is None  # idle: no intercept plan
            seqs.append(meta["seq"])
        assert seqs == sorted(set(seqs))
    with pytest.raises(Exception), client.websocket_connect("/ws/camera/7") as ws:  # noqa: B017
        ws.receive_bytes()


def test_docs_work_offline(client: TestClient) -> None:
    html = client.get("/docs").text
    assert "/vendor/swagger-ui-bundle.js" in html and "cdn" not in html.lower()
    assert client.get("/vendor/swagger-ui-bundle.js").status_code == 200
    schema = client.get("/openapi.json").json()
    assert "/api/target" in schema["paths"] and "/api/trials/{trial_id}.csv" in schema["paths"]
    # the operator token is declared: /docs has "Authorize", generated clients know it
    schemes = schema["components"]["securitySchemes"]
    assert schemes["operatorToken"] == {
        "type": "apiKey",
        "in": "header",
        "name": "X-CSM-Token",
        "description": schemes["operatorToken"]["description"],
    }
    assert schemes["operatorBearer"]["type"] == "http"
    assert schemes["operatorBearer"]["scheme"] == "bearer"
    security = schema["paths"]["/api/target"]["post"]["security"]
    assert {"operatorToken": []} in security and {"operatorBearer": []} in security
    assert "security" in schema["paths"]["/api/stop"]["post"]
    assert client.get("/api/paper-results").json()


def test_the_3d_view_only_proposes_a_target(client: TestClient) -> None:
    runtime = client.app.state.runtime
    proposed = runtime.call(lambda: runtime.targets.propose(POINT_MM))
    st = status(client)
    assert st["target"]["mode"] == "none"  # nothing applied
    assert st["target"]["proposed_mm"] == pytest.approx(POINT_MM.tolist())
    with pytest.raises(ValueError, match="workspace"):
        runtime.call(lambda: runtime.targets.propose(np.array([0.0, 0.0, -100.0])))
    r = client.post("/api/target", json={"point_mm": proposed.tolist()})  # the operator applies
    assert r.status_code == 200 and r.json()["mode"] == "pixels"
