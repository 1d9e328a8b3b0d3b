"""A whole trial on the AVR rig (docs/rig-avr.toml): the console's API runs a conveyor
trial in the simulated world whose robot moves with the step output of the firmware in C,
run on simavr's ATmega2560, reached through the real SerialRobot on the harness's pty.

Skipped without the AVR toolchain, except under CI=true, where it fails
(tests/firmware/conftest.py). The simulated MCU must keep real time for the trial to
mean anything (a firmware running at half speed moves the robot at half the commanded
speed): on a host too loaded for it the test is skipped with the lag it measured, except
under CI=true, where that fails too."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from csm_console.app.main import create_app
from tests.app.conftest import console_settings, operator_client, save_preplan, wait_for
from tests.firmware.conftest import MCUWatch

# the pre-plan of the session, the console on the simulated board and its homing or trial
pytestmark = pytest.mark.timeout(300)

RIG_FILE = Path(__file__).resolve().parents[2] / "docs" / "rig-avr.toml"
RIG_ID = "avr-paper-seed0"
# Tracked means within this RMS error over the belt, mm (docs/firmware.md gives what was
# measured: the same trial on the simulated rig gives 0.3–0.8 mm). A robot that did not
# follow the belt (a watchdog trip, a firmware fault) is 200 mm off.
TRACKED_RMS_MM = 10.0


def status(client):
    return client.get("/api/status").json()


def test_a_conveyor_trial_on_the_avr_rig_tracks_the_belt(
    tmp_path: Path, sim_rig_and_preplan
) -> None:
    data = tmp_path / "data"
    save_preplan(data, sim_rig_and_preplan[2], RIG_ID)
    with operator_client(create_app(console_settings(data, rig_file=RIG_FILE))) as client:
        st = wait_for(lambda: (s := status(client))["state"] == "idle" and s, 20)
        assert st["rig"]["kind"] == "emulator" and st["rig"]["id"] == RIG_ID
        assert st["preplan"]["loaded"]
        avr, harness = st["rig"]["hardware"]["avr"], st["rig"]["hardware"]["emulator"]
        assert (
            avr["connected"] and not avr["enabled"] and avr["firmware_version"] == "csm-avr 0.1.0"
        )
        assert harness["harness"] == "simavr" and harness["running"]
        before = harness["samples"]
        rig = client.app.state.runtime.setup.rig  # type: ignore[attr-defined]
        watch = MCUWatch(rig.emulator.status, rig.robot)

        r = client.post("/api/trials", json={"protocol": "conveyor", "speed_mm_s": 70.0, "seed": 0})
        assert r.status_code == 202, r.text
        trial_id = r.json()["id"]
        st = wait_for(lambda: (s := status(client))["trial"] is None and s, 120, 0.2)
        trial = client.get(f"/api/trials/{trial_id}").json()
        avr, harness = st["rig"]["hardware"]["avr"], st["rig"]["hardware"]["emulator"]
        print(f"\nAVR rig, conveyor 70 mm/s: {trial['metrics']}\n  link {avr}\n  harness {harness}")
        print(
            f"  the MCU fell behind real time by {100 * watch.share():.0f} % of the trial, "
            f"the longest without a command {1e3 * watch.worst_gap():.0f} ms"
        )
        if trial["status"] != "complete" or trial["metrics"].get("rms_mm", 1e9) >= TRACKED_RMS_MM:
            watch.check(f"the trial: {trial['status']} {trial['message']!r} {trial['metrics']}")
        assert trial["status"] == "complete", trial
        assert avr["fault"] is None and avr["enabled"], avr  # no watchdog, no limit
        assert avr["crc_errors"] <= 1 and avr["reconnects"] == 0, avr
        assert harness["running"] and harness["samples"] > before + 2000, harness
        rms = trial["metrics"]["rms_mm"]
        assert np.isfinite(rms) and rms < TRACKED_RMS_MM, trial["metrics"]
