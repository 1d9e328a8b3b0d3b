"""The console end to end through the official Dynamixel SDK: three emulated X-series
servos on a pty drive the simulated robot, the simulated cameras render it
(docs/rig-dynamixel-emulator.toml)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler
from fastapi.testclient import TestClient

from csm_console.app.main import create_app
from csm_console.app.rigfile import load_rig_file
from csm_console.controller.hardware.dynamixel_robot import UrlPortHandler
from csm_console.controller.hardware.dynamixel_table import HardwareError
from tests.app.conftest import console_settings, operator_client, save_preplan

RIG_FILE = Path(__file__).resolve().parents[2] / "docs" / "rig-dynamixel-emulator.toml"
RIG_ID = "dynamixel-emulator-paper-seed0"


def status(client: TestClient) -> dict:
    st: dict = client.get("/api/status").json()
    return st


def drives(client: TestClient) -> dict:
    d: dict = status(client)["rig"]["hardware"]["dynamixel"]
    return d


def until(client: TestClient, pred, timeout: float, what: str) -> dict:  # type: ignore[no-untyped-def]
    """Poll the status until ``pred(status)``; on timeout fail with the console's state,
    fault and the drives' counters (what went wrong on a busy machine)."""
    deadline = time.monotonic() + timeout
    while True:
        st = status(client)
        if pred(st):
            return st
        if time.monotonic() > deadline:
            d = st["rig"]["hardware"].get("dynamixel", {})
            raise AssertionError(
                f"{what} not within {timeout} s: state {st['state']} ({st['message']}), "
                f"fault {st['fault']}, pre-plan {st['preplan']}, drives "
                f"{ {k: v for k, v in d.items() if k != 'joints'} }"
            )
        time.sleep(0.2)


def track_below_1px(client: TestClient, point_mm: list[float]) -> None:
    r = client.post("/api/target", json={"point_mm": point_mm})
    assert r.status_code == 200, r.text
    r = client.post("/api/tracking/start")  # enables the drives: torque on
    assert r.status_code == 200, (r.text, status(client))
    with client.websocket_connect("/ws/telemetry") as ws:
        for _ in range(400):
            msg = ws.receive_json()
            es = [c["e_norm"] for c in msg["cameras"]]
            if all(e is not None for e in es) and max(es) < 1.0:
                break
        else:
            raise AssertionError(f"no convergence through the Dynamixel SDK: {msg}")
    assert all(j["torque"] for j in drives(client)["joints"])


def stop_turns_the_torque_off(client: TestClient) -> None:
    assert client.post("/api/stop").status_code == 200
    until(
        client,
        lambda s: (
            s["state"] == "stopped"
            and not any(j["torque"] for j in s["rig"]["hardware"]["dynamixel"]["joints"])
        ),
        10,
        "stopped with the torque off",
    )


def test_preplan_track_and_stop_through_the_sdk(tmp_path: Path) -> None:
    """A coarse pre-plan (2 × 2 × 3 poses, after the loop identification steps) run
    through the servos, a target, tracking below 1 px in both cameras, and STOP: the
    ramp, then torque off. Real time: a machine so loaded that a thread of the console
    waits more than two control periods for a CPU faults it (stale encoders), as it
    would on a real rig."""
    settings = console_settings(tmp_path / "data", rig_file=RIG_FILE)
    with operator_client(create_app(settings)) as client:
        st = until(client, lambda s: s["state"] == "idle", 10, "idle")
        assert st["rig"]["kind"] == "emulator" and st["rig"]["id"] == RIG_ID
        d = st["rig"]["hardware"]["dynamixel"]
        assert d["connected"] and not d["enabled"]  # nothing moves until a start
        assert [j["model"] for j in d["joints"]] == [1020] * 3
        assert all(j["bus_watchdog"] == 5 and not j["torque"] for j in d["joints"])

        r = client.post("/api/preplan", json={"spacing_xy_mm": 250, "spacing_z_mm": 112.5})
        assert r.status_code == 202, r.text
        until(
            client, lambda s: s["preplan"]["loaded"], 90, "the pre-plan"
        )  # under the 120 s test limit: fail with the state
        st = until(client, lambda s: s["state"] == "idle", 20, "idle after the pre-plan")
        # the loop identified through the bus: the emulated drives are the default
        # rig's (τ 40 ms, 30 rad/s²), a command acts as soon as the bus writes it, and
        # the cameras have no latency. The readings come from the bus thread's own
        # cycle, so the rig carries them to the control cycle's time by their velocity
        # (without that, the readings' age showed as −4.8 ms of camera latency; −1.4 ± 0.2
        # with it while a reading was stamped at its reply, −0.1 to +0.7 ms stamped when
        # its sync read is sent, as a servo latches its position then)
        loop = st["preplan"]["loop"]
        assert loop["identified"], loop
        # within 3 ms, or three of its own σ (stamped at the reply, a pre-plan whose bus
        # timing jittered gave −3.03 and −3.92 ms in CI, its joints' delay σ 6 ms)
        bound = max(3.0, 3.0 * loop["camera_latency_sigma_ms"])
        assert abs(loop["camera_latency_ms"]) < bound, loop
        for joint in loop["joints"]:
            assert 5.0 < joint["delay_ms"] < 35.0, joint
            assert joint["tau_ms"] == pytest.approx(40.0, rel=0.15), joint
            assert joint["max_accel_rad_s2"] > 15.0, joint

        track_below_1px(client, [20.0, 30.0, -380.0])
        stop_turns_the_torque_off(client)
        d = drives(client)
        # a loaded machine may delay the emulator past the SDK's 34 ms wait now and then:
        # such a timeout is retried in the same cycle (counted, not fatal)
        assert d["crc_errors"] == 0 and d["reads"] > 100, d
        assert d["bus_time_ms"]["mean"] > 0


def test_an_overload_faults_the_console_until_reset_reboots_the_servo(
    tmp_path: Path, sim_rig_and_preplan
) -> None:
    data = tmp_path / "data"
    save_preplan(data, sim_rig_and_preplan[2], RIG_ID)
    with operator_client(create_app(console_settings(data, rig_file=RIG_FILE))) as client:
        until(client, lambda s: s["state"] == "idle" and s["preplan"]["loaded"], 10, "idle")
        app_runtime = client.app.state.runtime  # type: ignore[attr-defined]
        bus = app_runtime.setup.rig.emulator
        assert client.post("/api/target", json={"point_mm": [0.0, 0.0, -360.0]}).status_code == 200
        started = client.post("/api/tracking/start")
        assert started.status_code == 200, started.text
        time.sleep(0.3)
        bus.inject_hardware_error(3, HardwareError.OVERLOAD)
        st = until(client, lambda s: s["state"] == "fault", 5, "the overload fault")
        assert "joint 3 (ID 3)" in st["fault"] and "overload" in st["fault"]
        time.sleep(0.3)
        assert status(client)["state"] == "fault"  # latched: never cleared by itself
        assert drives(client)["reboots"] == 0
        assert client.post("/api/tracking/start").status_code == 409
        assert client.post("/api/reset").status_code == 200  # the operator's Reset
        d = drives(client)
        assert d["reboots"] == 1 and d["fault"] is None
        until(client, lambda s: s["state"] == "idle", 5, "idle after the reset")
        track_below_1px(client, [10.0, -20.0, -370.0])
        stop_turns_the_torque_off(client)


DOCS = RIG_FILE.parent


def test_the_dynamixel_rig_files_are_valid() -> None:
    real = load_rig_file(DOCS / "rig-dynamixel.toml")
    assert real.rig.kind == "hardware" and real.robot.kind == "dynamixel"
    assert [j.id for j in real.robot.joints] == [1, 2, 3] and real.robot.bus_watchdog_s == 0.1
    emulated = load_rig_file(DOCS / "rig-dynamixel-emulator.toml")
    assert emulated.rig.kind == "emulator" and emulated.robot.kind == "dynamixel"
    assert [j.sign for j in emulated.robot.joints] == [1, -1, 1]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[robot]\nkind = "dynamixel"\n[[robot.joints]]\nid = 1\n', "three servos"),
        (
            '[robot]\nkind = "dynamixel"\n'
            + "[[robot.joints]]\nid = 1\n" * 2
            + "[[robot.joints]]\nid = 3\n",
            "distinct IDs",
        ),
        ('[robot]\nkind = "dynamixel"\nbus_watchdog_s = 0.05\n', "multiple of 0.02"),
        ('[robot]\nkind = "dynamixel"\n[[robot.joints]]\nid = 1\nsign = 2\n', "sign"),
        ('[robot]\nkind = "dynamixel"\n[[robot.joints]]\nid = 300\n', "id"),
        ('[robot]\nkind = "can"\n', "kind"),
    ],
)
def test_bad_dynamixel_rig_files(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        load_rig_file(path)
    assert message in str(info.value)


@pytest.mark.parametrize("where", ["--pty", "--tcp"])
def test_emulate_dynamixel_serves_the_sdk(where: str) -> None:
    """``csm-console emulate-dynamixel`` in its own process answers the official SDK."""
    args = [sys.executable, "-m", "csm_console.tools.cli", "emulate-dynamixel", where]
    if where == "--tcp":
        args.append("0")
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        url = proc.stdout.readline().strip()
        # a pty path opens with the SDK's own PortHandler; socket:// needs a pyserial URL
        port = PortHandler(url) if where == "--pty" else UrlPortHandler(url)
        assert port.openPort()
        ph = PacketHandler(2.0)
        assert [ph.ping(port, i)[:2] for i in (1, 2, 3)] == [(1020, COMM_SUCCESS)] * 3
        port.closePort()
    finally:
        proc.terminate()
        assert proc.wait(timeout=5) == 0
