"""Basler cameras through pypylon's camera emulation (PYLON_CAMEMU, offline). Skipped
when the optional extra is not installed (``pip install -e '.[basler]'``)."""

from __future__ import annotations

import os

os.environ.setdefault("PYLON_CAMEMU", "2")  # before pypylon is imported

import time

import numpy as np
import pytest

from csm_console.controller.hardware.basler_camera import BaslerCamera, BaslerSettings, TickClock
from tests.controller.hardware.conftest import wait_for

# the optional extra [basler]: `make test` installs it, and CI must run these tests
pylon = pytest.importorskip("pypylon.pylon") if os.environ.get("CI") != "true" else None
if pylon is None:
    from pypylon import pylon


def test_the_emulator_offers_two_cameras() -> None:
    devices = pylon.TlFactory.GetInstance().EnumerateDevices()
    assert [d.GetModelName() for d in devices][:2] == ["Emulation", "Emulation"]


def test_configure_and_grab_with_counters() -> None:
    settings = BaslerSettings(
        serial_number="0815-0001",
        width=320,
        height=240,
        offset_x=16,
        offset_y=8,
        exposure_us=2000.0,
        gain_db=3.0,
        fps=50.0,
    )
    with BaslerCamera(settings) as cam:
        first = cam.wait_frame(timeout=5.0)
        assert first is not None and first.image.shape == (240, 320)
        assert first.image.dtype == np.uint8 and not first.image.flags.writeable
        assert wait_for(lambda: cam.status()["frames"] >= 20, 5.0) is not None
        st = cam.status()
        assert st["ok"] and st["connected"] and not st["frozen"] and st["warnings"] == []
        assert st["model"] == "Emulation" and st["serial_number"] == "0815-0001"
        assert st["fps"] is not None and 35 < st["fps"] < 60
        camera = cam._camera
        assert camera.ExposureTime.Value == 2000.0 and camera.Gain.Value == pytest.approx(
            3.0, abs=0.01
        )
        assert (camera.OffsetX.Value, camera.OffsetY.Value) == (16, 8)
        # nobody took the frames: each replaced one is counted, with the block-id gaps
        time.sleep(0.3)
        assert cam.status()["dropped"] > 5
        frames = [cam.wait_frame(f.seq, 1.0) for f in [cam.latest()] * 1 if f is not None]
        assert frames and frames[0] is not None and frames[0].t <= time.monotonic()


def test_hardware_trigger_waits_for_the_line() -> None:
    settings = BaslerSettings(
        serial_number="0815-0000", trigger="hardware", trigger_line="Line1", stale_after_s=0.2
    )
    with BaslerCamera(settings) as cam:
        assert wait_for(lambda: cam._camera is not None and cam._camera.IsGrabbing(), 5.0)
        camera = cam._camera
        assert camera.TriggerMode.Value == "On" and camera.TriggerSource.Value == "Line1"
        assert camera.TriggerActivation.Value == "RisingEdge"
        time.sleep(0.3)
        assert cam.status()["frames"] == 0 and cam.status()["stale"]  # no edge, no frame


def test_reconnects_after_the_device_goes_away() -> None:
    with BaslerCamera(BaslerSettings(serial_number="0815-0000", fps=30.0)) as cam:
        assert cam.wait_frame(timeout=5.0) is not None
        cam.simulate_removal()
        assert wait_for(lambda: cam.status()["reconnects"] >= 1, 5.0) is not None
        seq = cam.status()["frames"]
        assert cam.wait_frame(seq, timeout=5.0) is not None  # frames again, no restart
        assert cam.status()["device_removals"] >= 1


def test_a_missing_camera_is_reported_and_retried() -> None:
    with BaslerCamera(BaslerSettings(serial_number="nope", reconnect_interval_s=0.05)) as cam:
        assert wait_for(lambda: cam.status()["last_error"] is not None, 5.0) is not None
        st = cam.status()
        assert not st["connected"] and "not found" in (st["last_error"] or "")


def test_tick_clock_offset_and_drift() -> None:
    clock = TickClock()
    rng = np.random.default_rng(0)
    for k in range(200):
        tick = k * 0.02
        host = 100.0 + tick * (1 + 50e-6) + 0.001 + rng.exponential(0.002)
        t = clock.update(tick, host)
    assert t <= host
    assert clock.offset_s == pytest.approx(100.001, abs=0.001)
    assert clock.drift == pytest.approx(50e-6, abs=20e-6)


def render_scene_frames(folder, n: int = 4):  # type: ignore[no-untyped-def]
    """PNG files of the simulated scene at ``n`` robot poses, one folder per camera, and
    the detector's centroids on the renderer's own images: {camera: [(disc, ring), …]}."""
    import cv2

    from csm_console.controller.sim.rig import RigConfig, SimRig
    from csm_console.controller.sim.scenes import StaticScene
    from csm_console.controller.vision.detector import MarkerDetector

    config = RigConfig()
    rig = SimRig(
        config,
        true_robot=SimRig.draw_robot(config, 0),
        noise_seed=1,
        scene=StaticScene(position=(30.0, -20.0, -400.0)),
    )
    detector = MarkerDetector()
    centroids: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {0: [], 1: []}
    t = 0.1
    for k in range(n):
        rig.robot.command([0.3, -0.2, 0.1 * k], t)
        t += 0.25
        rig.advance_to(t + 0.05)
        obs = rig.capture(t)
        for c, frame in enumerate(obs.frames):
            (folder / f"cam{c}").mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(folder / f"cam{c}" / f"{k:03d}.png"), frame)
            d = detector.detect(frame, None)
            assert d.disc.uv is not None and d.ring.uv is not None
            centroids[c].append((d.disc.uv, d.ring.uv))
    return centroids


def test_rendered_frames_through_the_emulator_keep_their_centroids(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Frames of the simulated scene fed through pylon's image-file emulation: the
    detector's centroids on the grabbed frames equal those on the renderer's images."""
    from csm_console.controller.vision.detector import MarkerDetector

    truth = render_scene_frames(tmp_path)
    detector = MarkerDetector()
    worst = 0.0
    for c, serial in enumerate(("0815-0000", "0815-0001")):
        settings = BaslerSettings(
            serial_number=serial,
            width=640,
            height=480,
            fps=20.0,
            emulator_images=str(tmp_path / f"cam{c}"),
        )
        with BaslerCamera(settings) as cam:
            seq, seen, matched = -1, 0, set()
            while seen < 8:
                frame = cam.wait_frame(seq, 5.0)
                assert frame is not None and frame.image.shape == (480, 640)
                seq = frame.seq
                d = detector.detect(frame.image, None)
                assert d.disc.uv is not None and d.ring.uv is not None
                # the emulator cycles through the folder: compare with the nearest
                diffs = [
                    max(
                        float(np.max(np.abs(d.disc.uv - disc))),
                        float(np.max(np.abs(d.ring.uv - ring))),
                    )
                    for disc, ring in truth[c]
                ]
                diff = min(diffs)
                matched.add(diffs.index(diff))
                worst = max(worst, diff)
                seen += 1
            assert cam.status()["warnings"] == []
            assert len(matched) >= 2  # several of the rendered poses came through
    print(f"\ncentroid difference through the pylon emulator: {worst:.4f} px")
    assert worst <= 0.05
