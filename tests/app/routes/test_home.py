"""The console's Home on a rig whose drives home themselves: the firmware emulator on a
pty (a rig file like docs/rig-emulator.toml, its robot parked low in the workspace, so
that homing takes seconds). Refused with the firmware's reason while the drives are off;
with them on, the joints go to their endstops and come back homed, the status says
homing meanwhile, and the zero is the rig file's endstop angles."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient

from csm_console.app.main import create_app
from tests.app.conftest import console_settings, operator_client, wait_for

ENDSTOPS = (1.71, 1.68, 1.70)  # the rig file's encoder angles at the endstops, rad
RIG = f"""
[rig]
kind = "emulator"

[robot]
endstop_angles_rad = {list(ENDSTOPS)}

[sim]
profile = "paper"
robot_seed = 0
home_mm = [0.0, 0.0, -440.0]
"""


def status(client: TestClient) -> dict:
    r = client.get("/api/status")
    assert r.status_code == 200, r.text
    return r.json()


def test_home_on_the_emulator_rig(tmp_path: Path) -> None:
    rig_file = tmp_path / "rig.toml"
    rig_file.write_text(RIG)
    with operator_client(
        create_app(console_settings(tmp_path / "data", rig_file=rig_file))
    ) as client:
        st = wait_for(lambda: (s := status(client))["state"] in ("idle", "no_preplan") and s, 10)
        assert st["jog"]["can_home"] and "home" not in st["refused"], st["refused"]
        r = client.post("/api/home")  # the drives are off: the firmware refuses
        assert r.status_code == 409 and "drives are disabled" in r.json()["detail"], r.text
        assert not status(client)["jog"]["homing"]

        assert client.post("/api/drives", json={"enabled": True}).status_code == 200
        r = client.post("/api/home")
        assert r.status_code == 200, r.text
        # the loop's state follows the homing flag at its next cycle
        st = wait_for(
            lambda: (s := status(client))["jog"]["homing"] and s["state"] == "homing" and s, 2
        )
        assert "jog" in st["refused"]
        assert client.post("/api/home").status_code == 409  # once
        st = wait_for(lambda: not (s := status(client))["jog"]["homing"] and s, 30, 0.1)
        serial = st["rig"]["hardware"]["serial"]
        assert serial["homed"] and serial["enabled"] and serial["fault"] is None, serial
        assert st["fault"] is None and not st["stopped"], st
        with client.websocket_connect("/ws/telemetry") as ws:  # the encoders, as read
            theta = np.array(ws.receive_json()["theta"])
        # homed: each joint waits 0.15 rad below its endstop, in the rig file's angles
        # (the emulated servo's lag overshoots by ω·τ ≈ 8 mrad)
        np.testing.assert_allclose(theta, np.array(ENDSTOPS) - 0.15 - 0.005, atol=0.01)
        # the drives off: homed stays, the robot at rest
        assert client.post("/api/drives", json={"enabled": False}).status_code == 200
