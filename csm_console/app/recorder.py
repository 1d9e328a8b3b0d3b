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
:data:`~csm_console.app.recording_file.CHUNK_BYTES`) and each chunk is flushed to the
operating system at least every :data:`~csm_console.app.recording_file.FLUSH_INTERVAL_S`
(the file itself, its channels and messages, and the publisher's encodings' hand-over
are in :mod:`csm_console.app.recording_file`), so a killed console leaves a file whose
data section reads up to the last flush. At start the recorder repairs such files
(:mod:`csm_console.app.mcap_files`: rewritten from what a stream reader gets, marked
with a ``recovery`` record) and keeps each file's state, so a trial's recording is
offered only if it reads. A file that cannot be opened or written (a read-only folder,
a full disk), or a disk whose free space falls below the refusal threshold, stops the
recording of that file and is reported in :attr:`RecordingStats.error`; the control
loop and the trial go on.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from csm_console.app.mcap_files import FileState, inspect, repair
from csm_console.app.recording_file import Encoded, EncodedFrames, RecordingFile, encode_snapshot
from csm_console.app.snapshot import Snapshot

__all__ = ["Recorder", "RecordingStats", "recording_path"]

log = logging.getLogger(__name__)


def recording_path(folder: Path, trial_id: int | None, started: float) -> Path:
    """``trial-<id>.mcap`` for a trial, ``free-<UTC stamp>.mcap`` for free tracking."""
    if trial_id is not None:
        return folder / f"trial-{trial_id}.mcap"
    return folder / time.strftime("free-%Y%m%dT%H%M%S.mcap", time.gmtime(started))


def _key(snap: Snapshot, free: bool) -> object:
    """What ``snap`` is recorded as: its trial's id, "free" (free tracking), None."""
    if snap.trial is not None:
        return snap.trial.id
    return "free" if free else None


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
        self._jpegs = EncodedFrames()  # the publisher's, for the recorder's thread
        self._file: RecordingFile | None = None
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

        jpegs = Encoded(telemetry.encode(), [bytes(camera_jpeg(p)) for p in payloads])
        # while recording, as many as the queue can hold; else a few (a trial's first
        # cycle may be encoded before the loop offers it)
        keep = self._queue.maxsize + 8 if self._offered is not None else 8
        self._jpegs.put(seq, jpegs, keep)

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
    def _jpegs_for(self, snap: Snapshot) -> Encoded:
        """``snap``'s encodings: the publisher's, or (counted) encoded here once."""
        jpegs = self._jpegs.take(snap.seq)
        if jpegs is not None:
            return jpegs
        out = encode_snapshot(snap, self.jpeg_quality)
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

    def _closed(self, f: RecordingFile, state: FileState) -> None:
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
            self._file = RecordingFile(path, self.camera_ids, self.metadata(trial_id))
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
