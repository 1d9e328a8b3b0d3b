"""The console end to end over the real serial code path: the firmware emulator on a
pty drives the simulated robot, the simulated cameras render it (docs/rig-emulator.toml)."""

from __future__ import annotations

import math
from pathlib import Path

from csm_console.app.main import create_app
from tests.app.conftest import console_settings, operator_client, save_preplan, wait_for

RIG_FILE = Path(__file__).resolve().parents[2] / "docs" / "rig-emulator.toml"


def test_track_and_stop_over_the_serial_link(tmp_path: Path, sim_rig_and_preplan) -> None:
    data = tmp_path / "data"
    save_preplan(data, sim_rig_and_preplan[2], "emulator-paper-seed0")
    with operator_client(create_app(console_settings(data, rig_file=RIG_FILE))) as client:
        st = wait_for(lambda: (s := client.get("/api/status").json())["state"] == "idle" and s, 10)
        assert st["rig"]["kind"] == "emulator" and st["preplan"]["loaded"]
        serial = st["rig"]["hardware"]["serial"]
        assert serial["connected"] and not serial["enabled"]  # nothing moves until a start

        r = client.post("/api/target", json={"point_mm": [20.0, 30.0, -380.0]})
        assert r.status_code == 200, r.text
        assert client.post("/api/tracking/start").status_code == 200  # enables the drives
        with client.websocket_connect("/ws/telemetry") as ws:
            for _ in range(300):
                msg = ws.receive_json()
                es = [c["e_norm"] for c in msg["cameras"]]
                if all(e is not None for e in es) and max(es) < 1.0:
                    break
            else:
                raise AssertionError(f"no convergence over the serial link: {msg}")
        assert client.get("/api/status").json()["rig"]["hardware"]["serial"]["enabled"]

        assert client.post("/api/stop").status_code == 200
        stopped = wait_for(
            lambda: (
                (s := client.get("/api/status").json())["state"] == "stopped"
                and not s["rig"]["hardware"]["serial"]["enabled"]
                and s
            ),
            10,
        )
        serial = stopped["rig"]["hardware"]["serial"]
        assert serial["crc_errors"] == 0 and math.isfinite(serial["last_telemetry_age_s"])
