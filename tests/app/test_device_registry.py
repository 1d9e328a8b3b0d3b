"""The device registry (csm_console.app.devices): the drivers it holds, and a toy camera
and a toy robot driver, registered from outside the package, found in the rig file's
parsing, in build_rig and in GET /api/status's schema — nothing else edited."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import TypeAdapter, ValidationError

from csm_console.app import devices
from csm_console.app.rigfile import RigFile, load_rig_file

# A driver's whole registration, as a driver's module in csm_console/app/devices/drivers
# would hold it; run in a fresh interpreter, since the console builds its rig-file and
# status types when csm_console.app.rigfile and .schemas are first imported.
TOY = """
import json
import sys
import threading
import time
from typing import Any, Literal

import numpy as np

from csm_console.app.devices import (
    CameraDriver,
    CameraSection,
    CameraStatus,
    RobotDriver,
    RobotSection,
    StatusModel,
    register_camera,
    register_robot,
)
from csm_console.controller.hardware.camera import Frame


class ToyCameraSection(CameraSection):
    kind: Literal["toy"]
    grey: int = 128


class ToyCameraStatus(CameraStatus):
    toy_frames_painted: int


class ToyCamera:
    def __init__(self, section: ToyCameraSection) -> None:
        self.section = section
        self.painted = 0
        self.ready = False

    def latest(self) -> Frame:
        s = self.section
        self.painted += 1
        image = np.full((s.height, s.width), s.grey, np.uint8)
        return Frame(image, time.monotonic(), self.painted)

    def wait_frame(self, after_seq: int = -1, timeout: float = 1.0) -> Frame:
        return self.latest()

    def status(self) -> dict[str, Any]:
        s = self.section
        return dict(
            source=f"toy:{s.id}", connected=True, ok=True, fps=None, frames=self.painted,
            dropped=0, failed_reads=0, stale=False, frozen=False, reconnects=0,
            stale_events=0, loops=0, ended=False, last_error=None, age_s=0.0,
            width=s.width, height=s.height, warnings=[], toy_frames_painted=self.painted,
        )

    def close(self) -> None:
        pass


class ToyRobotSection(RobotSection):
    kind: Literal["toy"]
    gear: float = 1.0


class ToyRobotStatus(StatusModel):
    toy_commands: int
    connected: bool


class Reading:
    host_time_s = 0.0
    encoders = np.zeros(3)
    velocities = np.zeros(3)


class ToyRobot:
    def __init__(self, section: ToyRobotSection, url: str) -> None:
        self.url = url
        self.connected = False
        self.commands = 0

    def connect(self) -> None:
        self.connected = True

    def latest_telemetry(self) -> Reading:
        r = Reading()
        r.host_time_s = time.monotonic()
        return r

    def command(self, q_dot: Any) -> bool:
        self.commands += 1
        return True

    def enable(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def status(self) -> dict[str, Any]:
        return {"toy_commands": self.commands, "connected": self.connected}

    def close(self) -> None:
        self.connected = False


def _ready(camera: Any) -> None:
    camera.ready = True


register_camera(
    CameraDriver(
        kind="toy", section=ToyCameraSection, status=ToyCameraStatus, open=ToyCamera,
        ready=_ready,
    )
)
register_robot(
    RobotDriver(kind="toy", section=ToyRobotSection, status=ToyRobotStatus, open=ToyRobot)
)

# --- the console, built after the registration -----------------------------------
from pathlib import Path

from csm_console.app.main import create_app
from csm_console.app.rigfile import load_rig_file
from csm_console.app.rigs import build_rig
from csm_console.app.schemas import RigInfo
from csm_console.app.settings import Settings

path = Path(sys.argv[1])
rigfile = load_rig_file(path)
out: dict[str, Any] = {
    "robot": type(rigfile.robot).__name__,
    "cameras": [type(c).__name__ for c in rigfile.cameras],
    "greys": [c.grey for c in rigfile.cameras],
}
setup = build_rig(Settings(rig_file=path, _env_file=None))
try:
    setup.rig.command(np.zeros(3), 0.0)
    out["built"] = [type(setup.rig.robot).__name__, [type(c).__name__ for c in setup.rig.cameras]]
    out["ready"] = [c.ready for c in setup.rig.cameras]
    out["rig_id"] = setup.rig_id
    info = RigInfo(
        kind="hardware", id=setup.rig_id, period_s=0.048, cameras=[], hardware=setup.status()
    )
    out["status"] = {
        "robot": type(info.hardware["toy"]).__name__,
        "cameras": [type(c).__name__ for c in info.hardware["cameras"]],
        "json": info.model_dump(mode="json")["hardware"],
    }
finally:
    setup.close()
schema = create_app(Settings(_env_file=None)).openapi()["components"]["schemas"]
out["openapi"] = {
    name: sorted(schema[name]["properties"]) for name in ("ToyCameraStatus", "ToyRobotStatus")
}
assert schema["RigInfo"]["properties"]["hardware"]["$ref"].endswith("/HardwareStatus")
out["hardware"] = schema["HardwareStatus"]["properties"]
out["hardware_cameras"] = json.dumps(out["hardware"].pop("cameras"))
print(json.dumps(out))
"""

RIG = """
[rig]
kind = "hardware"
id = "toy-rig"

[robot]
kind = "toy"
port = "toy://"
gear = 2.0

[[cameras]]
id = "left"
kind = "toy"
grey = 40

[[cameras]]
id = "right"
kind = "toy"
"""


def test_a_toy_driver_is_found_everywhere(tmp_path: Path) -> None:
    """A camera and a robot driver registered by a module of their own: the rig file
    parses their tables, build_rig builds them into a hardware rig, the status schema
    (GET /api/status's OpenAPI) and the status itself carry their status models."""
    script = tmp_path / "toy_driver.py"
    script.write_text(TOY)
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG)
    run = subprocess.run(
        [sys.executable, str(script), str(rig)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["robot"] == "ToyRobotSection"
    assert out["cameras"] == ["ToyCameraSection"] * 2 and out["greys"] == [40, 128]
    assert out["built"] == ["ToyRobot", ["ToyCamera", "ToyCamera"]]
    assert out["ready"] == [True, True] and out["rig_id"] == "toy-rig"
    assert out["status"]["robot"] == "ToyRobotStatus"
    assert out["status"]["cameras"] == ["ToyCameraStatus"] * 2
    hardware = out["status"]["json"]
    assert hardware["toy"] == {"toy_commands": 1, "connected": True}
    assert hardware["cameras"][0]["toy_frames_painted"] >= 0
    assert "toy_frames_painted" in out["openapi"]["ToyCameraStatus"]
    assert "source" in out["openapi"]["ToyCameraStatus"]  # what every camera reports
    assert out["openapi"]["ToyRobotStatus"] == ["connected", "toy_commands"]
    keys = out["hardware"]  # each robot driver's counters under its kind
    assert keys["toy"]["$ref"].endswith("/ToyRobotStatus")
    assert keys["serial"]["$ref"].endswith("/SerialRobotStatus")
    assert "FirmwareEmulatorStatus" in json.dumps(keys["emulator"])
    for name in ("ToyCameraStatus", "OpenCVCameraStatus", "BaslerCameraStatus"):
        assert name in out["hardware_cameras"]


def test_the_drivers_of_the_package_are_registered() -> None:
    assert {d.kind for d in devices.camera_drivers()} >= {"opencv", "pylon"}
    assert {d.kind for d in devices.robot_drivers()} >= {"serial", "dynamixel"}
    assert devices.camera_driver("basler") is devices.camera_driver("pylon")
    assert devices.robot_driver("serial").emulator is not None
    assert devices.robot_driver("dynamixel").emulator is not None
    assert devices.default_robot_section().kind == "serial"


def test_a_kind_is_registered_once() -> None:
    opencv = devices.camera_driver("opencv")
    with pytest.raises(ValueError, match="registered already"):
        devices.register_camera(opencv)
    with pytest.raises(ValueError, match="registered already"):
        devices.register_robot(devices.robot_driver("serial"))


def test_a_table_is_its_kind_s_section(tmp_path: Path) -> None:
    """[[cameras]] without kind is an OpenCV camera; a key of another driver's table is
    refused; an unknown kind names the known ones."""
    camera = TypeAdapter(devices.camera_section_type())
    assert type(camera.validate_python({"id": "a", "source": 0})).__name__ == "OpenCVCameraSection"
    basler = camera.validate_python({"id": "a", "kind": "basler", "serial_number": "1"})
    assert type(basler).__name__ == "BaslerCameraSection" and basler.kind == "basler"
    with pytest.raises(ValidationError, match="serial_number"):
        camera.validate_python({"id": "a", "kind": "opencv", "serial_number": "1"})
    with pytest.raises(ValidationError, match="'opencv', 'pylon'"):
        camera.validate_python({"id": "a", "kind": "gige"})
    path = tmp_path / "rig.toml"
    path.write_text('[robot]\nkind = "dynamixel"\nwatchdog_s = 0.2\n')
    with pytest.raises(ValueError, match="watchdog_s"):
        load_rig_file(path)
    assert RigFile().robot.kind == "serial"


def test_the_status_of_a_camera_is_its_driver_s_model() -> None:
    """A status has no kind: it is the model whose required keys it holds, the most
    specific (a Basler camera's status extends every camera's)."""
    from csm_console.app.schemas import RigInfo

    camera = {
        "source": "0",
        "connected": True,
        "ok": True,
        "fps": None,
        "frames": 0,
        "dropped": 0,
        "failed_reads": 0,
        "stale": True,
        "frozen": False,
        "reconnects": 0,
        "stale_events": 0,
        "loops": 0,
        "ended": False,
        "last_error": None,
        "age_s": None,
        "width": None,
        "height": None,
        "warnings": [],
    }
    basler = {
        **camera,
        "model": None,
        "serial_number": None,
        "block_id_gaps": 0,
        "device_removals": 0,
        "timestamp_offset_s": None,
        "timestamp_drift": None,
    }
    hardware = {"cameras": [camera, basler]}
    info = RigInfo(kind="hardware", id="x", period_s=0.048, cameras=[], hardware=hardware)
    models = [type(c).__name__ for c in info.hardware["cameras"]]
    assert models == ["OpenCVCameraStatus", "BaslerCameraStatus"]
    assert info.model_dump(mode="json")["hardware"] == hardware  # reported unchanged
    assert RigInfo(kind="sim", id="x", period_s=0.048, cameras=[]).hardware == {}
