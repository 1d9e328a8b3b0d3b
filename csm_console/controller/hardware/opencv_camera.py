"""Camera capture with OpenCV: a reader thread per camera, a watchdog, and recorded runs.

:class:`OpenCVCamera` reads a ``cv2.VideoCapture`` (a device index, a device path such as
``/dev/video0``, a URL, a video file or an image-sequence pattern such as
``run_frames/%06d.png``) in its own thread and keeps only the newest :class:`Frame`
("latest value, never a queue"): the caller never blocks on the camera.

OpenCV's ``read()`` can keep returning True after a camera is unplugged, return the last
frame forever, or block, so

- every frame is timestamped with ``time.monotonic()`` right after ``grab()``, and a
  frame older than ``stale_after_s`` makes the camera **stale** (a blocked read counts:
  the age keeps growing while the reader is stuck);
- consecutive frames are compared on a strided subsample: ``frozen_after`` identical
  ones in a row make the camera **frozen** (a real sensor always has read noise);
- when reads fail, or no frame arrives, for ``reconnect_after_s`` the reader releases
  the capture and reopens it every ``reconnect_interval_s``; a watchdog thread abandons a
  reader stuck inside one OpenCV call (its capture is released by that thread if the
  call ever returns; OpenCV objects are never touched from two threads) and starts a new
  one, all without restarting the process.

A video file is replayed at its own timing (``realtime``), optionally in a loop: with
the timestamps sidecar written by
:class:`~csm_console.controller.hardware.video_files.VideoRecorder` the original frame intervals are
reproduced, otherwise the file's frame rate paces it. This is how recorded runs are replayed.

The camera interface (:class:`Camera`, :class:`Frame`, :class:`CameraStatus`) lives in
:mod:`csm_console.controller.hardware.camera`, the settings and the capture factory in
:mod:`csm_console.controller.hardware.opencv_settings` and the recorded runs in
:mod:`csm_console.controller.hardware.video_files`; all are re-exported here.

Length: about 600 lines, most of them :class:`OpenCVCamera`, whose reader thread,
watchdog, reconnect and replay pacing share one lock and one generation counter; split
apart they would have to expose that state to each other.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from types import TracebackType
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from csm_console.controller.hardware.camera import Camera, CameraStatus, Frame
from csm_console.controller.hardware.opencv_settings import (
    CameraSettings,
    CaptureFactory,
    SourceKind,
    VideoCaptureLike,
    open_video_capture,
)
from csm_console.controller.hardware.video_files import (
    Replay,
    VideoRecorder,
    read_timestamps,
    sidecar_path,
)

__all__ = [
    "Camera",
    "CameraSettings",
    "CameraStatus",
    "Frame",
    "OpenCVCamera",
    "SourceKind",
    "VideoCaptureLike",
    "VideoRecorder",
    "open_video_capture",
    "read_timestamps",
    "sidecar_path",
]

UInt8Array = NDArray[np.uint8]

# Stride of the subsample compared between consecutive frames for frozen detection, px.
_FROZEN_STRIDE = 8
# Frames over which the measured frame rate is averaged.
_FPS_WINDOW = 30
# Back-off after a failed read before the next grab, s (no busy spinning).
_FAIL_BACKOFF_S = 0.005
# At most this many abandoned (blocked) reader threads alive before no more are started.
_MAX_ABANDONED = 4
# Frame rate assumed for a file that reports none and has no sidecar, Hz.
_DEFAULT_FILE_FPS = 30.0


def _to_mono(image: Any) -> UInt8Array | None:
    """A frame as a read-only contiguous (h, w) uint8 array; None if it is unusable."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.size == 0:
        return None
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3 and image.shape[2] == 3:
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    elif image.ndim == 3 and image.shape[2] == 4:
        gray = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    elif image.ndim == 2:
        gray = np.array(image, dtype=np.uint8, copy=True, order="C")
    else:
        return None
    out: UInt8Array = np.ascontiguousarray(gray, dtype=np.uint8)
    out.setflags(write=False)
    return out


class OpenCVCamera:
    """One camera read by its own thread, supervised by a watchdog (module docstring).

    Args:
        settings: source and supervision settings.
        capture_factory: opens a source; ``cv2.VideoCapture`` by default (tests inject
            fakes). Called from the reader thread, once per (re)connection.
        name: for thread names and messages.
    """

    def __init__(
        self,
        settings: CameraSettings,
        *,
        capture_factory: CaptureFactory = open_video_capture,
        name: str | None = None,
    ) -> None:
        if not isinstance(settings, CameraSettings):
            raise ValueError(f"settings must be a CameraSettings; got {type(settings).__name__}")
        self.settings = settings
        self.name = name or f"camera[{settings.source}]"
        self._factory = capture_factory
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._started = False
        self._closed = False
        self._generation = 0
        self._reader: threading.Thread | None = None
        self._watchdog: threading.Thread | None = None
        self._abandoned: list[threading.Thread] = []
        # Everything below is guarded by self._cond.
        self._latest: Frame | None = None
        self._taken = False
        self._next_seq = 0
        self._times: deque[float] = deque(maxlen=_FPS_WINDOW)
        self._prev_sub: UInt8Array | None = None
        self._identical_run = 0
        self._connected = False
        self._ever_connected = False
        self._dropped = 0
        self._failed_reads = 0
        self._reconnects = 0
        self._stale_events = 0
        self._watchdog_stale = False
        self._loops = 0
        self._ended = False
        self._last_error: str | None = None
        self._warnings: list[str] = []
        self._size: tuple[int, int] | None = None
        # (generation, call name, monotonic start) of the OpenCV call the reader is in.
        self._in_call: tuple[int, str, float] | None = None
        # Reader-thread state: the source is being reopened for a loop; when the next
        # loop's frame 0 is due (monotonic s).
        self._looping = False
        self._next_wall0: float | None = None

    # ----------------------------------------------------------------- public API

    def start(self) -> None:
        """Start the reader and the watchdog (returns at once; idempotent).

        Raises:
            RuntimeError: after ``close()``.
        """
        with self._cond:
            if self._closed:
                raise RuntimeError(f"{self.name} is closed")
            if self._started:
                return
            self._started = True
            self._spawn_reader_locked()
        self._watchdog = threading.Thread(
            target=self._watch, name=f"{self.name}-watchdog", daemon=True
        )
        self._watchdog.start()

    def latest(self) -> Frame | None:
        """The newest frame, or None before the first (never blocks on the camera; the
        frame may be stale: compare ``Frame.t`` with ``time.monotonic()``)."""
        with self._cond:
            if self._latest is not None:
                self._taken = True
            return self._latest

    def wait_frame(self, after_seq: int = -1, timeout: float = 1.0) -> Frame | None:
        """The newest frame with ``seq > after_seq``, waiting up to ``timeout`` s.

        Returns:
            The frame, or None on timeout or once the camera is closed.
        """
        if not (math.isfinite(timeout) and timeout >= 0):
            raise ValueError(f"timeout must be a finite number ≥ 0 (s); got {timeout!r}")
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._latest is None or self._latest.seq <= after_seq:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._closed:
                    return None
                self._cond.wait(remaining)
            self._taken = True
            return self._latest

    def status(self) -> CameraStatus:
        """Connection and freshness of the camera (see :class:`CameraStatus`)."""
        now = time.monotonic()
        with self._cond:
            frame = self._latest
            age = None if frame is None else now - frame.t
            stale = age is None or age > self.settings.stale_after_s
            frozen = self._identical_run >= self.settings.frozen_after
            times = self._times
            fps = None
            if len(times) >= 2 and times[-1] > times[0]:
                fps = (len(times) - 1) / (times[-1] - times[0])
            return CameraStatus(
                source=str(self.settings.source),
                connected=self._connected,
                ok=self._connected and not stale and not frozen,
                fps=fps,
                frames=self._next_seq,
                dropped=self._dropped,
                failed_reads=self._failed_reads,
                stale=stale,
                frozen=frozen,
                reconnects=self._reconnects,
                stale_events=self._stale_events,
                loops=self._loops,
                ended=self._ended,
                last_error=self._last_error,
                age_s=age,
                width=None if self._size is None else self._size[1],
                height=None if self._size is None else self._size[0],
                warnings=list(self._warnings),
            )

    def close(self, timeout: float = 1.0) -> None:
        """Stop the threads and release the source (idempotent).

        A reader blocked inside OpenCV cannot be interrupted: after ``timeout`` s it is
        left behind (a daemon thread) and releases its capture if the call returns.
        """
        with self._cond:
            self._closed = True
            self._generation += 1
            self._connected = False
            self._cond.notify_all()
        self._stop.set()
        deadline = time.monotonic() + timeout
        for thread in (self._watchdog, self._reader):
            if thread is not None and thread is not threading.current_thread():
                thread.join(max(0.0, deadline - time.monotonic()))

    def __enter__(self) -> OpenCVCamera:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ------------------------------------------------------------ reader thread

    def _spawn_reader_locked(self) -> None:
        generation = self._generation
        self._reader = threading.Thread(
            target=self._read_loop,
            args=(generation,),
            name=f"{self.name}-reader{generation}",
            daemon=True,
        )
        self._reader.start()

    def _current(self, generation: int) -> bool:
        return generation == self._generation and not self._stop.is_set()

    def _enter_call(self, generation: int, call: str) -> None:
        with self._cond:
            self._in_call = (generation, call, time.monotonic())

    def _leave_call(self, generation: int) -> bool:
        """Leave an OpenCV call; False if this reader was abandoned (or the camera closed)
        meanwhile. The record of a newer reader's call is left alone."""
        with self._cond:
            if self._in_call is not None and self._in_call[0] == generation:
                self._in_call = None
            return not self._closed and generation == self._generation

    def _error(self, generation: int, message: str) -> None:
        with self._cond:
            if generation == self._generation:
                self._last_error = message

    def _open_failed(
        self, generation: int, cap: VideoCaptureLike | None, error: str
    ) -> tuple[None, None]:
        """Release what :meth:`_open` opened and, for the current reader of an open
        camera, record ``error`` and the camera as disconnected."""
        if cap is not None:
            cap.release()
        with self._cond:
            if generation == self._generation and not self._closed:
                self._last_error = error
                self._connected = False
        return None, None

    def _open(self, generation: int) -> tuple[VideoCaptureLike | None, Replay | None]:
        """Open the source (in the reader thread) and apply the settings."""
        s = self.settings
        self._enter_call(generation, "open")
        cap: VideoCaptureLike | None = None
        error = f"could not open {s.source!r}"
        try:
            cap = self._factory(s.source)
            opened = cap.isOpened()
        except Exception as exc:  # a factory or backend failure must not kill the reader
            opened = False
            error += f": {exc!r}"
        if not self._leave_call(generation) or not opened:
            return self._open_failed(generation, cap, error)
        assert cap is not None
        self._enter_call(generation, "configure")
        configured = False
        replay: Replay | None = None
        try:
            warnings = self._apply_settings(cap)
            replay = self._replay_for(cap, warnings) if s.kind == "file" else None
            configured = True
        except Exception as exc:
            error = f"could not configure {s.source!r}: {exc!r}"
        if not self._leave_call(generation) or not configured:
            return self._open_failed(generation, cap, error)
        with self._cond:
            self._warnings = warnings
            self._connected = True
            self._ended = False
        return cap, replay

    def _apply_settings(self, cap: VideoCaptureLike) -> list[str]:
        s = self.settings
        warnings: list[str] = []
        if s.kind != "device":
            if s.exposure is not None:
                warnings.append(f"exposure is not applied to a {s.kind} source")
            return warnings
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # newest frame, not a driver queue (V4L2)
        for prop, value, label in (
            (cv2.CAP_PROP_FRAME_WIDTH, s.width, "width"),
            (cv2.CAP_PROP_FRAME_HEIGHT, s.height, "height"),
            (cv2.CAP_PROP_FPS, s.fps, "fps"),
        ):
            if value is not None and not cap.set(prop, float(value)):
                warnings.append(f"{label}={value} not accepted by the backend")
        if s.exposure is not None:
            # V4L2: 1 = manual; DirectShow and older V4L wrappers: 0.25 = manual.
            manual = cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1.0) or cap.set(
                cv2.CAP_PROP_AUTO_EXPOSURE, 0.25
            )
            applied = cap.set(cv2.CAP_PROP_EXPOSURE, float(s.exposure))
            reported = cap.get(cv2.CAP_PROP_EXPOSURE)
            if not manual:
                warnings.append("CAP_PROP_AUTO_EXPOSURE (manual) not supported")
            if not applied:
                warnings.append(f"exposure={s.exposure} not supported by the backend")
            elif math.isfinite(reported) and abs(reported - s.exposure) > 1e-6 * max(
                1.0, abs(s.exposure)
            ):
                warnings.append(f"exposure={s.exposure} requested, backend reports {reported}")
        return warnings

    def _replay_for(self, cap: VideoCaptureLike, warnings: list[str]) -> Replay:
        s = self.settings
        assert isinstance(s.source, str)
        times: list[float] | None = None
        side = sidecar_path(s.source)
        if side.exists():
            try:
                times, _ = read_timestamps(side)
            except (OSError, ValueError) as exc:
                warnings.append(f"ignoring timestamps sidecar: {exc}")
        fps = cap.get(cv2.CAP_PROP_FPS)
        if not (math.isfinite(fps) and 0 < fps < 10_000):
            fps = s.fps or _DEFAULT_FILE_FPS
        return Replay(times, fps)

    def _read_loop(self, generation: int) -> None:
        """The reader thread: read sessions until stopped, ended or abandoned; an
        unexpected exception is reported and the source reopened (never a dead thread)."""
        while self._current(generation):
            try:
                self._read_session(generation)
                return
            except Exception as exc:
                self._error(generation, f"reader error: {exc!r}; reconnecting")
                with self._cond:
                    if generation == self._generation:
                        self._connected = False
                self._stop.wait(self.settings.reconnect_interval_s)

    def _read_session(self, generation: int) -> None:
        cap: VideoCaptureLike | None = None
        replay: Replay | None = None
        index = 0  # frames read since the file/source was opened
        last_ok = time.monotonic()
        try:
            while self._current(generation):
                if cap is None:
                    cap, replay = self._open(generation)
                    index, last_ok = 0, time.monotonic()
                    if cap is None:
                        self._stop.wait(self.settings.reconnect_interval_s)
                        continue
                    with self._cond:
                        if self._ever_connected and not self._looping:
                            self._reconnects += 1
                        self._ever_connected = True
                        self._looping = False
                pos_ms = -1.0
                try:
                    self._enter_call(generation, "grab")
                    ok = cap.grab()
                    t = time.monotonic()
                    if not self._leave_call(generation):
                        break
                    image = None
                    if ok and self._late(replay, index):
                        # A realtime replay behind schedule skips frames, as a live camera's
                        # late reader would, rather than slowing the recording down.
                        index += 1
                        with self._cond:
                            self._dropped += 1
                        continue
                    if ok:
                        self._enter_call(generation, "retrieve")
                        ok, raw = cap.retrieve()
                        if not self._leave_call(generation):
                            break
                        image = _to_mono(raw) if ok else None
                        if image is not None:
                            pos_ms = cap.get(cv2.CAP_PROP_POS_MSEC)
                except Exception as exc:  # a backend exception is a failed read
                    if not self._leave_call(generation):
                        break
                    self._error(generation, f"read failed: {exc!r}")
                    ok, image, t = False, None, time.monotonic()
                if image is not None and replay is not None and self.settings.realtime:
                    # A replayed frame "arrives" when it is due: decode ahead, then wait,
                    # so that decoding time does not jitter the timestamps.
                    self._pace(replay, index)
                    if not self._current(generation):
                        break
                    t = time.monotonic()
                if image is not None:
                    self._publish(image, t, self._source_t(replay, index, pos_ms))
                    index += 1
                    last_ok = t
                    continue
                if self.settings.kind == "file" and ok is False and index > 0:
                    # End of the file (files do not fail transiently).
                    cap.release()
                    cap = None
                    with self._cond:
                        if not self.settings.loop:
                            self._ended = True
                            self._connected = False
                            return
                        self._loops += 1
                        self._looping = True
                    self._next_wall0 = self._loop_wall0(replay, index)
                    continue
                with self._cond:
                    self._failed_reads += 1
                    if ok and image is None:
                        self._last_error = "the source returned an unusable image"
                if time.monotonic() - last_ok > self.settings.reconnect_after_s:
                    self._error(
                        generation,
                        f"no frame for {self.settings.reconnect_after_s:g} s; reconnecting",
                    )
                    cap.release()
                    cap = None
                    with self._cond:
                        self._connected = False
                    self._stop.wait(self.settings.reconnect_interval_s)
                else:
                    self._stop.wait(_FAIL_BACKOFF_S)
        finally:
            if cap is not None:
                cap.release()

    def _loop_wall0(self, replay: Replay | None, index: int) -> float | None:
        """Wall time for frame 0 of the next loop: one period after the last frame."""
        if replay is None or replay.wall0 is None:
            return None
        return replay.wall0 + replay.offset(index - 1) + replay.period

    def _late(self, replay: Replay | None, index: int) -> bool:
        """A realtime replay is so late that frame ``index + 1`` is already due."""
        if replay is None or replay.wall0 is None or not self.settings.realtime:
            return False
        return time.monotonic() > replay.wall0 + replay.offset(index + 1)

    def _pace(self, replay: Replay, index: int) -> None:
        """Sleep until frame ``index`` of the file is due (absolute deadlines)."""
        now = time.monotonic()
        if replay.wall0 is None:
            replay.wall0 = self._next_wall0 if self._next_wall0 is not None else now
            self._next_wall0 = None
        due = replay.wall0 + replay.offset(index)
        if due > now:
            self._stop.wait(due - now)

    @staticmethod
    def _source_t(replay: Replay | None, index: int, pos_ms: float) -> float | None:
        if replay is not None and replay.times is not None and index < len(replay.times):
            return replay.times[index]
        if math.isfinite(pos_ms) and pos_ms >= 0 and (replay is not None or pos_ms > 0):
            return pos_ms / 1000.0
        return None

    def _publish(self, image: UInt8Array, t: float, source_t: float | None) -> None:
        sub = image[::_FROZEN_STRIDE, ::_FROZEN_STRIDE]
        with self._cond:
            prev = self._prev_sub
            if prev is not None and prev.shape == sub.shape and np.array_equal(prev, sub):
                self._identical_run += 1
            else:
                self._identical_run = 1
            self._prev_sub = sub.copy()
            if self._latest is not None and not self._taken:
                self._dropped += 1
            if self._size is None or self._size != image.shape:
                self._size = (int(image.shape[0]), int(image.shape[1]))
                self._check_size_locked()
            self._latest = Frame(image=image, t=t, seq=self._next_seq, source_t=source_t)
            self._taken = False
            self._next_seq += 1
            self._times.append(t)
            self._connected = True
            self._cond.notify_all()

    def _check_size_locked(self) -> None:
        s = self.settings
        assert self._size is not None
        h, w = self._size
        if (s.width is not None and s.width != w) or (s.height is not None and s.height != h):
            message = f"requested {s.width}x{s.height} px, the source delivers {w}x{h}"
            if message not in self._warnings:
                self._warnings.append(message)

    # --------------------------------------------------------------- watchdog

    def _watch(self) -> None:
        s = self.settings
        period = max(0.002, min(0.02, s.stale_after_s / 5))
        while not self._stop.wait(period):
            now = time.monotonic()
            with self._cond:
                frame = self._latest
                stale = frame is None or now - frame.t > s.stale_after_s
                if stale and not self._watchdog_stale and frame is not None:
                    self._stale_events += 1
                self._watchdog_stale = stale
                call = self._in_call
                if call is None or call[0] != self._generation:
                    continue
                _, name, since = call
                if now - since <= s.reconnect_after_s:
                    if now - since > s.stale_after_s:
                        self._last_error = f"{name}() blocked for {now - since:.3f} s"
                    continue
                # The reader is stuck inside OpenCV: abandon it and start a fresh one.
                self._abandoned = [th for th in self._abandoned if th.is_alive()]
                if len(self._abandoned) >= _MAX_ABANDONED:
                    self._last_error = (
                        f"{name}() blocked for {now - since:.1f} s; {_MAX_ABANDONED} readers "
                        "stuck, not starting another"
                    )
                    continue
                if self._reader is not None:
                    self._abandoned.append(self._reader)
                self._last_error = f"{name}() blocked for {now - since:.1f} s; reconnecting"
                self._connected = False
                self._in_call = None
                self._generation += 1
                self._spawn_reader_locked()
