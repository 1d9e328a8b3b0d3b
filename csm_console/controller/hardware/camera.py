"""What the rig reads from a camera: the :class:`Camera` protocol, its :class:`Frame`
and its :class:`CameraStatus` (implemented by
:class:`~csm_console.controller.hardware.opencv_camera.OpenCVCamera` and
:class:`~csm_console.controller.hardware.basler_camera.BaslerCamera`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, TypedDict

import numpy as np
from numpy.typing import NDArray

__all__ = ["Camera", "CameraStatus", "Frame"]

UInt8Array = NDArray[np.uint8]


@dataclass(frozen=True, eq=False)
class Frame:
    """One frame from one camera (compared by identity: it holds an array).

    Attributes:
        image: 8-bit monochrome image, shape (height, width), uint8, read-only.
        t: capture time, ``time.monotonic()`` right after ``grab()`` returned, s (the
            exposure happened earlier by the camera's transport latency). In a realtime
            file replay: when the frame was due (decoded ahead, then released on time).
        seq: frame number since the camera was created, from 0 (gaps = frames dropped
            before you fetched them; it keeps counting across reconnects and loops).
        source_t: the source's own timestamp, s, or None: for a file with a timestamps
            sidecar the recorded capture time ``t``, otherwise ``CAP_PROP_POS_MSEC``/1000
            (position in a file; a driver timestamp for some devices).
    """

    image: UInt8Array
    t: float
    seq: int
    source_t: float | None = None


class CameraStatus(TypedDict):
    """A camera's health, as ``OpenCVCamera.status()`` reports it."""

    source: str
    connected: bool
    """The source is open (and, for a blocked reader, not yet given up on)."""
    ok: bool
    """Connected, with a fresh and changing newest frame: safe to use."""
    fps: float | None
    """Measured frame rate over the last frames, Hz (None before two frames)."""
    frames: int
    """Frames delivered since creation."""
    dropped: int
    """Frames replaced by a newer one before any caller fetched them, and frames a
    realtime file replay skipped to stay on schedule."""
    failed_reads: int
    """grab()/retrieve() calls that failed or returned an unusable image."""
    stale: bool
    """No frame yet, or the newest is older than ``stale_after_s``."""
    frozen: bool
    """The last ``frozen_after`` frames were identical."""
    reconnects: int
    """Successful re-opens after the first connection (not counting file loops)."""
    stale_events: int
    """Times the watchdog saw the camera go stale."""
    loops: int
    """Times a file replay started again from the beginning."""
    ended: bool
    """A file replay (without ``loop``) reached its end."""
    last_error: str | None
    """The most recent error (kept after recovery: ``ok`` tells the current state)."""
    age_s: float | None
    """Age of the newest frame, s (None before the first)."""
    width: int | None
    height: int | None
    warnings: list[str]
    """Settings the source did not take (exposure, frame size)."""


class Camera(Protocol):
    """What the control loop needs from a camera (OpenCVCamera, or a simulated one)."""

    def latest(self) -> Frame | None:
        """The newest frame (possibly stale: check ``status()`` or ``Frame.t``)."""
        ...

    def wait_frame(self, after_seq: int = -1, timeout: float = 1.0) -> Frame | None:
        """The newest frame with ``seq > after_seq``, waiting up to ``timeout`` s for
        one; None on timeout or once closed."""
        ...

    def status(self) -> CameraStatus:
        """Connection and freshness (never blocks on the camera)."""
        ...

    def close(self) -> None:
        """Stop reading and release the source."""
        ...
