"""An OpenCV camera's threads: the reader, which opens the source, grabs, converts and
publishes each frame (frozen detection, dropped frames, reconnection after failing
reads, a file's end and loops), and the watchdog, which marks the camera stale and
abandons a reader stuck inside one OpenCV call for a fresh one (:class:`OpenCVReader`).
"""

from __future__ import annotations

import threading
import time
from typing import Any

import cv2
import numpy as np

from csm_console.controller.hardware.camera import Frame
from csm_console.controller.hardware.opencv_settings import VideoCaptureLike
from csm_console.controller.hardware.opencv_source import OpenCVSource, UInt8Array
from csm_console.controller.hardware.video_files import Replay

__all__ = ["OpenCVReader"]

# Stride of the subsample compared between consecutive frames for frozen detection, px.
_FROZEN_STRIDE = 8
# Back-off after a failed read before the next grab, s (no busy spinning).
_FAIL_BACKOFF_S = 0.005
# At most this many abandoned (blocked) reader threads alive before no more are started.
_MAX_ABANDONED = 4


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


class OpenCVReader(OpenCVSource):
    """The reader thread and the watchdog of an OpenCV camera (module docstring)."""

    # -- the reader thread -------------------------------------------------------------

    def _spawn_reader_locked(self) -> None:
        generation = self._generation
        self._reader = threading.Thread(
            target=self._read_loop,
            args=(generation,),
            name=f"{self.name}-reader{generation}",
            daemon=True,
        )
        self._reader.start()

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

    # -- the watchdog -----------------------------------------------------------------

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
