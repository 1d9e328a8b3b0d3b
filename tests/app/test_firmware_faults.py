"""A fault the firmware latches by itself (not the host's STOP) is the console's fault
too: tracking ends, a running trial fails with it, and Reset clears it for good — on the
firmware emulator over a pty. (Before, the trial went on with a firmware that had
stopped the robot, and completed 200 mm off.)"""

from __future__ import annotations

import time
from pathlib import Path

from fastapi.testclient import TestClient

from csm_console.app.main import create_app
from csm_console.controller.hardware.protocol import FaultCode
from tests.app.conftest import console_settings, operator_client, save_preplan, wait_for

RIG_FILE = Path(__file__).resolve().parents[2] / "docs" / "rig-emulator.toml"


def status(client: TestClient) -> dict:
    st: dict = client.get("/api/status").json()
    return st


def test_a_firmware_fault_ends_the_trial_and_reset_clears_it(
    tmp_path: Path, sim_rig_and_preplan
) -> None:
    data = tmp_path / "data"
    save_preplan(data, sim_rig_and_preplan[2], "emulator-paper-seed0")
    with operator_client(create_app(console_settings(data, rig_file=RIG_FILE))) as client:
        wait_for(lambda: status(client)["state"] == "idle", 10)
        r = client.post("/api/trials", json={"protocol": "conveyor", "speed_mm_s": 70, "seed": 0})
        assert r.status_code == 202, r.text
        trial_id = r.json()["id"]
        wait_for(lambda: status(client)["state"] in ("homing", "running", "tracking"), 10)
        emulator = client.app.state.runtime.setup.rig.emulator  # type: ignore[attr-defined]
        with emulator.lock:  # the firmware's own watchdog trips (the link stays up)
            emulator._trip(FaultCode.WATCHDOG, emulator.now())
        st = wait_for(lambda: (s := status(client))["state"] == "fault" and s, 5)
        assert "the firmware stopped the robot: command watchdog tripped" in st["fault"], st
        assert st["rig"]["hardware"]["serial"]["connected"]
        wait_for(lambda: status(client)["trial"] is None, 5)
        trial = client.get(f"/api/trials/{trial_id}").json()
        assert trial["status"] == "failed" and "watchdog" in trial["message"], trial

        wait_for(lambda: client.post("/api/reset").status_code == 200, 5, 0.2)
        st = wait_for(lambda: (s := status(client))["state"] == "idle" and s, 5)
        serial = st["rig"]["hardware"]["serial"]
        # the console's own stop on the fault latched STOP_REQUESTED over the watchdog's
        # (the firmware keeps its newest): no drive fault; the next start's ENABLE clears it
        assert st["fault"] is None and not serial["enabled"], st
        assert serial["fault_code"] in (FaultCode.NONE, FaultCode.STOP_REQUESTED), serial
        time.sleep(0.3)
        assert status(client)["fault"] is None  # it does not come back
        # a STOP of the console's own is its stop, not a drive fault
        assert client.post("/api/stop").status_code == 200
        st = wait_for(lambda: (s := status(client))["state"] == "stopped" and s, 5)
        assert st["fault"] is None, st
