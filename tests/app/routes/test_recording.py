"""MCAP recordings: a trial read back with the mcap reader (channels, one message per
cycle on each, frames that decode), free tracking, and the size cap."""

from __future__ import annotations

import io
import json
from collections import Counter, defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from mcap.reader import make_reader

from tests.app.conftest import wait_for

POINT_MM = [20.0, 30.0, -380.0]


def _run_trial(client: TestClient, duration_s: float = 1.0) -> int:
    assert client.post("/api/target", json={"point_mm": POINT_MM}).status_code == 200
    r = client.post("/api/trials", json={"protocol": "current", "duration_s": duration_s})
    assert r.status_code == 202, r.text
    trial_id: int = r.json()["id"]
    wait_for(lambda: client.get("/api/status").json()["trial"] is None, 20.0)
    return trial_id


def record_trial(client: TestClient, duration_s: float = 1.0) -> bytes:
    """Run a trial on the current target; its MCAP recording."""
    trial_id = _run_trial(client, duration_s)
    r = wait_for(
        lambda: (r := client.get(f"/api/trials/{trial_id}.mcap")).status_code == 200 and r, 10
    )
    return bytes(r.content)


def test_a_trial_is_recorded_and_reads_back(client: TestClient) -> None:
    trial_id = _run_trial(client)
    r = wait_for(
        lambda: (r := client.get(f"/api/trials/{trial_id}.mcap")).status_code == 200 and r, 10
    )
    assert r.headers["content-type"] == "application/x-mcap"
    trial = client.get(f"/api/trials/{trial_id}").json()
    assert trial["recording"] is True
    cameras = client.get("/api/status").json()["rig"]["cameras"]
    ids = [c["id"] for c in cameras]

    reader = make_reader(io.BytesIO(r.content))
    summary = reader.get_summary()
    assert summary is not None
    topics = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    expected = {
        **{f"/camera/{cid}/image": "foxglove.CompressedImage" for cid in ids},
        **{f"/camera/{cid}/annotations": "foxglove.ImageAnnotations" for cid in ids},
        "/tf": "foxglove.FrameTransform",
        "/robot/joint_state": "csm.JointState",
        "/robot/joint_command": "csm.JointCommand",
        "/csm/image": "csm.ImageError",
        "/csm/error_3d": "csm.Error3D",
        "/console/telemetry": "csm.Telemetry",
    }
    assert topics == expected

    counts: Counter[str] = Counter()
    seqs: dict[str, list[int]] = {}
    frames = 0
    for _schema, channel, message in reader.iter_messages():
        counts[channel.topic] += 1
        seqs.setdefault(channel.topic, []).append(message.sequence)
        if channel.topic.startswith("/camera/") and channel.topic.endswith("/image"):
            img = CompressedImage.FromString(message.data)
            assert img.format == "jpeg" and img.frame_id in ids
            decoded = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_UNCHANGED)
            assert decoded is not None
            assert decoded.shape[:2] == (cameras[0]["height"], cameras[0]["width"])
            frames += 1
        elif channel.topic.endswith("/annotations"):
            ImageAnnotations.FromString(message.data)
        elif channel.topic == "/tf":
            tf = FrameTransform.FromString(message.data)
            assert (tf.parent_frame_id, tf.child_frame_id) == ("base", "end_effector")
        else:
            json.loads(message.data)
    # one message per cycle on every channel: as many as the trial's stored cycles
    n = trial["n_samples"]
    assert n >= 10
    assert set(counts) == set(expected)
    assert set(counts.values()) == {n}, counts
    assert frames == n * len(ids)
    # the same cycles on every channel, consecutive
    first = seqs["/tf"]
    assert first == list(range(first[0], first[0] + n))
    assert all(s == first for s in seqs.values())

    meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert set(meta) == {"controller", "rig", "recording", "geometry"}
    assert meta["recording"]["trial_id"] == str(trial_id)
    assert meta["controller"]["controller"] == trial["config"]["controller"]
    assert meta["rig"]["id"] == trial["rig_id"]

    rec = client.get("/api/recording").json()
    assert rec["dropped"] == 0 and rec["mb_per_min"] > 0
    # the publisher's JPEGs were reused (a skipped frame is encoded once, here)
    assert rec["encoded_here"] <= 0.1 * frames


def test_free_tracking_is_recorded_on_request(client: TestClient, data_dir: Path) -> None:
    folder = data_dir / "recordings"
    assert client.post("/api/recording", json={"on": True}).json()["free"] is True
    wait_for(lambda: client.get("/api/recording").json()["written_cycles"] >= 5, 10)
    client.post("/api/recording", json={"on": False})
    files = wait_for(
        lambda: (
            (f := list(folder.glob("free-*.mcap")))
            and client.get("/api/recording").json()["recording"] is None
            and f
        ),
        10,
    )
    reader = make_reader(files[0].open("rb"))
    counts = Counter(ch.topic for _s, ch, _m in reader.iter_messages())
    assert len(set(counts.values())) == 1 and counts["/tf"] >= 5


def test_the_oldest_recordings_go_beyond_the_cap(data_dir: Path, caplog) -> None:
    from csm_console.app.main import create_app
    from tests.app.conftest import console_settings, operator_client

    app = create_app(console_settings(data_dir, recordings_max_mb=0.001))
    with operator_client(app) as c:
        first = _run_trial(c, 0.5)
        # the newest recording stays, even alone over the cap
        wait_for(lambda: c.get(f"/api/trials/{first}.mcap").status_code == 200, 10)
        second = _run_trial(c, 0.5)
        wait_for(lambda: c.get("/api/recording").json()["deleted"] >= 1, 10)
        assert c.get(f"/api/trials/{first}.mcap").status_code == 404
        assert c.get(f"/api/trials/{second}.mcap").status_code == 200
    assert "deleted the oldest" in caplog.text


def test_the_approach_records_its_intercept_plan(client: TestClient) -> None:
    """The approach from rest is shaped by the intercept planner: each cycle it does so,
    the telemetry carries its plan (a still target: met where it stands, ever sooner) and
    every camera's view of the meeting point, which that cycle's annotations draw too."""
    reader = make_reader(io.BytesIO(record_trial(client, duration_s=2.0)))
    plans: dict[int, dict | None] = {}
    plan_uv: dict[int, list] = {}
    pixels: list = []
    marks: defaultdict[int, list] = defaultdict(list)
    for _schema, channel, message in reader.iter_messages():
        if channel.topic == "/console/telemetry":
            tel = json.loads(message.data)
            plans[message.sequence] = tel["plan"]
            plan_uv[message.sequence] = [c["plan_uv"] for c in tel["cameras"]]
            if tel["plan"] is not None:
                pixels.append([(c["plan_uv"], c["s_star"]) for c in tel["cameras"]])
        elif channel.topic.endswith("/annotations"):  # the plan's point: violet, 8 px
            points = ImageAnnotations.FromString(message.data).points
            violet = [p for p in points if p.thickness == 8.0 and p.outline_color.r == 0.75]
            marks[message.sequence].append([(q.x, q.y) for p in violet for q in p.points])
    planned = [p for p in plans.values() if p is not None]
    assert 3 <= len(planned) < len(plans), (len(planned), len(plans))
    for plan in planned:
        assert 0.0 < plan["weight"] <= 1.0 and not plan["landing"]  # no landing on a still target
        assert plan["t_meet"] > plan["t_act"] and plan["eta_s"] > 0.0
        # (the first plans' meeting point is the one-step linear reading of the error, a
        # few mm off while the platform is still far: 7 mm, 9 px at the first)
        assert np.linalg.norm(np.subtract(plan["meeting_mm"], POINT_MM)) < 15.0
    assert planned[-1]["eta_s"] < planned[0]["eta_s"]
    final = planned[-1]["meeting_mm"]  # and exact once close
    assert np.linalg.norm(np.subtract(final, POINT_MM)) < 1.0
    for cams in pixels:  # the meeting point seen where the target is, in every camera
        for uv, s_star in cams:
            assert uv is not None and np.linalg.norm(np.subtract(uv, s_star)) < 15.0
    # each planned cycle's annotations mark the meeting point in every camera, the others none
    for seq, plan in plans.items():
        want = [[] if p is None else [pytest.approx(tuple(p), abs=1e-3)] for p in plan_uv[seq]]
        assert plan is None or all(want), seq
        assert marks[seq] == want, seq
