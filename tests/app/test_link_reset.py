"""Reset while the robot's link is down: refused (409) until the driver has reconnected,
then it clears the fault for good — on the firmware emulator (a reset that keeps it
silent) and on the emulated Dynamixel servos (all three silent)."""

from __future__ import annotations

import time
from pathlib import Path

from fastapi.testclient import TestClient

from csm_console.app.main import create_app
from tests.app.conftest import console_settings, operator_client, save_preplan, wait_for

DOCS = Path(__file__).resolve().parents[2] / "docs"


def state(client: TestClient) -> dict:
    st: dict = client.get("/api/status").json()
    return st


def link(client: TestClient, key: str) -> dict:
    d: dict = state(client)["rig"]["hardware"][key]
    return d


def start_moving(client: TestClient) -> None:
    wait_for(lambda: state(client)["state"] == "idle", 10)
    r = client.post("/api/target", json={"point_mm": [40.0, -30.0, -390.0]})
    assert r.status_code == 200, r.text
    r = client.post("/api/tracking/start")
    assert r.status_code == 200, r.text
    time.sleep(0.3)


def reset_waits_for_the_link(client: TestClient, key: str, back: object) -> None:
    """The link is down: Reset is a 409 naming it, and the fault stays; once ``back()``
    has brought the link back and the driver has reconnected, Reset clears the fault and
    it does not return."""
    wait_for(lambda: state(client)["state"] == "fault" and not link(client, key)["connected"], 5)
    r = client.post("/api/reset")
    assert r.status_code == 409, r.text
    assert "link" in r.json()["detail"], r.text
    time.sleep(0.2)
    assert state(client)["state"] == "fault"
    back()  # type: ignore[operator]
    wait_for(lambda: link(client, key)["connected"], 10)
    r = client.post("/api/reset")
    assert r.status_code == 200, r.text
    time.sleep(0.6)  # the fault used to come back within 0.5 s
    st = state(client)
    assert st["state"] == "idle" and st["fault"] is None, st


def test_reset_is_refused_while_the_firmware_link_is_down(
    tmp_path: Path, sim_rig_and_preplan
) -> None:
    data = tmp_path / "data"
    save_preplan(data, sim_rig_and_preplan[2], "emulator-paper-seed0")
    settings = console_settings(data, rig_file=DOCS / "rig-emulator.toml")
    with operator_client(create_app(settings)) as client:
        start_moving(client)
        emulator = client.app.state.runtime.setup.rig.emulator  # type: ignore[attr-defined]
        emulator.restart(downtime_s=60.0)  # the firmware resets and stays silent
        reset_waits_for_the_link(client, "serial", lambda: emulator.restart(downtime_s=0.0))


def test_reset_is_refused_while_the_dynamixel_servos_are_silent(
    tmp_path: Path, sim_rig_and_preplan
) -> None:
    data = tmp_path / "data"
    save_preplan(data, sim_rig_and_preplan[2], "dynamixel-emulator-paper-seed0")
    settings = console_settings(data, rig_file=DOCS / "rig-dynamixel-emulator.toml")
    with operator_client(create_app(settings)) as client:
        start_moving(client)
        bus = client.app.state.runtime.setup.rig.emulator  # type: ignore[attr-defined]

        def silent(on: bool) -> None:
            for dxl_id in (1, 2, 3):
                bus.set_silent(dxl_id, on)

        silent(True)  # a cut bus cable: no servo answers
        reset_waits_for_the_link(client, "dynamixel", lambda: silent(False))
