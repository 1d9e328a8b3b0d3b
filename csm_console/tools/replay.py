"""``csm-console replay FILE.mcap``: the console, read-only, played back from a recording.

The app serves the same page and the same streams as the live console (``/ws/telemetry``
and ``/ws/camera/{i}``, from the recording's ``/console/telemetry`` and camera
channels), driven by a :class:`Player` instead of the control loop: a time cursor that
plays at a chosen speed, pauses and seeks (``GET``/``POST /api/replay``). No rig is
opened, and every other state-changing route answers 403: nothing can move a robot.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from fastapi import FastAPI, HTTPException, Query, Request, status
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from mcap.records import Channel, Message, Metadata

from csm_console.app.access import ControlLease
from csm_console.app.control_schemas import controller_infos
from csm_console.app.edge import protect
from csm_console.app.mcap_files import read_records
from csm_console.app.recording_file import TELEMETRY_TOPIC
from csm_console.app.replay_servers import exit_when_unwatched, exit_with_parent
from csm_console.app.routes import ws
from csm_console.app.scene import SceneView
from csm_console.app.schemas import ReplayControl
from csm_console.app.settings import Settings
from csm_console.app.snapshot import CameraView, PreplanProgress, Snapshot
from csm_console.app.streams import Streams, camera_message
from csm_console.app.viser_guard import viser_host_check
from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.cycle import CyclePlan
from csm_console.controller.math.kinematics import DeltaGeometry
from csm_console.controller.math.validation import InputError

__all__ = ["Player", "Recording", "create_replay_app"]

log = logging.getLogger(__name__)
SPEEDS = (0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
MIN_SPEED, MAX_SPEED = 1 / 16, 16.0  # × real time (the request model's bounds)
READ_ONLY = "replay mode: the console is read-only (no rig is open; nothing can move a robot)"


@dataclass(frozen=True)
class Recording:
    """A recording's cycles, in order.

    Attributes:
        t: each cycle's capture time, s (Unix time).
        telemetry: each cycle's ``/ws/telemetry`` message, parsed.
        jpegs: each cycle's JPEG per camera.
        camera_ids: the cameras, in the channels' order.
        metadata: the MCAP metadata records, name → {key: text}.
    """

    path: Path
    t: list[float]
    telemetry: list[dict[str, Any]]
    jpegs: list[list[bytes]]
    camera_ids: tuple[str, ...]
    metadata: dict[str, dict[str, str]]
    truncated: str | None = None  # why the file's reading stopped before its end

    @classmethod
    def load(cls, path: Path) -> Recording:
        """Read a recording written by :mod:`csm_console.app.recorder`, front to back: a file a
        crash cut short (no summary) plays up to its last complete chunk
        (:func:`csm_console.app.mcap_files.read_records`).

        Raises:
            ValueError: the file is not MCAP, or holds no complete console cycle.
        """
        metadata: dict[str, dict[str, str]] = {}
        topics: dict[int, str] = {}  # channel id → topic
        by_seq: dict[int, dict[str, Any]] = {}
        found: list[str] = []  # the cameras, in the order their channels came
        with path.open("rb") as fh:
            stream = read_records(fh)
            for rec in stream.records():
                if isinstance(rec, Metadata):
                    metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    _add_message(by_seq, found, topics.get(rec.channel_id, ""), rec)
        if not stream.complete and not stream.messages:
            raise ValueError(f"{path} is not a readable MCAP file ({stream.error})")
        cameras: list[str] = json.loads(metadata.get("recording", {}).get("camera_ids", "[]"))
        cameras += [cid for cid in found if cid not in cameras]
        cycles = [c for _, c in sorted(by_seq.items()) if "telemetry" in c]
        cycles = [c for c in cycles if all(cid in c for cid in cameras)]
        if not cycles:
            raise ValueError(f"{path} holds no console cycles ({TELEMETRY_TOPIC} and images)")
        return cls(
            path=path,
            t=[c["t"] for c in cycles],
            telemetry=[c["telemetry"] for c in cycles],
            jpegs=[[c[cid] for cid in cameras] for c in cycles],
            camera_ids=tuple(cameras),
            metadata=metadata,
            truncated=None if stream.complete else stream.error,
        )

    @property
    def duration_s(self) -> float:
        return self.t[-1] - self.t[0]

    def image_size(self) -> tuple[int, int]:
        """(width, height), px."""
        size = json.loads(self.metadata.get("recording", {}).get("image_size_px", "null"))
        if size:
            return int(size[0]), int(size[1])
        img = cv2.imdecode(np.frombuffer(self.jpegs[0][0], np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError(f"{self.path}: the first frame does not decode")
        return int(img.shape[1]), int(img.shape[0])

    def camera_payload(self, i: int, camera: int) -> bytes:
        """Cycle ``i``'s ``/ws/camera/{camera}`` message (the live console's format)."""
        tel = self.telemetry[i]
        view = tel["cameras"][camera] if camera < len(tel.get("cameras", [])) else {}
        w, h = self.image_size()
        return camera_message(
            camera=camera,
            seq=tel.get("seq"),
            t=tel.get("t"),
            captured_at=self.t[i],
            width=w,
            height=h,
            disc=view.get("disc"),
            ring=view.get("ring"),
            s=view.get("s"),
            s_star=view.get("s_star"),
            jpeg=self.jpegs[i][camera],
            plan_uv=view.get("plan_uv"),  # (absent from recordings made before it)
        )


def _add_message(
    by_seq: dict[int, dict[str, Any]], cameras: list[str], topic: str, message: Message
) -> None:
    """File one message under its cycle (its ``sequence``): telemetry or a camera's JPEG."""
    if topic == TELEMETRY_TOPIC:
        cycle = by_seq.setdefault(message.sequence, {"t": message.log_time / 1e9})
        cycle["telemetry"] = json.loads(message.data)
    elif topic.startswith("/camera/") and topic.endswith("/image"):
        cid = topic[len("/camera/") : -len("/image")]
        if cid not in cameras:
            cameras.append(cid)
        cycle = by_seq.setdefault(message.sequence, {"t": message.log_time / 1e9})
        cycle[cid] = CompressedImage.FromString(message.data).data


class Player(Streams):
    """Plays a recording into the streams the console's page reads (the live app's
    publisher interface: ``telemetry``, ``cameras``, ``stats``)."""

    def __init__(self, recording: Recording) -> None:
        super().__init__(len(recording.camera_ids))
        self.recording = recording
        self.index = 0
        self.playing = False
        self.speed = 1.0
        self._lock = threading.Lock()
        self._dirty = True  # publish the cursor's cycle (a control changed)
        self._wake = threading.Event()
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, name="replay", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._closing.set()
        self._wake.set()
        self._thread.join(timeout=5.0)

    @property
    def count(self) -> int:
        return len(self.recording.t)

    def state(self) -> dict[str, Any]:
        rec = self.recording
        return {
            "file": rec.path.name,
            "index": self.index,
            "count": self.count,
            "t_s": round(rec.t[self.index] - rec.t[0], 4),
            "duration_s": round(rec.duration_s, 4),
            "playing": self.playing,
            "speed": self.speed,
            "speeds": list(SPEEDS),
            # a file a crash cut short plays up to where it was cut: why it stops there
            "truncated": rec.truncated,
        }

    def control(
        self, index: int | None = None, playing: bool | None = None, speed: float | None = None
    ) -> None:
        """Seek to cycle ``index`` (clamped to the recording), play or pause, set the
        speed (× real time, finite, within ``SPEEDS``' range).

        Raises:
            InputError: a speed that is not finite or out of range.
        """
        if speed is not None and not (
            isinstance(speed, int | float)
            and math.isfinite(speed)
            and MIN_SPEED <= speed <= MAX_SPEED
        ):
            raise InputError(f"speed must be a finite {MIN_SPEED:g}…{MAX_SPEED:g}; got {speed!r}")
        if index is not None:
            index = int(index)
        with self._lock:
            if index is not None:
                self.index = max(0, min(self.count - 1, index))
            if speed is not None:
                self.speed = speed
            if playing is not None:
                if playing and self.index >= self.count - 1:
                    self.index = 0  # play again from the start
                self.playing = playing
            self._dirty = True
        self._wake.set()

    def history(self, start: int, end: int) -> list[dict[str, Any]]:
        """The telemetry of cycles ``start`` to ``end`` (inclusive), with replay times."""
        start, end = max(0, start), min(self.count - 1, end)
        return [self.recording.telemetry[i] for i in range(start, end + 1)]

    def _publish(self, i: int) -> None:
        rec = self.recording
        tel = {**rec.telemetry[i], "replay": self.state()}
        self.telemetry.publish((rec.t[i], json.dumps(tel)))
        for c, slot in enumerate(self.cameras):
            slot.publish((rec.t[i], rec.camera_payload(i, c)))

    def _run(self) -> None:
        rec = self.recording
        shown = -1
        origin: tuple[float, float] | None = None  # (monotonic, recording time) at play
        while not self._closing.is_set():
            with self._lock:
                dirty, self._dirty = self._dirty, False
                if dirty:
                    origin = None  # a seek, a speed: play on from here
                if self.playing:
                    now = time.monotonic()
                    if origin is None:
                        origin = (now, rec.t[self.index])
                    t = origin[1] + (now - origin[0]) * self.speed
                    while self.index + 1 < self.count and rec.t[self.index + 1] <= t:
                        self.index += 1
                    if self.index >= self.count - 1:
                        self.playing = False
                i, playing = self.index, self.playing
            if i != shown or dirty:
                self._publish(i)
                shown = i
            self._wake.wait(0.005 if playing else 1.0)
            self._wake.clear()


def _geometry(rec: Recording) -> DeltaGeometry:
    """The nominal geometry recorded with the file (the defaults if it has none)."""
    fields = {k: json.loads(v) for k, v in rec.metadata.get("geometry", {}).items()}
    for k, v in fields.items():
        if isinstance(v, list):
            fields[k] = tuple(v)
    return DeltaGeometry(**fields)


def _vec(x: object) -> FloatArray | None:
    return None if x is None else np.asarray(x, dtype=np.float64)


def snapshot_of(rec: Recording, i: int) -> Snapshot:
    """Cycle ``i`` as a snapshot for the 3D view (detections are not rebuilt)."""
    tel = rec.telemetry[i]
    views = []
    for c, cam in enumerate(tel.get("cameras", [])):
        frame = cv2.imdecode(np.frombuffer(rec.jpegs[i][c], np.uint8), cv2.IMREAD_UNCHANGED)
        if frame is None:
            raise ValueError(f"cycle {i}: camera {c}'s frame does not decode")
        views.append(
            CameraView(
                frame=np.asarray(frame, dtype=np.uint8),
                frame_t=float(tel.get("t", 0.0)),
                detections=None,
                s=_vec(cam.get("s")),
                s_star=_vec(cam.get("s_star")),
                e=_vec(cam.get("e")),
                fresh=bool(cam.get("fresh", True)),
                plan_uv=_vec(cam.get("plan_uv")),
            )
        )
    err = tel.get("err_3d_mm") or {}
    nan3 = [math.nan] * 3
    return Snapshot(
        seq=int(tel.get("seq", i)),
        t=float(tel.get("t", 0.0)),
        captured_at=rec.t[i],
        state=str(tel.get("state", "")),
        message=str(tel.get("message", "")),
        theta=np.asarray(tel.get("theta") or nan3, dtype=np.float64),
        q_dot=np.asarray(tel.get("q_dot") or nan3, dtype=np.float64),
        p_mm=np.asarray(tel.get("p_mm") or nan3, dtype=np.float64),
        cameras=tuple(views),
        target_mm=_vec(tel.get("target_mm")),
        err_true_mm=err.get("true"),
        err_vms_mm=err.get("vms"),
        cycle_ms=float(tel.get("cycle_ms", 0.0)),
        preplan=PreplanProgress(),
        trial=None,
        stopped=bool(tel.get("stopped")),
        fault=tel.get("fault"),
        plan=_plan(tel.get("plan")),
    )


def _plan(doc: object) -> CyclePlan | None:
    """A recorded cycle's intercept plan (:func:`csm_console.app.snapshot.plan_json`), or None."""
    if not isinstance(doc, dict) or doc.get("meeting_mm") is None:
        return None
    return CyclePlan(
        t_act=float(doc["t_act"]),
        t_meet=float(doc["t_meet"]),
        meeting_mm=np.asarray(doc["meeting_mm"], dtype=np.float64),
        landing=bool(doc["landing"]),
        weight=float(doc["weight"]),
    )


def _drive_scene(player: Player, scene: SceneView, closing: threading.Event) -> None:
    """Draw the cursor's cycle in the viser view whenever it moves (≤ 20 Hz)."""
    shown = -1
    while not closing.is_set():
        i = player.index
        if i != shown:
            try:
                scene.draw(snapshot_of(player.recording, i))
            except Exception:
                log.exception("replay: drawing cycle %d in the 3D view failed", i)
            shown = i
        closing.wait(0.05)


def _status(player: Player, settings: Settings, viser_url: str | None) -> dict[str, Any]:
    rec = player.recording
    tel = rec.telemetry[player.index]
    meta_rig = rec.metadata.get("rig", {})
    w, h = rec.image_size()
    period = meta_rig.get("period_s") or rec.metadata.get("recording", {}).get("period_s")
    config = {
        k: json.loads(v) if v[:1] in "0123456789-[{tfn" else v
        for k, v in rec.metadata.get("controller", {}).items()
    }
    return {
        "state": tel.get("state", "idle"),
        "message": tel.get("message", ""),
        "stopped": bool(tel.get("stopped")),
        "stop_reason": tel.get("stop_reason"),
        "fault": tel.get("fault"),
        "rig": {
            "kind": "replay",
            "hardware": None,
            "id": meta_rig.get("id", "recording"),
            "period_s": float(period) if period else None,
            "cameras": [{"id": cid, "width": w, "height": h} for cid in rec.camera_ids],
        },
        "preplan": {
            "loaded": False,
            "running": False,
            "progress": 0.0,
            "index": 0,
            "total": 0,
            "skipped": 0,
            "n_samples": 0,
            "created": None,
            "name": None,
            "saved": [],
            "loop": None,
        },
        "target": {"mode": "none", "pending": False, "proposed_mm": None},
        "tracking": {"active": False},
        "config": config,
        "trial": None,
        "last_trial": None,
        "role": "monitor",
        "control": {"holder": None, "you": False, "ended": None},
        "viser": {"url": viser_url} if viser_url else None,
        "replay": player.state(),
        "recording_metadata": rec.metadata,
    }


def create_replay_app(
    path: Path, settings: Settings | None = None, *, exit_unwatched_s: float | None = None
) -> FastAPI:
    """The read-only console playing ``path`` (an MCAP file of :mod:`csm_console.app.recorder`).
    ``exit_unwatched_s``: end the server once no page has watched it for that long, s
    (None: never)."""
    settings = settings or Settings(viser=False)
    if exit_unwatched_s is not None and not exit_unwatched_s > 0:
        raise ValueError(f"exit_unwatched_s must be > 0, got {exit_unwatched_s}")
    recording = Recording.load(path)  # a bad file fails here, before serving

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        exit_with_parent()  # started by a console's Replay button: end with it
        player = Player(recording)
        player.bind(asyncio.get_running_loop())
        app.state.publisher = player
        app.state.player = player
        app.state.viser_url = None
        player.start()
        scene = None
        closing = threading.Event()
        if exit_unwatched_s is not None:  # the Replay button's child: its tab may close
            exit_when_unwatched(lambda: player.viewers, exit_unwatched_s, closing)
        if settings.viser:
            with viser_host_check(settings):
                scene = SceneView(
                    _geometry(recording), host=settings.host, port=settings.viser_port
                )
            thread = threading.Thread(
                target=_drive_scene, args=(player, scene, closing), name="viser-view", daemon=True
            )
            thread.start()
            host = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
            app.state.viser_url = f"http://{host}:{scene.port}"
        try:
            yield
        finally:
            closing.set()
            if scene is not None:
                scene.close()
            player.close()

    app = FastAPI(title="csm-console replay", version="0.1.0", lifespan=lifespan)
    app.state.settings = settings
    app.state.lease = ControlLease(settings.lease_timeout_s)  # heartbeats have no effect
    protect(app, settings, app.state.lease)  # the console's edge (docs/security.md)
    app.include_router(ws.router)

    def player_of(request: Request) -> Player:
        player: Player = request.app.state.player
        return player

    @app.get("/api/status", tags=["replay"])
    def get_status(request: Request) -> dict[str, Any]:
        """The recording's state at the cursor (the role is always monitor)."""
        return _status(player_of(request), settings, request.app.state.viser_url)

    @app.get("/api/replay", tags=["replay"])
    def get_replay(request: Request) -> dict[str, Any]:
        return player_of(request).state()

    @app.post("/api/replay", tags=["replay"])
    def control_replay(body: ReplayControl, request: Request) -> dict[str, Any]:
        """Seek, play, pause, change the speed (moves the cursor, never a robot)."""
        player = player_of(request)
        try:
            player.control(body.index, body.playing, body.speed)
        except InputError as exc:
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, str(exc)) from None
        return player.state()

    @app.get("/api/replay/telemetry", tags=["replay"])
    def replay_telemetry(
        request: Request,
        start: int = Query(0, ge=0),
        end: int = Query(..., ge=0, description="last cycle, inclusive"),
    ) -> list[dict[str, Any]]:
        """The recorded telemetry of a range of cycles (the plots' history at a seek)."""
        if end - start > 100_000:
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, "at most 100000 cycles")
        return player_of(request).history(start, end)

    @app.get("/api/trials", tags=["replay"])
    def no_trials() -> list[dict[str, Any]]:
        return []

    @app.get("/api/controllers", tags=["replay"])
    def controllers() -> list[dict[str, Any]]:
        """The registered controllers (the page's settings form, shown read-only)."""
        return [info.model_dump() for info in controller_infos()]

    @app.get("/api/paper-results", tags=["replay"])
    def paper_results() -> dict[str, Any]:
        from csm_console.app.routes.status import get_paper_results

        return get_paper_results()

    @app.api_route(
        "/api/{rest:path}", methods=["POST", "PUT", "PATCH", "DELETE"], include_in_schema=False
    )
    def read_only(rest: str) -> JSONResponse:
        return JSONResponse({"detail": READ_ONLY}, status_code=status.HTTP_403_FORBIDDEN)

    from csm_console.app.main import frontend_dir

    app.mount("/", StaticFiles(directory=frontend_dir(), html=True), name="frontend")
    return app
