"""Basler (GenICam) cameras through Basler's pypylon — an optional dependency
(``pip install 'csm-console[basler]'``); importing this module does not import pypylon.

:class:`BaslerCamera` implements the :class:`~csm_console.controller.hardware.camera.Camera`
protocol: a grab thread opens the camera by serial number or user-defined name,
configures it (ROI, exposure, gain, frame rate, free run or hardware trigger on a line and
an edge, Mono8), grabs with the latest-image-only strategy and publishes each frame with

* a host time converted from the camera's own tick: the offset host − camera is the
  smallest seen over the last frames (transport latency only adds to it), and its drift
  (s/s, from a line fitted through the offsets) is reported;
* dropped frames counted from gaps in the block IDs (and frames replaced before any
  caller took them);
* stale (no new frame for ``stale_after_s``) and frozen (identical frames) detection;
* device removal: the camera is closed and opened again every ``reconnect_interval_s``
  without a restart.

Basler's camera emulation (``PYLON_CAMEMU=2`` in the environment before pypylon is
imported) offers two emulated devices that grab offline; its time stamps are 0, in which
case frames are stamped with the host's time of arrival.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from csm_console.controller.hardware.camera import CameraStatus, Frame
from csm_console.controller.math.validation import require_numbers

__all__ = ["BaslerCamera", "BaslerSettings", "BaslerStatus", "TickClock"]

log = logging.getLogger(__name__)

_FROZEN_STRIDE = 8


@dataclass(frozen=True)
class BaslerSettings:
    """How to find and configure one Basler camera.

    Attributes:
        serial_number: the camera's serial number; or
        user_name: its user-defined name (DeviceUserID); neither: the first camera found.
        width, height: the region of interest, px (None: the camera's current size).
        offset_x, offset_y: the ROI's top-left corner, px.
        exposure_us: ExposureTime, µs (None: leave it).
        gain_db: Gain, dB (None: leave it).
        fps: AcquisitionFrameRate, Hz, in free run (None: as fast as it goes).
        trigger: "free" (free run) or "hardware" (FrameStart on ``trigger_line``).
        trigger_line: the input line of a hardware trigger, e.g. "Line1".
        trigger_edge: "RisingEdge" or "FallingEdge".
        tick_hz: the camera's time-stamp tick rate (1 GHz on ace 2 / USB3 cameras).
        stale_after_s: no new frame for this long = stale, s.
        frozen_after: this many identical frames in a row = frozen.
        reconnect_interval_s: pause between attempts to open a missing camera, s.
        grab_timeout_s: longest wait for one frame, s.
        emulator_images: pylon's camera emulation only: an image file or a folder of
            them that the emulated camera delivers (ImageFilename, ImageFileMode On)
            instead of its test pattern.
    """

    serial_number: str | None = None
    user_name: str | None = None
    width: int | None = None
    height: int | None = None
    offset_x: int = 0
    offset_y: int = 0
    exposure_us: float | None = None
    gain_db: float | None = None
    fps: float | None = None
    trigger: Literal["free", "hardware"] = "free"
    trigger_line: str = "Line1"
    trigger_edge: Literal["RisingEdge", "FallingEdge"] = "RisingEdge"
    tick_hz: float = 1e9
    stale_after_s: float = 0.25
    frozen_after: int = 30
    reconnect_interval_s: float = 0.5
    grab_timeout_s: float = 0.2
    emulator_images: str | None = None

    def __post_init__(self) -> None:
        require_numbers(
            self,
            positive=("tick_hz", "stale_after_s", "reconnect_interval_s", "grab_timeout_s"),
            non_negative=("offset_x", "offset_y"),
        )
        for name in ("width", "height", "exposure_us", "fps"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"BaslerSettings.{name} must be positive; got {value!r}")
        if self.gain_db is not None and not math.isfinite(self.gain_db):
            raise ValueError(f"BaslerSettings.gain_db must be finite; got {self.gain_db!r}")
        if self.serial_number and self.user_name:
            raise ValueError("BaslerSettings: give serial_number or user_name, not both")
        if self.trigger not in ("free", "hardware"):
            raise ValueError(f"BaslerSettings.trigger must be free or hardware; got {self.trigger}")
        if self.frozen_after < 2:
            raise ValueError("BaslerSettings.frozen_after must be at least 2")

    @property
    def label(self) -> str:
        return self.serial_number or self.user_name or "first Basler camera"


class TickClock:
    """Camera tick → host time: host = tick + offset, with the offset the smallest
    (host arrival − tick) over the last ``window`` frames, and its drift.

    Pure bookkeeping, no pypylon: ``update(tick_s, host_s)`` per frame.
    """

    def __init__(self, window: int = 300) -> None:
        self._pairs: deque[tuple[float, float]] = deque(maxlen=window)

    def update(self, tick_s: float, host_s: float) -> float:
        """Record a frame's tick (s) and arrival (host s); return its host time, s."""
        self._pairs.append((tick_s, host_s - tick_s))
        return tick_s + self.offset_s

    @property
    def offset_s(self) -> float:
        """host − camera time, s (the lower envelope of the arrival offsets)."""
        return min(off for _, off in self._pairs) if self._pairs else math.nan

    @property
    def drift(self) -> float | None:
        """How fast the offset changes, s/s (host clock vs camera clock), from a line
        through the offsets; None with fewer than 10 frames."""
        if len(self._pairs) < 10:
            return None
        t, off = np.asarray(self._pairs).T
        if t[-1] - t[0] <= 0:
            return None
        return float(np.polyfit(t - t[0], off, 1)[0])

    def reset(self) -> None:
        self._pairs.clear()


class BaslerStatus(CameraStatus):
    """:class:`CameraStatus` plus the Basler camera's own counters."""

    model: str | None
    serial_number: str | None
    block_id_gaps: int
    """Frames the camera produced that never reached the host (gaps in the block IDs)."""
    device_removals: int
    timestamp_offset_s: float | None
    """host − camera clock, s (None without device time stamps)."""
    timestamp_drift: float | None
    """The offset's drift, s/s."""


def _import_pylon() -> Any:
    try:
        from pypylon import pylon
    except ImportError as exc:  # the optional extra is not installed
        raise RuntimeError(
            "Basler cameras need pypylon: pip install 'csm-console[basler]'"
        ) from exc
    return pylon


class BaslerCamera:
    """One Basler camera read by its own grab thread (module docstring).

    Args:
        settings: which camera and how to configure it.
        pylon: the ``pypylon.pylon`` module (tests); imported at :meth:`start` by default.
        name: for thread names and messages.
    """

    def __init__(
        self, settings: BaslerSettings, *, pylon: Any = None, name: str | None = None
    ) -> None:
        self.settings = settings
        self.name = name or f"basler[{settings.label}]"
        self._pylon = pylon
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._camera: Any = None
        self._clock = TickClock()
        # guarded by _cond
        self._latest: Frame | None = None
        self._taken = False
        self._seq = 0
        self._times: deque[float] = deque(maxlen=30)
        self._prev_sub: np.ndarray[Any, Any] | None = None
        self._identical = 0
        self._connected = False
        self._ever_connected = False
        self._dropped = 0
        self._gaps = 0
        self._failed = 0
        self._reconnects = 0
        self._removals = 0
        self._last_block: int | None = None
        self._last_error: str | None = None
        self._warnings: list[str] = []
        self._size: tuple[int, int] | None = None
        self._model: str | None = None
        self._serial: str | None = None
        self._has_ticks = False

    # -- public API ---------------------------------------------------------------------

    def start(self) -> None:
        """Start the grab thread (idempotent; opening happens in it).

        Raises:
            RuntimeError: pypylon is not installed.
        """
        if self._thread is not None:
            return
        if self._pylon is None:
            self._pylon = _import_pylon()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-grab", daemon=True)
        self._thread.start()

    def latest(self) -> Frame | None:
        with self._cond:
            if self._latest is not None:
                self._taken = True
            return self._latest

    def wait_frame(self, after_seq: int = -1, timeout: float = 1.0) -> Frame | None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._latest is None or self._latest.seq <= after_seq:
                left = deadline - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    return None
                self._cond.wait(left)
            self._taken = True
            return self._latest

    def status(self) -> BaslerStatus:
        now = time.monotonic()
        s = self.settings
        with self._cond:
            frame = self._latest
            age = None if frame is None else now - frame.t
            stale = age is None or age > s.stale_after_s
            frozen = self._identical >= s.frozen_after
            times = self._times
            fps = None
            if len(times) >= 2 and times[-1] > times[0]:
                fps = (len(times) - 1) / (times[-1] - times[0])
            return BaslerStatus(
                source=f"basler:{s.label}",
                connected=self._connected,
                ok=self._connected and not stale and not frozen,
                fps=fps,
                frames=self._seq,
                dropped=self._dropped + self._gaps,
                failed_reads=self._failed,
                stale=stale,
                frozen=frozen,
                reconnects=self._reconnects,
                stale_events=0,
                loops=0,
                ended=False,
                last_error=self._last_error,
                age_s=age,
                width=None if self._size is None else self._size[1],
                height=None if self._size is None else self._size[0],
                warnings=list(self._warnings),
                model=self._model,
                serial_number=self._serial,
                block_id_gaps=self._gaps,
                device_removals=self._removals,
                timestamp_offset_s=self._clock.offset_s if self._has_ticks else None,
                timestamp_drift=self._clock.drift if self._has_ticks else None,
            )

    def close(self, timeout: float = 2.0) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self._thread = None

    def __enter__(self) -> BaslerCamera:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def simulate_removal(self) -> None:
        """Tests: close the device under the grab thread, as an unplugged cable does."""
        camera = self._camera
        if camera is not None:
            camera.Close()

    # -- the grab thread ----------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                camera = self._open()
            except Exception as exc:  # pylon raises its own RuntimeError subclasses
                self._error(f"cannot open {self.settings.label}: {exc}")
                self._stop.wait(self.settings.reconnect_interval_s)
                continue
            self._camera = camera
            try:
                self._grab(camera)
            except Exception as exc:
                self._error(f"grabbing failed: {exc}")
            finally:
                with self._cond:
                    self._connected = False
                self._camera = None
                try:
                    camera.StopGrabbing()
                    camera.Close()
                    camera.DestroyDevice()
                except Exception as exc:  # a removed device fails to close
                    log.debug("%s: closing failed: %s", self.name, exc)
            if not self._stop.is_set():
                with self._cond:
                    self._removals += 1
                self._stop.wait(self.settings.reconnect_interval_s)

    def _error(self, message: str) -> None:
        with self._cond:
            self._last_error = message
        log.warning("%s: %s", self.name, message)

    def _open(self) -> Any:
        pylon = self._pylon
        s = self.settings
        factory = pylon.TlFactory.GetInstance()
        devices = list(factory.EnumerateDevices())
        for d in devices:
            if s.serial_number and d.GetSerialNumber() != s.serial_number:
                continue
            if s.user_name and d.GetUserDefinedName() != s.user_name:
                continue
            break
        else:
            raise RuntimeError(f"not found among {len(devices)} Basler camera(s)")
        camera = pylon.InstantCamera(factory.CreateDevice(d))
        camera.Open()
        warnings = self._configure(camera)
        camera.StartGrabbing(pylon.GrabStrategy_LatestImageOnly)
        with self._cond:
            self._warnings = warnings
            self._model, self._serial = d.GetModelName(), d.GetSerialNumber()
            if self._ever_connected:
                self._reconnects += 1
            self._ever_connected = True
            self._last_block = None
        self._clock.reset()
        return camera

    def _configure(self, camera: Any) -> list[str]:
        """Apply the settings; the ones the camera refuses become warnings."""
        s = self.settings
        warnings: list[str] = []

        def put(node: str, value: object) -> bool:
            try:
                getattr(camera, node).Value = value
                return True
            except Exception as exc:  # not available / not writable / out of range
                warnings.append(f"{node} = {value!r} not taken: {exc}".splitlines()[0])
                return False

        put("PixelFormat", "Mono8")
        if s.width is not None or s.height is not None:
            put("OffsetX", 0)
            put("OffsetY", 0)
            if s.width is not None:
                put("Width", s.width)
            if s.height is not None:
                put("Height", s.height)
        put("OffsetX", s.offset_x)
        put("OffsetY", s.offset_y)
        if s.exposure_us is not None:
            put("ExposureTime", s.exposure_us)
        if s.gain_db is not None:
            put("Gain", s.gain_db)
        if s.emulator_images is not None:
            put("TestImageSelector", "Off")
            put("ImageFilename", s.emulator_images)
            put("ImageFileMode", "On")
        put("TriggerSelector", "FrameStart")
        if s.trigger == "hardware":
            put("TriggerSource", s.trigger_line)
            put("TriggerActivation", s.trigger_edge)
            put("TriggerMode", "On")
        else:
            put("TriggerMode", "Off")
            if s.fps is not None and put("AcquisitionFrameRateEnable", True):
                put("AcquisitionFrameRate", s.fps)
        return warnings

    def _grab(self, camera: Any) -> None:
        pylon = self._pylon
        timeout_ms = max(1, round(self.settings.grab_timeout_s * 1000))
        while not self._stop.is_set():
            if camera.IsCameraDeviceRemoved() or not camera.IsGrabbing():
                raise RuntimeError("the camera was removed")
            result = camera.RetrieveResult(timeout_ms, pylon.TimeoutHandling_Return)
            if result is None or not result.IsValid():
                continue  # timeout: the watchdog's stale flag tells
            try:
                if not result.GrabSucceeded():
                    with self._cond:
                        self._failed += 1
                        self._last_error = f"grab failed: {result.GetErrorDescription()}"
                    continue
                image = np.array(result.GetArray(), dtype=np.uint8, copy=True)
                block, tick = int(result.BlockID), int(result.TimeStamp)
            finally:
                result.Release()
            self._publish(image, block, tick, time.monotonic())

    def _publish(self, image: np.ndarray[Any, Any], block: int, tick: int, host: float) -> None:
        s = self.settings
        if tick > 0:
            # exposure start on the camera's clock → host; Frame.t is the end of the
            # exposure (the rig subtracts half an exposure for its middle)
            exposure_s = (s.exposure_us or 0.0) * 1e-6
            t = self._clock.update(tick / s.tick_hz, host) + exposure_s
            source_t: float | None = tick / s.tick_hz
            self._has_ticks = True
        else:  # no device time stamps (the emulator): the arrival time
            t, source_t = host, None
        image.setflags(write=False)
        sub = image[::_FROZEN_STRIDE, ::_FROZEN_STRIDE]
        with self._cond:
            if self._last_block is not None and block > self._last_block + 1:
                self._gaps += block - self._last_block - 1
            self._last_block = block
            prev = self._prev_sub
            same = prev is not None and prev.shape == sub.shape and np.array_equal(prev, sub)
            self._identical = self._identical + 1 if same else 1
            self._prev_sub = sub.copy()
            if self._latest is not None and not self._taken:
                self._dropped += 1
            self._size = (int(image.shape[0]), int(image.shape[1]))
            self._latest = Frame(image=image, t=min(t, host), seq=self._seq, source_t=source_t)
            self._taken = False
            self._seq += 1
            self._times.append(host)
            self._connected = True
            self._cond.notify_all()
