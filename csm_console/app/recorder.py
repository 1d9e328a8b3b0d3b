"""MCAP recordings of trials (and of free tracking on request), written off the loop.

A sink of the per-cycle snapshots, like the frame publisher: on the loop thread
:meth:`Recorder.offer` only puts the snapshot in a bounded queue (a full queue drops it
and counts the drop; it never blocks the loop). The recorder's thread writes each
snapshot with the JPEGs the publisher encoded for it (no second encode: a frame the
publisher skipped is encoded here once, and counted), as Foxglove's published schemas
so that the file opens in Foxglove (docs/foxglove-layout.json arranges it).

Channels (one message per recorded cycle on each):

- ``/camera/<id>/image`` ``foxglove.CompressedImage`` (JPEG)
- ``/camera/<id>/annotations`` ``foxglove.ImageAnnotations``: the detected disc and ring,
  s*, and the intercept plan's meeting point while a plan shapes the command
- ``/robot/joint_state`` (JSON): encoder angles ``theta_rad``, (3,)
- ``/robot/joint_command`` (JSON): commanded velocities ``q_dot_rad_s``, (3,)
- ``/csm/image`` (JSON): s, s*, the plan's meeting point, e = s* − s, px, per camera
- ``/csm/error_3d`` (JSON): ground-truth and vision-measured 3D errors, mm
- ``/tf`` ``foxglove.FrameTransform``: base → end_effector, m
- ``/console/telemetry`` (JSON): the console's ``/ws/telemetry`` message (replay)

Metadata records: ``controller`` (the configuration), ``rig`` (the effective rig) and
``recording`` (trial id, protocol, cameras).

A crash costs at most the last second: the file is chunked (chunks of at most
:data:`CHUNK_BYTES`) and each chunk is flushed to the operating system at least every
:data:`FLUSH_INTERVAL_S`, so a killed console leaves a file whose data section reads up
to the last flush. At start the recorder repairs such files (:mod:`csm_console.app.mcap_files`:
rewritten from what a stream reader gets, marked with a ``recovery`` record) and keeps
each file's state, so a trial's recording is offered only if it reads. A file that
cannot be opened or written (a read-only folder, a full disk), or a disk whose free
space falls below the refusal threshold, stops the recording of that file and is
reported in :attr:`RecordingStats.error`; the control loop and the trial go on.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import Descriptor, FileDescriptor
from mcap.writer import CompressionType, Writer

from csm_console.app.mcap_files import FileState, inspect, repair
from csm_console.app.snapshot import Snapshot, telemetry_json

__all__ = ["Recorder", "RecordingStats", "file_descriptor_set", "recording_path"]

log = logging.getLogger(__name__)

TELEMETRY_TOPIC = "/console/telemetry"
CHUNK_BYTES = 512 * 1024  # a chunk is written out once it holds this much, bytes
FLUSH_INTERVAL_S = 1.0  # …or once it is this old, s: what a crash can lose at most
_JSON_OBJECT = json.dumps({"type": "object"}).encode()


def file_descriptor_set(desc: Descriptor) -> bytes:
    """The serialized ``FileDescriptorSet`` of a protobuf message and its imports (an
    MCAP ``protobuf`` schema)."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(fds.file.add())

    add(desc.file)
    data: bytes = fds.SerializeToString()
    return data


def recording_path(folder: Path, trial_id: int | None, started: float) -> Path:
    """``trial-<id>.mcap`` for a trial, ``free-<UTC stamp>.mcap`` for free tracking."""
    if trial_id is not None:
        return folder / f"trial-{trial_id}.mcap"
    return folder / time.strftime("free-%Y%m%dT%H%M%S.mcap", time.gmtime(started))


def _vec(x: np.ndarray | None) -> list[float] | None:
    if x is None or not np.all(np.isfinite(x)):
        return None
    return [float(v) for v in x]


def _stamp(msg: Any, t_ns: int) -> None:
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(t_ns, 1_000_000_000)


def _points(
    msg: ImageAnnotations, t_ns: int, uv: Any, rgba: tuple[float, ...], size: float
) -> None:
    p = msg.points.add()
    _stamp(p, t_ns)
    p.type = PointsAnnotation.Type.POINTS
    q = p.points.add()
    q.x, q.y = float(uv[0]), float(uv[1])
    p.outline_color.r, p.outline_color.g, p.outline_color.b, p.outline_color.a = rgba
    p.thickness = size


@dataclass(frozen=True)
class _Encoded:
    """What the publisher encoded for one snapshot."""

    telemetry: bytes  # the /ws/telemetry JSON
    jpegs: list[bytes]  # per camera


def _key(snap: Snapshot, free: bool) -> object:
    """What ``snap`` is recorded as: its trial's id, "free" (free tracking), None."""
    if snap.trial is not None:
        return snap.trial.id
    return "free" if free else None


class _File:
    """One open MCAP file and its channel ids."""

    def __init__(
        self, path: Path, camera_ids: tuple[str, ...], metadata: dict[str, dict[str, str]]
    ) -> None:
        self.path = path
        self.cycles = 0
        self.started = time.time()
        self._flushed = time.monotonic()
        self._fh: IO[bytes] = path.open("wb")
        w = self.writer = Writer(self._fh, chunk_size=CHUNK_BYTES, compression=CompressionType.NONE)
        w.start(profile="", library="csm-console")
        proto = {
            cls: w.register_schema(
                cls.DESCRIPTOR.full_name, "protobuf", file_descriptor_set(cls.DESCRIPTOR)
            )
            for cls in (CompressedImage, ImageAnnotations, FrameTransform)
        }

        def json_channel(topic: str, name: str) -> int:
            schema = w.register_schema(name, "jsonschema", _JSON_OBJECT)
            return w.register_channel(topic, "json", schema)

        self.images = [
            w.register_channel(f"/camera/{cid}/image", "protobuf", proto[CompressedImage])
            for cid in camera_ids
        ]
        self.annotations = [
            w.register_channel(f"/camera/{cid}/annotations", "protobuf", proto[ImageAnnotations])
            for cid in camera_ids
        ]
        self.tf = w.register_channel("/tf", "protobuf", proto[FrameTransform])
        self.joint_state = json_channel("/robot/joint_state", "csm.JointState")
        self.joint_command = json_channel("/robot/joint_command", "csm.JointCommand")
        self.image = json_channel("/csm/image", "csm.ImageError")
        self.error_3d = json_channel("/csm/error_3d", "csm.Error3D")
        self.telemetry = json_channel(TELEMETRY_TOPIC, "csm.Telemetry")
        for name, data in metadata.items():
            w.add_metadata(name, data)

    def write(self, snap: Snapshot, encoded: _Encoded, camera_ids: tuple[str, ...]) -> None:
        jpegs = encoded.jpegs
        t_ns = int(snap.captured_at * 1e9)
        w = self.writer

        def put(channel: int, data: bytes) -> None:
            w.add_message(channel, log_time=t_ns, data=data, publish_time=t_ns, sequence=snap.seq)

        def put_json(channel: int, obj: object) -> None:
            put(channel, json.dumps(obj, allow_nan=False).encode())

        per_camera = []
        for c, (view, cid) in enumerate(zip(snap.cameras, camera_ids, strict=True)):
            img = CompressedImage(frame_id=cid, data=jpegs[c], format="jpeg")
            _stamp(img, t_ns)
            put(self.images[c], img.SerializeToString())
            ann = ImageAnnotations()
            dets = view.detections
            if dets is not None and dets.disc.uv is not None:
                _points(ann, t_ns, dets.disc.uv, (0.2, 0.9, 0.3, 1.0), 10.0)
            if dets is not None and dets.ring.uv is not None:
                _points(ann, t_ns, dets.ring.uv, (1.0, 0.3, 0.3, 1.0), 10.0)
            if _vec(view.s_star) is not None:
                _points(ann, t_ns, view.s_star, (1.0, 0.85, 0.1, 1.0), 14.0)
            if _vec(view.plan_uv) is not None:  # the intercept plan's meeting point
                _points(ann, t_ns, view.plan_uv, (0.75, 0.45, 1.0, 1.0), 8.0)
            put(self.annotations[c], ann.SerializeToString())
            per_camera.append(
                {
                    "camera": cid,
                    "s_px": _vec(view.s),
                    "s_star_px": _vec(view.s_star),
                    "plan_px": _vec(view.plan_uv),
                    "e_px": _vec(view.e),
                    "e_norm_px": None
                    if view.e is None or _vec(view.e) is None
                    else float(np.linalg.norm(view.e)),
                }
            )
        put_json(self.joint_state, {"seq": snap.seq, "t_s": snap.t, "theta_rad": _vec(snap.theta)})
        put_json(self.joint_command, {"seq": snap.seq, "q_dot_rad_s": _vec(snap.q_dot)})
        put_json(self.image, {"seq": snap.seq, "state": snap.state, "cameras": per_camera})
        true, vms = snap.err_true_mm, snap.err_vms_mm
        put_json(
            self.error_3d,
            {
                "true_mm": true if true is not None and np.isfinite(true) else None,
                "vms_mm": vms if vms is not None and np.isfinite(vms) else None,
                "target_mm": _vec(snap.target_mm),
                "p_mm": _vec(snap.p_mm),
            },
        )
        tf = FrameTransform(parent_frame_id="base", child_frame_id="end_effector")
        _stamp(tf, t_ns)
        p = _vec(snap.p_mm)
        if p is not None:
            tf.translation.x, tf.translation.y, tf.translation.z = (v / 1e3 for v in p)
        tf.rotation.w = 1.0
        put(self.tf, tf.SerializeToString())
        put(self.telemetry, encoded.telemetry)
        self.cycles += 1
        if time.monotonic() - self._flushed >= FLUSH_INTERVAL_S:
            self.flush()

    def flush(self) -> None:
        """Write the chunk in progress out to the operating system (a crash after this
        loses nothing before it)."""
        self.writer.flush()  # type: ignore[no-untyped-call]
        self._flushed = time.monotonic()

    @property
    def size(self) -> int:
        """Bytes written out so far."""
        return self._fh.tell()

    def close(self) -> int:
        """Finish the file (its summary and footer); its size, bytes."""
        self.writer.finish()  # type: ignore[no-untyped-call]
        self._fh.close()
        return self.path.stat().st_size

    def abandon(self) -> None:
        """Close the file without finishing it (it could not be written): what was
        flushed stays readable, as after a crash."""
        try:
            self._fh.close()
        except OSError:
            pass


@dataclass
class RecordingStats:
    """What the recorder reports (``GET /api/diagnostics`` and ``/api/status``)."""

    recording: str | None = None  # the file being written
    written_cycles: int = 0
    dropped: int = 0  # snapshots the full queue refused (the loop never waits)
    encoded_here: int = 0  # frames the publisher skipped, encoded once by the recorder
    deleted: int = 0  # old recordings removed to respect the size cap
    bytes_written: int = 0  # finished files' bytes, and the open file's so far
    seconds_recorded: float = 0.0
    error: str | None = None  # why the last recording failed (until one succeeds)
    error_at: str | None = None  # when, UTC ISO 8601
    failed_files: int = 0  # recordings that could not be opened or written
    repaired: int = 0  # files cut short by a crash, repaired at start
    unreadable: int = 0  # files found at start with no readable cycle

    @property
    def mb_per_min(self) -> float | None:
        if self.seconds_recorded <= 0:
            return None
        return self.bytes_written / 1e6 / (self.seconds_recorded / 60.0)

    def to_json(self) -> dict[str, object]:
        mb = self.mb_per_min
        return {**vars(self), "mb_per_min": None if mb is None else round(mb, 2)}


class Recorder:
    """Writes trials (and free tracking while :attr:`free` is set) to ``folder``.

    Args:
        folder: where the ``.mcap`` files go.
        camera_ids: the cameras, in the snapshots' order.
        metadata: called on the recorder's thread when a file opens, with the trial id
            (or None): the MCAP metadata records, name → {key: text}.
        max_total_bytes: the recordings' total size cap; the oldest files go first.
        queue_size: snapshots waiting for the writer at most (more are dropped).
        jpeg_quality: for frames the publisher did not encode.
        space_refusal: why the disk has no room for recordings now (its free space is
            below the refusal threshold), or None; read before a file opens and before
            each cycle is written (:meth:`csm_console.app.storage.DiskMonitor.refusal_now`).
    """

    def __init__(
        self,
        folder: Path,
        camera_ids: tuple[str, ...],
        metadata: Callable[[int | None], dict[str, dict[str, str]]],
        max_total_bytes: int,
        queue_size: int = 256,
        jpeg_quality: int = 80,
        space_refusal: Callable[[], str | None] = lambda: None,
    ) -> None:
        self.folder = folder
        self.camera_ids = camera_ids
        self.metadata = metadata
        self.max_total_bytes = max_total_bytes
        self.jpeg_quality = jpeg_quality
        self.space_refusal = space_refusal
        self.free = False  # record free tracking (the Record button)
        self.stats = RecordingStats()
        self._queue: queue.Queue[Snapshot | None] = queue.Queue(maxsize=queue_size)
        self._jpegs: OrderedDict[int, _Encoded] = OrderedDict()
        self._published = 0  # the newest seq the publisher has encoded
        self._cond = threading.Condition()
        self._file: _File | None = None
        self._key: object = None  # trial id, "free", or None: what the open file records
        self._offered: object = None  # the key of the last snapshot queued (loop thread)
        self._states: dict[str, FileState] = {}  # file name → how it reads
        self._doomed: set[Path] = set()  # deleted while still open: unlinked at close
        self._done_bytes = 0  # the finished files' bytes, and their seconds
        self._done_s = 0.0
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)

    # --- the loop thread and the publisher thread: never block -------------------------
    def offer(self, snap: Snapshot) -> None:
        """Queue ``snap`` if it is to be recorded (the loop thread: returns at once)."""
        key = _key(snap, self.free)
        if key is None and self._offered is None:
            return  # nothing to record, and no file to close
        self._offered = key
        try:
            self._queue.put_nowait(snap)
        except queue.Full:
            self.stats.dropped += 1

    def encoded(self, seq: int, telemetry: str, payloads: list[bytes]) -> None:
        """The publisher encoded snapshot ``seq``: its telemetry JSON and ``/ws/camera``
        payloads."""
        from csm_console.app.streams import camera_jpeg

        jpegs = _Encoded(telemetry.encode(), [bytes(camera_jpeg(p)) for p in payloads])
        # while recording, as many as the queue can hold; else a few (a trial's first
        # cycle may be encoded before the loop offers it)
        keep = self._queue.maxsize + 8 if self._offered is not None else 8
        with self._cond:
            self._jpegs[seq] = jpegs
            while len(self._jpegs) > keep:
                self._jpegs.popitem(last=False)
            self._published = seq
            self._cond.notify_all()

    # --- lifecycle ---------------------------------------------------------------------
    def start(self) -> None:
        """Repair the files a crash cut short (before serving), then start writing."""
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            self._scan()
        except OSError as exc:  # a read-only data folder: trials are still stored
            self._failed(f"the recordings folder {self.folder} is not usable: {exc}")
        self._thread.start()

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=10.0)

    def state(self) -> dict[str, object]:
        """``GET /api/recording``: free tracking recorded?, the open file, the counters."""
        return {"enabled": True, "free": self.free, **self.stats.to_json()}

    def files(self) -> list[Path]:
        """The recordings, oldest first (by modification time)."""
        stamped = []
        for p in self.folder.glob("*.mcap"):
            try:
                stamped.append((p.stat().st_mtime, p))
            except FileNotFoundError:  # deleted meanwhile
                continue
        return [p for _, p in sorted(stamped)]

    def trial_state(self, trial_id: int) -> FileState | None:
        """How a trial's finished recording reads (:func:`csm_console.app.mcap_files.inspect`):
        None if it has none (not recorded, still being written, deleted)."""
        path = recording_path(self.folder, trial_id, 0.0)
        if not path.is_file() or (self._file is not None and self._file.path == path):
            return None
        state = self._states.get(path.name)
        if state is None:  # written before this console started and not scanned
            state = self._states[path.name] = inspect(path)
        return state

    def trial_file(self, trial_id: int) -> Path | None:
        """The finished recording of a trial, if it reads (a replay opens it), or None."""
        state = self.trial_state(trial_id)
        if state is None or state == "unreadable":
            return None
        return recording_path(self.folder, trial_id, 0.0)

    def delete_trial(self, trial_id: int) -> bool:
        """Delete a trial's recording (one still open goes when it closes); True if there
        was one.

        Raises:
            OSError: the file could not be deleted (a read-only folder).
        """
        path = recording_path(self.folder, trial_id, 0.0)
        if self._file is not None and self._file.path == path:
            self._doomed.add(path)
            return True
        self._states.pop(path.name, None)
        try:
            path.unlink()
        except FileNotFoundError:
            return False
        return True

    # --- failures and crash leftovers -----------------------------------------------------
    def _failed(self, why: str) -> None:
        """A recording failed: said in the status until a later one succeeds. Free
        tracking's Record state goes off (it would say it records when it does not)."""
        log.error("recording: %s", why)
        if self._key == "free":
            self.free = False
        self.stats.error = why
        self.stats.error_at = datetime.now(UTC).isoformat(timespec="seconds")
        self.stats.failed_files += 1

    def _scan(self) -> None:
        """Classify every recording at start; repair the ones a crash cut short."""
        for path in self.folder.glob("*.mcap"):
            state = inspect(path)
            if state == "truncated":
                try:
                    result = repair(path)
                except OSError as exc:  # no room for the copy: replay reads it as it is
                    log.warning("recording %s cut short; not repaired: %s", path.name, exc)
                else:
                    state = result.state
                    self.stats.repaired += 1
                    log.warning(
                        "recording %s was cut short (the console stopped while writing it): "
                        "repaired, %d messages kept (%s)",
                        path.name,
                        result.messages,
                        result.error or "read to its end",
                    )
            elif state == "unreadable":
                self.stats.unreadable += 1
                log.warning("recording %s holds no readable cycle: not offered", path.name)
            self._states[path.name] = state

    # --- the recorder's thread ---------------------------------------------------------
    def _jpegs_for(self, snap: Snapshot) -> _Encoded:
        with self._cond:
            self._cond.wait_for(lambda: self._published >= snap.seq, timeout=0.5)
            jpegs = self._jpegs.pop(snap.seq, None)
            for old in [k for k in self._jpegs if k < snap.seq]:
                del self._jpegs[old]
        if jpegs is not None:
            return jpegs
        out = _Encoded(json.dumps(telemetry_json(snap)).encode(), [])
        for view in snap.cameras:
            ok, buf = cv2.imencode(
                ".jpg", view.frame, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
            )
            if not ok:
                raise RuntimeError("JPEG encoding failed")
            out.jpegs.append(buf.tobytes())
        self.stats.encoded_here += len(out.jpegs)
        return out

    def _run(self) -> None:
        while True:
            snap = self._queue.get()
            if snap is None:
                self._switch(None)
                return
            try:
                key = _key(snap, self.free)
                if key != self._key:
                    self._switch(key, snap.trial.id if snap.trial is not None else None)
                if self._file is not None:
                    self._write(snap)
            except Exception:  # a bad frame must not end the recorder
                log.exception("recording snapshot %d failed", snap.seq)

    def _write(self, snap: Snapshot) -> None:
        """Write one cycle to the open file; stop that file if the disk has no room."""
        f = self._file
        assert f is not None
        why = self.space_refusal()
        if why is not None:
            self._stop_file(f"{f.path.name} was stopped: {why}", finish=True)
            return
        try:
            f.write(snap, self._jpegs_for(snap), self.camera_ids)
        except OSError as exc:  # a full disk, a folder gone read-only
            self._stop_file(f"{f.path.name} could not be written: {exc}", finish=False)
            return
        self.stats.written_cycles += 1
        self.stats.bytes_written = self._done_bytes + f.size
        self.stats.seconds_recorded = self._done_s + (time.time() - f.started)

    def _stop_file(self, why: str, finish: bool) -> None:
        """End the open file early (the rest of its trial is not recorded): finished if
        the disk still takes the summary, else left as a crash would leave it."""
        f, self._file = self._file, None
        assert f is not None
        self._failed(why)
        self.stats.recording = None
        state: FileState = "truncated"
        if finish:
            try:
                f.close()
                state = "complete"
            except OSError:
                f.abandon()
        else:
            f.abandon()
        if state == "truncated" and f.path.exists() and inspect(f.path) == "unreadable":
            state = "unreadable"
        self._closed(f, state)

    def _closed(self, f: _File, state: FileState) -> None:
        """Book a file that is no longer written: its state, bytes and seconds."""
        self._states[f.path.name] = state
        size = f.path.stat().st_size if f.path.exists() else 0
        self._done_bytes += size
        self._done_s += time.time() - f.started
        self.stats.bytes_written = self._done_bytes
        self.stats.seconds_recorded = self._done_s
        if f.path in self._doomed:
            self._doomed.discard(f.path)
            self._states.pop(f.path.name, None)
            f.path.unlink(missing_ok=True)

    def _switch(self, key: object, trial_id: int | None = None) -> None:
        if self._file is not None:
            f, self._file = self._file, None
            self.stats.recording = None
            try:
                size = f.close()
            except OSError as exc:
                f.abandon()
                self._failed(f"{f.path.name} could not be finished: {exc}")
                self._closed(f, "truncated")
            else:
                log.info("recorded %s: %d cycles, %.1f MB", f.path.name, f.cycles, size / 1e6)
                self.stats.error = None  # a recording succeeded: the last failure is over
                self._closed(f, "complete")
                self._enforce_cap()
        self._key = key
        if key is not None:
            self._open(recording_path(self.folder, trial_id, time.time()), trial_id)

    def _open(self, path: Path, trial_id: int | None) -> None:
        why = self.space_refusal()
        if why is not None:
            self._failed(f"{path.name} was not recorded: {why}")
            return
        try:
            self._file = _File(path, self.camera_ids, self.metadata(trial_id))
        except OSError as exc:  # a read-only folder, a full disk
            self._failed(f"{path.name} was not recorded: {exc}")
            return
        self.stats.recording = path.name

    def _enforce_cap(self) -> None:
        """Delete the oldest recordings until the total fits (never the newest)."""
        files = self.files()
        total = sum(_size(p) for p in files)
        while len(files) > 1 and total > self.max_total_bytes:
            oldest = files.pop(0)
            size = _size(oldest)
            oldest.unlink(missing_ok=True)  # (a trial's DELETE may have been first)
            self._states.pop(oldest.name, None)
            total -= size
            self.stats.deleted += 1
            log.warning(
                "recordings exceed %.0f MB: deleted the oldest, %s (%.1f MB)",
                self.max_total_bytes / 1e6,
                oldest.name,
                size / 1e6,
            )


def _size(path: Path) -> int:
    """``path``'s size, bytes (0 once deleted)."""
    try:
        return path.stat().st_size
    except FileNotFoundError:
        return 0
