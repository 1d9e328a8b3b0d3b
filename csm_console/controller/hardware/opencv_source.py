"""An OpenCV camera's state and its source: opening a ``cv2.VideoCapture`` with the
settings (size, rate, exposure; the warnings for what it did not take), the record of the
OpenCV call the reader is in (which the watchdog times), and a recorded file's replay
pacing (:class:`OpenCVSource`). The reader thread and the watchdog are
:mod:`csm_console.controller.hardware.opencv_reader`, the camera's public side
:class:`~csm_console.controller.hardware.opencv_camera.OpenCVCamera`.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque

import cv2
import numpy as np
from numpy.typing import NDArray

from csm_console.controller.hardware.camera import Frame
from csm_console.controller.hardware.opencv_settings import (
    CameraSettings,
    CaptureFactory,
    VideoCaptureLike,
    open_video_capture,
)
from csm_console.controller.hardware.video_files import Replay, read_timestamps, sidecar_path

__all__ = ["OpenCVSource"]

UInt8Array = NDArray[np.uint8]

# Frames over which the measured frame rate is averaged.
_FPS_WINDOW = 30
# Frame rate assumed for a file that reports none and has no sidecar, Hz.
_DEFAULT_FILE_FPS = 30.0


class OpenCVSource:
    """The state of one OpenCV camera, guarded by ``_cond``, and its source. Its
    arguments are :class:`~csm_console.controller.hardware.opencv_camera.OpenCVCamera`'s.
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

    # -- the source -----------------------------------------------------------------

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
