"""What an OpenCV camera opens and how it is supervised: :class:`CameraSettings`
(validated at construction), the kind of source it names and the capture factory
(:func:`open_video_capture`, or a test's fake :class:`VideoCaptureLike`).

:class:`~csm_console.controller.hardware.opencv_camera.OpenCVCamera` reads the source these
describe; both are re-exported from :mod:`csm_console.controller.hardware.opencv_camera`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import cv2

__all__ = [
    "CameraSettings",
    "CaptureFactory",
    "SourceKind",
    "VideoCaptureLike",
    "open_video_capture",
]

SourceKind = Literal["device", "file", "url"]


class VideoCaptureLike(Protocol):
    """The part of ``cv2.VideoCapture`` the reader uses (tests inject fakes)."""

    def isOpened(self) -> bool: ...

    def grab(self) -> bool: ...

    def retrieve(self) -> tuple[bool, Any]: ...

    def get(self, prop_id: int, /) -> float: ...

    def set(self, prop_id: int, value: float, /) -> bool: ...

    def release(self) -> None: ...


CaptureFactory = Callable[[int | str], VideoCaptureLike]


def open_video_capture(source: int | str) -> VideoCaptureLike:
    """The default capture factory: ``cv2.VideoCapture(source)`` with OpenCV's default
    backend choice."""
    capture: VideoCaptureLike = cv2.VideoCapture(source)
    return capture


def _source_kind(source: int | str) -> SourceKind:
    if isinstance(source, int) or source.startswith("/dev/"):
        return "device"
    if "://" in source:
        return "url"
    return "file"


def _positive(value: object, name: str, *, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ValueError(f"CameraSettings.{name} must be a positive finite number; got {value!r}")


@dataclass(frozen=True)
class CameraSettings:
    """How to open and supervise one camera (validated at construction).

    Attributes:
        source: a device index (``0``; a string of digits is taken as one), a device
            path (``/dev/video0``), a video file or image-sequence pattern
            (``run_frames/%06d.png``), or a URL (``rtsp://…``, ``http://…``).
        width, height: requested frame size, px (devices only; None = the device's
            default). A different delivered size is reported in ``status()["warnings"]``.
        fps: requested frame rate, Hz (devices); for a file without a usable rate or
            sidecar, the replay rate. None = the source's own.
        exposure: manual exposure, in the backend's own units of ``CAP_PROP_EXPOSURE``
            (V4L2: 100 µs steps; DirectShow: log2 seconds); sets
            ``CAP_PROP_AUTO_EXPOSURE`` to manual first. None = leave the camera's
            (auto) exposure alone. Not supported → reported in the warnings.
        stale_after_s: a newest frame older than this makes the camera stale, s.
        frozen_after: this many identical consecutive frames make it frozen (≥ 2).
        reconnect_interval_s: wait between attempts to (re)open the source, s.
        reconnect_after_s: failing reads, or a single OpenCV call blocked, for this
            long → release and reopen, s (≥ stale_after_s).
        loop: files: replay from the start again at the end.
        realtime: files: pace frames at the recorded timing (sidecar) or the file's
            frame rate, skipping frames when behind (as a live camera would); False =
            every frame, as fast as they decode.
    """

    source: int | str
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    exposure: float | None = None
    stale_after_s: float = 0.1
    frozen_after: int = 5
    reconnect_interval_s: float = 0.5
    reconnect_after_s: float = 1.0
    loop: bool = False
    realtime: bool = True

    def __post_init__(self) -> None:
        source: object = self.source
        if isinstance(source, os.PathLike):
            source = os.fspath(source)
        if isinstance(source, str) and source.strip().isdigit():
            source = int(source.strip())
        if isinstance(source, bool) or not isinstance(source, int | str):
            raise ValueError(
                "CameraSettings.source must be a device index, a device path, a file path "
                f"or a URL; got {self.source!r}"
            )
        if isinstance(source, int) and source < 0:
            raise ValueError(f"CameraSettings.source: a device index must be ≥ 0; got {source}")
        if isinstance(source, str) and not source.strip():
            raise ValueError("CameraSettings.source must not be empty")
        object.__setattr__(self, "source", source)
        for name in ("width", "height"):
            value = getattr(self, name)
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, int) or value <= 0
            ):
                raise ValueError(
                    f"CameraSettings.{name} must be a positive integer (px) or None; got {value!r}"
                )
        _positive(self.fps, "fps", allow_none=True)
        if self.exposure is not None and (
            isinstance(self.exposure, bool)
            or not isinstance(self.exposure, int | float)
            or not math.isfinite(self.exposure)
        ):
            raise ValueError(
                f"CameraSettings.exposure must be a finite number or None; got {self.exposure!r}"
            )
        _positive(self.stale_after_s, "stale_after_s")
        _positive(self.reconnect_interval_s, "reconnect_interval_s")
        _positive(self.reconnect_after_s, "reconnect_after_s")
        if self.reconnect_after_s < self.stale_after_s:
            raise ValueError(
                "CameraSettings.reconnect_after_s must be ≥ stale_after_s "
                f"({self.reconnect_after_s} < {self.stale_after_s})"
            )
        if (
            isinstance(self.frozen_after, bool)
            or not isinstance(self.frozen_after, int)
            or self.frozen_after < 2
        ):
            raise ValueError(
                f"CameraSettings.frozen_after must be an integer ≥ 2; got {self.frozen_after!r}"
            )
        for name in ("loop", "realtime"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"CameraSettings.{name} must be a bool; got {getattr(self, name)!r}"
                )

    @property
    def kind(self) -> SourceKind:
        """What the source is: a device (index or /dev path), a file, or a URL."""
        return _source_kind(self.source)
