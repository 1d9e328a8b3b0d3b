"""From snapshots to WebSocket payloads: encode once, send the latest to every client.

A publisher thread takes each new snapshot, encodes the telemetry JSON and one JPEG per
camera exactly once, and puts them in :class:`Latest` slots. Each WebSocket client
awaits the next value newer than the one it sent; a slow client therefore skips values
instead of building a backlog, and no client slows the control loop.
"""

from __future__ import annotations

import asyncio
import json
import logging
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Generic, TypeVar

import cv2
import numpy as np
from numpy.typing import NDArray

from csm_console.app.runtime import Runtime
from csm_console.app.snapshot import Snapshot, marker_json, telemetry_json

__all__ = [
    "Latest",
    "Publisher",
    "StreamStats",
    "Streams",
    "camera_jpeg",
    "camera_message",
    "camera_payload",
]

log = logging.getLogger(__name__)
V = TypeVar("V")


class Latest(Generic[V]):
    """A value slot written by one thread and awaited by coroutines on one event loop."""

    def __init__(self) -> None:
        self._seq = 0
        self._value: V | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._event: asyncio.Event | None = None

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """The event loop whose coroutines wait on this slot (call from that loop)."""
        self._loop = loop
        self._event = asyncio.Event()

    def publish(self, value: V) -> None:
        """Store ``value`` (any thread) and wake the waiters."""
        self._value = value
        self._seq += 1
        if self._loop is not None and not self._loop.is_closed():
            self._loop.call_soon_threadsafe(self._wake)

    def _wake(self) -> None:
        if self._event is not None:
            event, self._event = self._event, asyncio.Event()
            event.set()

    async def next(self, after_seq: int) -> tuple[int, V]:
        """The newest value published after ``after_seq`` (waits until there is one)."""
        while True:
            seq, value = self._seq, self._value
            if seq > after_seq and value is not None:
                return seq, value
            if self._event is None:
                raise RuntimeError("Latest.bind() was not called")
            await self._event.wait()


class StreamStats:
    """Per-stream counters for diagnostics and the fan-out benchmark (thread-safe enough:
    appends to deques are atomic)."""

    def __init__(self) -> None:
        self.sent: dict[str, int] = {}
        self.latency_ms: dict[str, deque[float]] = {}

    def record(self, stream: str, captured_at: float) -> None:
        self.sent[stream] = self.sent.get(stream, 0) + 1
        lat = self.latency_ms.setdefault(stream, deque(maxlen=2000))
        lat.append(1e3 * (time.time() - captured_at))

    def summary(self) -> dict[str, dict[str, float]]:
        out = {}
        for stream, lat in list(self.latency_ms.items()):
            arr = np.asarray(lat)
            out[stream] = {
                "sent": float(self.sent.get(stream, 0)),
                "latency_p50_ms": float(np.percentile(arr, 50)) if arr.size else float("nan"),
                "latency_p95_ms": float(np.percentile(arr, 95)) if arr.size else float("nan"),
            }
        return out


def camera_message(
    *,
    camera: int,
    seq: object,
    t: object,
    captured_at: float,
    width: int,
    height: int,
    disc: object,
    ring: object,
    s: object,
    s_star: object,
    jpeg: bytes,
    plan_uv: object = None,
) -> bytes:
    """A ``/ws/camera/{i}`` message: 4-byte big-endian length of the JSON header, the
    header (camera index, cycle ``seq``, loop time ``t`` in s, ``captured_at`` in s of
    wall time, the image's ``width`` × ``height`` in px, the markers and the feature
    vectors ``s``, ``s_star`` and the intercept plan's meeting point ``plan_uv`` in px,
    each as JSON-ready values), then the JPEG bytes
    (docs/api.md). The live console's (:func:`camera_payload`) and a replay's messages
    are both made here."""
    meta = {
        "camera": camera,
        "seq": seq,
        "t": t,
        "captured_at": captured_at,
        "width": width,
        "height": height,
        "disc": disc,
        "ring": ring,
        "s": s,
        "s_star": s_star,
        "plan_uv": plan_uv,
    }
    head = json.dumps(meta).encode()
    return struct.pack(">I", len(head)) + head + jpeg


def camera_payload(snap: Snapshot, camera: int, jpeg_quality: int) -> bytes:
    """``/ws/camera/{i}`` message of a snapshot (:func:`camera_message`), its frame
    encoded as JPEG at ``jpeg_quality`` (0–100)."""
    view = snap.cameras[camera]
    ok, jpeg = cv2.imencode(".jpg", view.frame, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    dets = view.detections
    return camera_message(
        camera=camera,
        seq=snap.seq,
        t=round(snap.t, 4),
        captured_at=snap.captured_at,
        width=int(view.frame.shape[1]),
        height=int(view.frame.shape[0]),
        disc=marker_json(dets.disc if dets else None),
        ring=marker_json(dets.ring if dets else None),
        s=_px(view.s),
        s_star=_px(view.s_star),
        jpeg=jpeg.tobytes(),
        plan_uv=_px(view.plan_uv),
    )


def _px(uv: NDArray[np.float64] | None) -> list[float] | None:
    """An image point for the header: px to 3 decimals, or None."""
    return None if uv is None else [round(float(x), 3) for x in uv]


def camera_jpeg(payload: bytes) -> memoryview:
    """The JPEG of a :func:`camera_payload` message (no copy, no second encode)."""
    (n,) = struct.unpack_from(">I", payload)
    return memoryview(payload)[4 + n :]


class Streams:
    """The streams the console's page reads (``csm_console.app.routes.ws`` serves them): the live
    console's :class:`Publisher` and a replay's player both fill them.

    Attributes:
        telemetry: the latest ``/ws/telemetry`` message, (captured_at, JSON text).
        cameras: per camera, the latest ``/ws/camera/{i}`` message, (captured_at, bytes).
        stats: what was sent, and how late.
        viewers: the telemetry sockets open now (every page has one; changed on the
            event loop only).
    """

    def __init__(self, n_cameras: int) -> None:
        self.viewers = 0
        self.telemetry: Latest[tuple[float, str]] = Latest()
        self.cameras: list[Latest[tuple[float, bytes]]] = [Latest() for _ in range(n_cameras)]
        self.stats = StreamStats()

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """Wake the coroutines of ``loop`` when a stream gets a new message."""
        self.telemetry.bind(loop)
        for slot in self.cameras:
            slot.bind(loop)


class Publisher(Streams):
    """The thread that turns snapshots into payloads (the live console's streams)."""

    def __init__(self, runtime: Runtime, jpeg_quality: int) -> None:
        super().__init__(runtime.n_cameras)
        self.runtime = runtime
        self.jpeg_quality = jpeg_quality
        # called on the publisher's thread with (seq, the telemetry JSON, the camera
        # payloads) of every snapshot it encodes (the recorder keeps them: no second
        # encode)
        self.on_encoded: list[Callable[[int, str, list[bytes]], None]] = []
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, name="publisher", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._closing.set()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        seq = 0
        while not self._closing.is_set():
            snap = self.runtime.wait_snapshot(seq, timeout=0.2)
            if snap is None:
                continue
            seq = snap.seq
            try:
                text = json.dumps(telemetry_json(snap))
                self.telemetry.publish((snap.captured_at, text))
                payloads = []
                for c, slot in enumerate(self.cameras):
                    payloads.append(camera_payload(snap, c, self.jpeg_quality))
                    slot.publish((snap.captured_at, payloads[-1]))
                for hook in self.on_encoded:
                    hook(snap.seq, text, payloads)
            except Exception:  # never let one bad frame end the streams
                log.exception("publishing snapshot %d failed", snap.seq)
