"""Recorded runs: :class:`VideoRecorder` writes mono frames to a video file (or PNG
frames) with a timestamps sidecar; :func:`read_timestamps` reads the sidecar back and
:class:`Replay` paces a file replay at the recorded timing
(:class:`~csm_console.controller.hardware.opencv_camera.OpenCVCamera` replays them).

:class:`VideoRecorder` writes mono frames to MJPG in ``.avi`` (works with
opencv-python-headless through its FFmpeg backend; marker centroids move by < 0.05 px)
or, if no codec opens, to a folder of PNG frames; the capture times go to a CSV sidecar.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, TextIO

import cv2
import numpy as np
from numpy.typing import NDArray

from csm_console.controller.hardware.camera import Frame

__all__ = ["Replay", "VideoRecorder", "read_timestamps", "sidecar_path"]

UInt8Array = NDArray[np.uint8]

_SIDECAR_SUFFIX = ".timestamps.csv"
_SEQUENCE_SIDECAR = "timestamps.csv"
_SIDECAR_FIELDS = ("index", "seq", "t", "source_t")


def sidecar_path(source: str | os.PathLike[str]) -> Path:
    """Where the timestamps sidecar of a recording lives: ``run.avi`` →
    ``run.timestamps.csv``; an image sequence ``run_frames/%06d.png`` →
    ``run_frames/timestamps.csv``."""
    path = Path(source)
    if "%" in path.name:
        return path.parent / _SEQUENCE_SIDECAR
    return path.with_suffix(_SIDECAR_SUFFIX)


def read_timestamps(path: str | os.PathLike[str]) -> tuple[list[float], list[float | None]]:
    """Read a timestamps sidecar.

    Returns:
        (t, source_t): per frame of the file, in file order, the capture time (s,
        strictly increasing) and the source timestamp (s) or None.

    Raises:
        OSError: the file cannot be read.
        ValueError: it is malformed or its times do not increase.
    """
    t: list[float] = []
    source_t: list[float | None] = []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or "t" not in reader.fieldnames:
            raise ValueError(f"{path}: not a timestamps sidecar (no 't' column)")
        for row in reader:
            ti = float(row["t"])
            if not math.isfinite(ti) or (t and ti <= t[-1]):
                raise ValueError(f"{path}: times must be finite and strictly increasing")
            t.append(ti)
            s = (row.get("source_t") or "").strip()
            source_t.append(float(s) if s else None)
    return t, source_t


class Replay:
    """Pacing of a file replay: when frame ``i`` (since the file was opened) is due."""

    def __init__(self, times: list[float] | None, fps: float) -> None:
        self.times = times
        self.period = 1.0 / fps
        if times is not None and len(times) >= 2:
            self.period = (times[-1] - times[0]) / (len(times) - 1)
        self.wall0: float | None = None

    def offset(self, i: int) -> float:
        """Time of frame ``i`` after frame 0, s."""
        times = self.times
        if times:
            if i < len(times):
                return times[i] - times[0]
            return times[-1] - times[0] + (i - len(times) + 1) * self.period
        return i * self.period


class VideoRecorder:
    """Writes mono frames to a video file (or PNG frames) plus a timestamps sidecar, for
    replay through :class:`OpenCVCamera` with the original timing.

    Writing is synchronous (MJPG 640×480: ~1 ms per frame; PNG: several ms): call it
    from a thread that can afford that.

    Args:
        path: the video file, e.g. ``run.avi``; the sidecar is ``run.timestamps.csv``.
        fps: nominal frame rate written in the container, Hz (the replay uses the
            sidecar's times; this is for other players).
        fourcc: codec; None = PNG frames straight away. If the codec does not open, the
            recorder falls back to PNG frames in ``<path without suffix>_frames/``
            (``000000.png``, …, with ``timestamps.csv``).

    Attributes:
        source: what to pass as ``CameraSettings.source`` to replay the recording (known
            after the first frame).
        kind: "video" or "png" (after the first frame).
    """

    def __init__(
        self, path: str | os.PathLike[str], fps: float, *, fourcc: str | None = "MJPG"
    ) -> None:
        if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive finite number (Hz); got {fps!r}")
        if fourcc is not None and (not isinstance(fourcc, str) or len(fourcc) != 4):
            raise ValueError(f"fourcc must be a 4-character code or None; got {fourcc!r}")
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise ValueError(f"the folder of {self.path} does not exist")
        self.fps = float(fps)
        self.fourcc = fourcc
        self.kind: Literal["video", "png"] | None = None
        self.source: str | None = None
        self.frames = 0
        self._writer: cv2.VideoWriter | None = None
        self._folder: Path | None = None
        self._shape: tuple[int, int] | None = None
        self._last_t = -math.inf
        self._csv_file: TextIO | None = None
        self._csv: Any = None
        self._closed = False

    def _open(self, shape: tuple[int, int]) -> None:
        h, w = shape
        if self.fourcc is not None:
            writer = cv2.VideoWriter(
                str(self.path), cv2.VideoWriter.fourcc(*self.fourcc), self.fps, (w, h), False
            )
            if writer.isOpened():
                self._writer, self.kind, self.source = writer, "video", str(self.path)
            else:
                writer.release()
        if self.kind is None:
            folder = self.path.with_name(self.path.stem + "_frames")
            folder.mkdir(exist_ok=True)
            if any(folder.glob("*.png")):  # old frames would be replayed after the new ones
                raise ValueError(f"{folder} already holds PNG frames; record elsewhere")
            self._folder, self.kind = folder, "png"
            self.source = str(folder / "%06d.png")
        assert self.source is not None
        self._csv_file = open(sidecar_path(self.source), "w", newline="")
        self._csv = csv.writer(self._csv_file)
        self._csv.writerow(_SIDECAR_FIELDS)
        self._shape = shape

    def write(
        self,
        image: UInt8Array,
        t: float,
        *,
        seq: int | None = None,
        source_t: float | None = None,
    ) -> None:
        """Append one frame.

        Args:
            image: mono image, shape (height, width), uint8 (the first frame fixes it).
            t: its capture time, s, strictly increasing (``time.monotonic()`` or sim time).
            seq: its camera sequence number (stored; defaults to the frame index).
            source_t: the source's own timestamp, s (stored).

        Raises:
            ValueError: a non-mono image, a size change, a non-increasing time.
            RuntimeError: after ``close()``, or the PNG could not be written.
        """
        if self._closed:
            raise RuntimeError("the recorder is closed")
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 2:
            raise ValueError("image must be a (height, width) uint8 array")
        if not (math.isfinite(t) and t > self._last_t):
            raise ValueError(
                f"t must be finite and strictly increasing; got {t} after {self._last_t}"
            )
        if self._shape is None:
            self._open((int(image.shape[0]), int(image.shape[1])))
        elif image.shape != self._shape:
            raise ValueError(f"frame size changed from {self._shape} to {image.shape}")
        if self._writer is not None:
            self._writer.write(np.ascontiguousarray(image))
        else:
            assert self._folder is not None
            target = self._folder / f"{self.frames:06d}.png"
            if not cv2.imwrite(str(target), image):
                raise RuntimeError(f"could not write {target}")
        self._csv.writerow(
            (
                self.frames,
                self.frames if seq is None else seq,
                repr(float(t)),
                "" if source_t is None else repr(float(source_t)),
            )
        )
        assert self._csv_file is not None
        self._csv_file.flush()
        self._last_t = t
        self.frames += 1

    def write_frame(self, frame: Frame) -> None:
        """Append a camera frame with its time, seq and source timestamp."""
        self.write(frame.image, frame.t, seq=frame.seq, source_t=frame.source_t)

    def close(self) -> None:
        """Finish the file and the sidecar (idempotent)."""
        self._closed = True
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self._csv_file is not None:
            self._csv_file.close()
            self._csv_file = None
            self._csv = None

    def __enter__(self) -> VideoRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
