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

This module holds :class:`OpenCVCamera`'s public side (start, the newest frame, the
status, close); its state and source (opening, settings, replay pacing) are
:mod:`csm_console.controller.hardware.opencv_source`, its reader thread and watchdog
:mod:`csm_console.controller.hardware.opencv_reader`. The camera interface
(:class:`Camera`, :class:`Frame`, :class:`CameraStatus`) lives in
:mod:`csm_console.controller.hardware.camera`, the settings and the capture factory in
:mod:`csm_console.controller.hardware.opencv_settings` and the recorded runs in
:mod:`csm_console.controller.hardware.video_files`; all are re-exported here.
"""

from __future__ import annotations

import math
import threading
import time
from types import TracebackType

from csm_console.controller.hardware.camera import Camera, CameraStatus, Frame
from csm_console.controller.hardware.opencv_reader import OpenCVReader
from csm_console.controller.hardware.opencv_settings import (
    CameraSettings,
    SourceKind,
    VideoCaptureLike,
    open_video_capture,
)
from csm_console.controller.hardware.video_files import (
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


class OpenCVCamera(OpenCVReader):
    """One camera read by its own thread, supervised by a watchdog (module docstring).

    Args:
        settings: source and supervision settings.
        capture_factory: opens a source; ``cv2.VideoCapture`` by default (tests inject
            fakes). Called from the reader thread, once per (re)connection.
        name: for thread names and messages.
    """

    # -- public API -------------------------------------------------------------------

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
