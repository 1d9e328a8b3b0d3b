"""The console on a hardware rig of emulated devices: two Basler cameras through pylon's
camera emulation (delivering rendered frames of the simulated scene) and three Dynamixel
servos on the bus emulator, in detect-only mode (no pre-plan). Skipped without pypylon."""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

os.environ.setdefault("PYLON_CAMEMU", "2")  # before pypylon is imported

import cv2
import numpy as np
import pytest

from csm_console.app.main import create_app
from csm_console.controller.sim.dynamixel_bus import default_bus
from csm_console.controller.sim.dynamixel_servers import serve_pty
from tests.app.conftest import console_settings, operator_client, wait_for
from tests.controller.hardware.test_basler_camera import render_scene_frames

# the optional extra [basler]: `make test` installs it, and CI must run these tests
if os.environ.get("CI") != "true":
    pytest.importorskip("pypylon.pylon")


def test_detect_only_on_two_emulated_basler_cameras(tmp_path: Path) -> None:
    render_scene_frames(tmp_path / "frames")
    bus = serve_pty(default_bus())
    cameras = "".join(
        f"""
[[cameras]]
id = "{name}"
kind = "pylon"
serial_number = "{serial}"
width = 640
height = 480
fps = 25
emulator_images = "{tmp_path / "frames" / f"cam{c}"}"
"""
        for c, (name, serial) in enumerate((("left", "0815-0000"), ("right", "0815-0001")))
    )
    rig = tmp_path / "rig.toml"
    rig.write_text(
        f'[rig]\nkind = "hardware"\nperiod_s = 0.048\n\n'
        f'[robot]\nkind = "dynamixel"\nport = "{bus.slave_path}"\n{cameras}'
    )
    try:
        settings = console_settings(tmp_path / "data", rig_file=rig)
        with operator_client(create_app(settings)) as client:
            st = wait_for(
                lambda: (s := client.get("/api/status").json())["state"] == "idle" and s, 10
            )
            hw = st["rig"]["hardware"]
            assert st["rig"]["kind"] == "hardware" and hw["dynamixel"]["connected"]
            assert [c["model"] for c in hw["cameras"]] == ["Emulation", "Emulation"]
            assert all(c["ok"] for c in hw["cameras"])
            # both views stream, with the markers detected (a frame the loop already used
            # is blanked: a cycle now and then sees none)
            for c in (0, 1):
                with client.websocket_connect(f"/ws/camera/{c}") as ws:
                    found = 0
                    for _ in range(10):
                        data = ws.receive_bytes()
                        (n,) = struct.unpack(">I", data[:4])
                        meta = json.loads(data[4 : 4 + n])
                        image = cv2.imdecode(
                            np.frombuffer(data[4 + n :], np.uint8), cv2.IMREAD_GRAYSCALE
                        )
                        assert image.shape == (480, 640) and meta["camera"] == c
                        found += meta["disc"]["status"] == "found"
                    assert found >= 7, found
            with client.websocket_connect("/ws/telemetry") as ws:
                seen = np.zeros((2, 2))
                for _ in range(20):
                    msg = ws.receive_json()
                    for c, cam in enumerate(msg["cameras"]):
                        seen[c] += [
                            cam["disc"]["status"] == "found",
                            cam["ring"]["status"] == "found",
                        ]
                assert np.all(seen >= 14), seen
    finally:
        bus.close()
