"""OpenCV camera capture (csm_console.controller.hardware.opencv_camera): record frames rendered by
the simulated rig, replay them through OpenCVCamera and detect the markers; stale,
blocked, failing and frozen sources through an injected fake VideoCapture; settings."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from csm_console.controller.hardware.opencv_camera import (
    Camera,
    CameraSettings,
    Frame,
    OpenCVCamera,
    VideoRecorder,
    read_timestamps,
    sidecar_path,
)
from csm_console.controller.sim.rig import RigConfig, SimRig
from csm_console.controller.sim.scenes import ConveyorScene
from csm_console.controller.vision.detector import FrameDetections, MarkerDetector
from tests.controller.hardware.conftest import wait_for

N_FRAMES = 60
PERIOD_S = 0.025  # the recording's frame interval (40 Hz), s


def _collect(cam: OpenCVCamera, n: int, timeout: float = 1.0) -> list[Frame]:
    """Every frame the camera delivers (by wait_frame) until ``n`` or a timeout."""
    frames: list[Frame] = []
    seq = -1
    while len(frames) < n:
        frame = cam.wait_frame(seq, timeout=timeout)
        if frame is None:
            break
        frames.append(frame)
        seq = frame.seq
    return frames


# --------------------------------------------------------------- recorded sim run


@dataclass
class Recording:
    frames: list[NDArray[np.uint8]]
    times: list[float]  # mid-exposure sim times, s
    detections: list[FrameDetections]


@pytest.fixture(scope="module")
def recording() -> Recording:
    """60 frames of camera 0 of the simulated rig: the robot moving (constant joint
    velocities) and the target riding the conveyor."""
    config = RigConfig(period_s=PERIOD_S)
    rig = SimRig(
        config,
        true_robot=SimRig.draw_robot(config, 0),
        noise_seed=1,
        scene=ConveyorScene(speed=100.0),
    )
    rig.command(np.array([0.15, -0.1, 0.05]), 0.0)
    frames, times = [], []
    for i in range(N_FRAMES):
        t = i * PERIOD_S
        rig.advance_to(t + config.exposure_s + 1e-3)
        obs = rig.capture(t)
        frames.append(obs.frames[0])
        times.append(obs.frame_times[0])
    detector = MarkerDetector()
    detections = [detector.detect(f) for f in frames]
    assert all(d.disc.found and d.ring.found for d in detections)
    return Recording(frames, times, detections)


def _record(
    rec: Recording,
    path: Path,
    fourcc: str | None = "MJPG",
    n: int = N_FRAMES,
    slowdown: float = 1.0,
) -> str:
    """Record the first ``n`` frames, their times stretched by ``slowdown``."""
    with VideoRecorder(path, 1.0 / (PERIOD_S * slowdown), fourcc=fourcc) as recorder:
        for image, t in zip(rec.frames[:n], rec.times[:n], strict=True):
            recorder.write(image, t * slowdown)
    assert recorder.frames == n and recorder.source is not None
    return recorder.source


def test_mjpg_replay_detects_markers_with_original_timing(
    recording: Recording, tmp_path: Path
) -> None:
    source = _record(recording, tmp_path / "run.avi")
    assert source == str(tmp_path / "run.avi")  # MJPG/AVI opens in opencv-python-headless
    t_side, _ = read_timestamps(sidecar_path(source))
    assert t_side == recording.times

    cam = OpenCVCamera(CameraSettings(source, realtime=True))
    cam.start()
    try:
        frames = _collect(cam, N_FRAMES)
        assert wait_for(lambda: cam.status()["ended"], 1.0) is not None
        status = cam.status()
    finally:
        cam.close()
    # Every frame is delivered, or counted as skipped by a replay that fell behind (on a
    # loaded machine); unloaded, all 60 arrive.
    assert len(frames) + status["dropped"] == N_FRAMES and len(frames) >= 0.8 * N_FRAMES, status
    assert status["ended"] and not status["connected"] and status["last_error"] is None

    ts = np.array([f.t for f in frames])
    seqs = np.array([f.seq for f in frames])
    assert np.all(np.diff(ts) > 0) and np.all(np.diff(seqs) > 0)
    # Realtime pacing reproduces the recorded intervals.
    src = np.array([f.source_t for f in frames], dtype=np.float64)
    assert np.all(np.diff(src) > 0)
    assert (ts[-1] - ts[0]) / (src[-1] - src[0]) == pytest.approx(1.0, abs=0.05)
    assert np.median(np.abs(np.diff(ts) - np.diff(src))) < 0.004

    detector = MarkerDetector()
    errors = []
    for frame in frames:
        assert frame.image.dtype == np.uint8 and frame.image.shape == (480, 640)
        i = recording.times.index(float(frame.source_t or math.nan))
        replayed, original = detector.detect(frame.image), recording.detections[i]
        assert replayed.disc.uv is not None and replayed.ring.uv is not None
        assert original.disc.uv is not None and original.ring.uv is not None
        errors.append(float(np.linalg.norm(replayed.disc.uv - original.disc.uv)))
        errors.append(float(np.linalg.norm(replayed.ring.uv - original.ring.uv)))
    print(f"\nreplayed through the codec: max centroid shift {max(errors):.3f} px")
    assert max(errors) < 0.5, f"max centroid shift {max(errors):.3f} px"


def test_replay_as_fast_as_read(recording: Recording, tmp_path: Path) -> None:
    source = _record(recording, tmp_path / "run.avi")
    cam = OpenCVCamera(CameraSettings(source, realtime=False))
    t0 = time.monotonic()
    cam.start()
    try:
        assert wait_for(lambda: cam.status()["ended"], timeout=5.0) is not None
        elapsed = time.monotonic() - t0
        status = cam.status()
    finally:
        cam.close()
    assert status["frames"] == N_FRAMES
    assert elapsed < 0.5 * N_FRAMES * PERIOD_S


def test_png_sequence_is_lossless_and_loops(recording: Recording, tmp_path: Path) -> None:
    # At 20 Hz: decoding a 640×480 PNG takes ~20 ms on a slow core.
    n, slowdown = 10, 2.0
    period = PERIOD_S * slowdown
    source = _record(recording, tmp_path / "seq.avi", fourcc=None, n=n, slowdown=slowdown)
    assert source == str(tmp_path / "seq_frames" / "%06d.png")
    assert sidecar_path(source) == tmp_path / "seq_frames" / "timestamps.csv"
    cam = OpenCVCamera(CameraSettings(source, loop=True))
    cam.start()
    try:
        frames = _collect(cam, 2 * n + 2)
        status = cam.status()
    finally:
        cam.close()
    assert len(frames) == 2 * n + 2 and status["loops"] >= 2 and status["reconnects"] == 0
    times = [t * slowdown for t in recording.times]
    for frame in frames:
        i = times.index(float(frame.source_t or math.nan))
        np.testing.assert_array_equal(frame.image, recording.frames[i])
    ts = np.array([f.t for f in frames])
    assert np.all(np.diff(ts) > 0)
    # The loop keeps the pace, across the wrap as well.
    assert np.median(np.abs(np.diff(ts) - period)) < 0.004
    assert np.max(np.diff(ts)) < 2 * period
    assert (ts[-1] - ts[0]) / (len(ts) - 1) == pytest.approx(period, rel=0.05)


def test_recorder_falls_back_to_png_when_no_codec_opens(
    recording: Recording, tmp_path: Path
) -> None:
    with VideoRecorder(tmp_path / "x.avi", 20.0, fourcc="ZZZZ") as recorder:
        recorder.write(recording.frames[0], 1.0)
    assert recorder.kind == "png"
    assert (tmp_path / "x_frames" / "000000.png").exists()
    assert read_timestamps(tmp_path / "x_frames" / "timestamps.csv")[0] == [1.0]


def test_recorder_rejects_bad_frames(recording: Recording, tmp_path: Path) -> None:
    with VideoRecorder(tmp_path / "r.avi", 20.0) as recorder:
        recorder.write(recording.frames[0], 1.0)
        with pytest.raises(ValueError, match="strictly increasing"):
            recorder.write(recording.frames[1], 1.0)
        with pytest.raises(ValueError, match="uint8"):
            recorder.write(np.zeros((480, 640, 3), np.uint8), 2.0)
        with pytest.raises(ValueError, match="size changed"):
            recorder.write(np.zeros((48, 64), np.uint8), 2.0)
    with pytest.raises(RuntimeError, match="closed"):
        recorder.write(recording.frames[1], 2.0)
    with pytest.raises(ValueError, match="fps"):
        VideoRecorder(tmp_path / "r.avi", 0.0)
    with VideoRecorder(tmp_path / "p.avi", 20.0, fourcc=None) as png:
        png.write(recording.frames[0], 1.0)
    with pytest.raises(ValueError, match="already holds PNG frames"):
        VideoRecorder(tmp_path / "p.avi", 20.0, fourcc=None).write(recording.frames[0], 1.0)
    with pytest.raises(ValueError, match="folder"):
        VideoRecorder(tmp_path / "missing" / "r.avi", 20.0)


# ------------------------------------------------------- fake VideoCapture sources


class FakeSource:
    """A camera behind ``factory``: each open makes a capture that follows the current
    ``mode``: "ok" (new noise frame every ``period_s``), "fail" (grab returns False),
    "block" (grab blocks until ``unblock``); ``available`` False = opening fails;
    ``frozen`` = the same frame forever."""

    def __init__(self, period_s: float = 0.005) -> None:
        self.period_s = period_s
        self.mode = "ok"
        self.available = True
        self.frozen = False
        self.opens = 0
        self.unblock = threading.Event()
        self._rng = np.random.default_rng(0)
        self._still = self._rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)

    def factory(self, source: int | str) -> FakeCapture:
        self.opens += 1
        return FakeCapture(self)

    def image(self) -> NDArray[np.uint8]:
        if self.frozen:
            return self._still.copy()
        return self._rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)


class FakeCapture:
    def __init__(self, src: FakeSource) -> None:
        self.src = src
        self.opened = src.available
        self.released = False

    def isOpened(self) -> bool:
        return self.opened

    def grab(self) -> bool:
        if self.src.mode == "block":
            self.src.unblock.wait(10.0)
            return False
        time.sleep(self.src.period_s)
        return self.src.mode == "ok"

    def retrieve(self) -> tuple[bool, Any]:
        return True, self.src.image()

    def get(self, prop_id: int, /) -> float:
        return -1.0

    def set(self, prop_id: int, value: float, /) -> bool:
        return False

    def release(self) -> None:
        self.released = True


FAST: dict[str, Any] = {
    "stale_after_s": 0.1,
    "reconnect_after_s": 0.3,
    "reconnect_interval_s": 0.05,
}


@pytest.fixture
def fake() -> Iterator[FakeSource]:
    src = FakeSource()
    yield src
    src.unblock.set()  # let blocked reader threads finish


def _camera(fake: FakeSource, **kw: Any) -> OpenCVCamera:
    cam = OpenCVCamera(CameraSettings(0, **{**FAST, **kw}), capture_factory=fake.factory)
    cam.start()
    return cam


def test_fake_camera_delivers_mono_frames(fake: FakeSource) -> None:
    cam = _camera(fake)
    try:
        frame = cam.wait_frame(timeout=2.0)
        assert frame is not None and frame.image.shape == (48, 64) and frame.image.dtype == np.uint8
        assert not frame.image.flags.writeable
        assert cam.wait_frame(frame.seq, timeout=2.0) is not None
        assert wait_for(lambda: cam.status()["ok"], 2.0) is not None
        status = cam.status()
        assert status["fps"] is not None and 10 < status["fps"] < 250
        assert status["width"] == 64 and status["height"] == 48
        assert not status["stale"] and not status["frozen"] and status["reconnects"] == 0
        assert status["age_s"] is not None and status["age_s"] < 0.1
        camera: Camera = cam  # satisfies the Protocol the control loop takes
        assert camera.latest() is not None
    finally:
        cam.close()
    assert cam.wait_frame(10**9, timeout=1.0) is None  # closed: returns at once


def test_blocked_read_goes_stale_then_reconnects(fake: FakeSource) -> None:
    cam = _camera(fake)
    try:
        assert wait_for(lambda: cam.status()["ok"], 2.0) is not None
        fake.available = False  # unplugged: the read blocks, a reopen fails
        fake.mode = "block"
        t_block = time.monotonic()
        detect = wait_for(lambda: cam.status()["stale"], 1.0, step=0.001)
        assert detect is not None and detect < 0.1 + 0.05, detect
        before = cam.latest()
        assert before is not None
        time.sleep(0.35)  # past reconnect_after_s: the watchdog gave up on the reader
        status = cam.status()
        assert cam.latest() is before
        assert status["stale"] and not status["connected"] and not status["ok"]
        # The watchdog reported the blocked grab(), then the reopen failed (unplugged).
        assert "blocked" in (status["last_error"] or "") or "could not open" in (
            status["last_error"] or ""
        )
        assert status["stale_events"] >= 1 and status["age_s"] is not None
        assert status["age_s"] >= time.monotonic() - t_block - 0.05

        fake.available, fake.mode = True, "ok"  # plugged back in
        assert wait_for(lambda: cam.status()["ok"], 2.0) is not None
        after = cam.latest()
        assert after is not None and after.seq > before.seq and after.t > before.t
        assert cam.status()["reconnects"] >= 1
    finally:
        cam.close()


def test_failing_reads_go_stale_then_reconnect(fake: FakeSource) -> None:
    cam = _camera(fake)
    try:
        assert wait_for(lambda: cam.status()["ok"], 2.0) is not None
        opens = fake.opens
        fake.mode = "fail"  # read() returns False
        detect = wait_for(lambda: cam.status()["stale"], 1.0, step=0.001)
        assert detect is not None and detect < 0.1 + 0.05, detect
        seq = cam.latest()
        assert wait_for(lambda: fake.opens > opens, 1.0) is not None  # released and reopened
        assert cam.latest() is seq
        status = cam.status()
        assert status["failed_reads"] > 0 and "no frame" in (status["last_error"] or "")
        fake.mode = "ok"
        assert wait_for(lambda: cam.status()["ok"], 2.0) is not None
        assert cam.status()["reconnects"] >= 1
    finally:
        cam.close()


def test_frozen_source_is_reported(fake: FakeSource) -> None:
    cam = _camera(fake)
    try:
        assert wait_for(lambda: cam.status()["ok"], 2.0) is not None
        assert not cam.status()["frozen"]
        fake.frozen = True
        assert wait_for(lambda: cam.status()["frozen"], 1.0) is not None
        status = cam.status()
        assert not status["stale"] and status["connected"] and not status["ok"]
        fake.frozen = False
        assert wait_for(lambda: not cam.status()["frozen"], 1.0) is not None
    finally:
        cam.close()


def test_missing_file_reports_without_raising(tmp_path: Path) -> None:
    cam = OpenCVCamera(CameraSettings(str(tmp_path / "nope.avi"), reconnect_interval_s=0.05))
    cam.start()
    try:
        assert wait_for(lambda: cam.status()["last_error"] is not None, 2.0) is not None
        status = cam.status()
        assert not status["connected"] and status["stale"] and status["frames"] == 0
        assert "could not open" in (status["last_error"] or "")
        assert cam.latest() is None and cam.wait_frame(timeout=0.05) is None
    finally:
        t0 = time.monotonic()
        cam.close()
        assert time.monotonic() - t0 < 1.0


def test_backend_exception_is_reported_and_retried(fake: FakeSource) -> None:
    calls = {"n": 0}
    original = FakeCapture.set

    def flaky_set(self: FakeCapture, prop_id: int, value: float, /) -> bool:
        calls["n"] += 1
        if calls["n"] == 1:
            raise RuntimeError("driver hiccup")
        return original(self, prop_id, value)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(FakeCapture, "set", flaky_set)
        cam = _camera(fake)
        try:
            assert wait_for(lambda: cam.status()["ok"], 2.0) is not None
            assert "driver hiccup" in (cam.status()["last_error"] or "")
            assert fake.opens >= 2
        finally:
            cam.close()


def test_factory_exception_is_reported(fake: FakeSource) -> None:
    def broken(source: int | str) -> FakeCapture:
        raise OSError("device busy")

    cam = OpenCVCamera(CameraSettings(0, **FAST), capture_factory=broken)
    cam.start()
    try:
        assert wait_for(lambda: "device busy" in (cam.status()["last_error"] or ""), 1.0)
    finally:
        cam.close()


# ---------------------------------------------------------------------- settings


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"source": -1}, "index must be ≥ 0"),
        ({"source": ""}, "must not be empty"),
        ({"source": 1.5}, "source must be"),
        ({"source": True}, "source must be"),
        ({"width": 0}, "width"),
        ({"height": 480.0}, "height"),
        ({"fps": 0.0}, "fps"),
        ({"fps": math.nan}, "fps"),
        ({"exposure": math.inf}, "exposure"),
        ({"stale_after_s": 0.0}, "stale_after_s"),
        ({"stale_after_s": -1.0}, "stale_after_s"),
        ({"frozen_after": 1}, "frozen_after"),
        ({"frozen_after": 2.5}, "frozen_after"),
        ({"reconnect_interval_s": 0.0}, "reconnect_interval_s"),
        ({"stale_after_s": 0.5, "reconnect_after_s": 0.2}, "reconnect_after_s must be ≥"),
        ({"loop": "yes"}, "loop must be a bool"),
    ],
)
def test_bad_settings_are_refused(kwargs: dict[str, Any], message: str) -> None:
    kw = {"source": 0, **kwargs}
    with pytest.raises(ValueError, match=message):
        CameraSettings(**kw)


def test_source_kinds() -> None:
    assert CameraSettings("2").source == 2
    assert CameraSettings(0).kind == "device"
    assert CameraSettings("/dev/video0").kind == "device"
    assert CameraSettings("rtsp://10.0.0.2/stream").kind == "url"
    assert CameraSettings(Path("run.avi")).source == "run.avi"  # type: ignore[arg-type]
    assert CameraSettings("run.avi").kind == "file"
    with pytest.raises(ValueError, match="CameraSettings"):
        OpenCVCamera("run.avi")  # type: ignore[arg-type]


def test_device_settings_not_taken_are_warned(fake: FakeSource) -> None:
    cam = _camera(fake, width=640, height=480, exposure=50.0)
    try:
        assert cam.wait_frame(timeout=2.0) is not None
        warnings = " | ".join(cam.status()["warnings"])
    finally:
        cam.close()
    assert "exposure" in warnings and "640x480" in warnings
