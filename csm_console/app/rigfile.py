"""Rig files (TOML): one schema for the console and the bench (docs/rig-files.md).

``csm-console serve --rig rig.toml`` runs the console on the rig; ``csm-console bench
--rig rig.toml`` (and a sweep's ``rig.files``) run the simulated world it describes:
:meth:`RigFile.world_overrides` turns ``[sim]``, ``[geometry]``, ``[markers]`` and
``[rig]`` ``period_s``/``exposure_s`` into the simulated rig's parameters for both.
Every key is optional except, for real hardware, ``[robot] port`` and the
``[[cameras]]``; unknown keys, NaN and Inf are errors. ``docs/rig-real.toml`` documents
every field for a real robot; ``docs/rig-emulator.toml`` runs the real serial code path
against the firmware emulator with the simulated cameras.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from csm_console.app.settings import GAIN_MIN_PER_S, ControllerName
from csm_console.controller.math.limits import DriveLimits

__all__ = ["RigFile", "load_rig_file"]

_DRIVE = DriveLimits()  # the drives' defaults (csm_console.controller.math.limits)

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class RigSection(_Section):
    kind: Literal["sim", "emulator", "hardware"] = "sim"
    id: str | None = Field(
        None,
        pattern=r"^[\w.-]{1,64}$",
        description="stored with pre-plans and trials; a pre-plan of another rig is refused",
    )
    period_s: Positive | None = Field(None, le=1.0, description="control period, s")
    exposure_s: float | None = Field(None, ge=0, le=0.5, description="camera exposure, s")


class GeometrySection(_Section):
    """The nominal kinematic model, mm / rad
    (``csm_console.controller.math.kinematics.DeltaGeometry``)."""

    R: Positive | None = None
    r: Positive | None = None
    L1: Positive | None = None
    L2: Positive | None = None
    alpha: tuple[float, float, float] | None = None
    workspace_center: tuple[float, float, float] | None = None
    workspace_size: tuple[Positive, Positive, Positive] | None = None


class DynamixelJointSection(_Section):
    """One arm's Dynamixel servo (csm_console.controller.hardware.dynamixel_table.JointConfig)."""

    id: int = Field(ge=0, le=252, description="Dynamixel ID")
    sign: Literal[1, -1] = Field(1, description="+1 if the servo's CCW rotation raises θ")
    gear_ratio: Positive = Field(1.0, description="horn revolutions per arm revolution")
    zero_ticks: int = Field(2048, description="Present Position at θ = 0 (arm horizontal)")
    max_speed_rad_s: Positive | None = Field(
        None, le=20.0, description="Velocity Limit; default [robot] max_joint_speed_rad_s"
    )
    limits_rad: tuple[float, float] | None = Field(
        None, description="Min/Max Position Limit; default [robot] joint_limits_rad"
    )


class RobotSection(_Section):
    kind: Literal["serial", "dynamixel"] = Field(
        "serial",
        description="serial: the project's firmware (docs/serial-protocol.md); dynamixel: "
        "three X-series servos in velocity mode (docs/hardware-dynamixel.md)",
    )
    port: str | None = Field(
        None, description="serial device, or a pyserial URL (socket://host:port, loop://)"
    )
    baudrate: int = Field(1_000_000, gt=0)
    link_timeout_s: Positive = Field(0.1, le=2.0, description="telemetry silence = link down")
    max_joint_speed_rad_s: Positive = Field(
        _DRIVE.max_joint_speed, le=20.0, description="command saturation"
    )
    max_joint_accel_rad_s2: Positive = Field(
        _DRIVE.max_joint_accel, le=1000.0, description="largest change of the command per second"
    )
    joint_limits_rad: tuple[float, float] = Field(
        _DRIVE.joint_limits,
        description="encoder angle range; the console slows and stops short of it",
    )
    watchdog_s: Positive = Field(0.1, le=1.0, description="emulator: command watchdog")
    joints: list[DynamixelJointSection] = Field(
        default_factory=list, max_length=3, description="dynamixel: the three servos (IDs 1-3)"
    )
    bus_period_s: Positive = Field(0.01, le=0.1, description="dynamixel: longest bus cycle")
    bus_watchdog_s: Positive = Field(
        0.1, le=2.54, description="dynamixel: Bus Watchdog, a multiple of 20 ms"
    )
    return_delay_us: float = Field(
        0.0, ge=0, le=508, allow_inf_nan=False, description="dynamixel: Return Delay Time"
    )


class CameraSection(_Section):
    id: str = Field(pattern=r"^[\w.-]{1,64}$")
    kind: Literal["opencv", "pylon", "basler"] = Field(
        "opencv",
        description="opencv: cv2.VideoCapture; pylon (or basler): a Basler camera through "
        "pypylon (extra [basler])",
    )
    source: int | str | None = Field(
        None, description="opencv: device index, /dev/videoN, a video file or a URL"
    )
    width: int = Field(640, gt=0, le=8192)
    height: int = Field(480, gt=0, le=8192)
    fps: Positive | None = None
    exposure: float | None = Field(None, allow_inf_nan=False)
    loop: bool = Field(False, description="video file: replay in a loop")
    # basler (csm_console.controller.hardware.basler_camera.BaslerSettings)
    serial_number: str | None = Field(None, description="basler: open by serial number")
    user_name: str | None = Field(None, description="basler: or by user-defined name")
    offset_x: int = Field(0, ge=0, description="basler: ROI left, px")
    offset_y: int = Field(0, ge=0, description="basler: ROI top, px")
    exposure_us: Positive | None = Field(None, description="basler: ExposureTime, µs")
    gain_db: float | None = Field(None, ge=0, le=48, allow_inf_nan=False)
    trigger: Literal["free", "hardware"] = Field("free", description="basler: trigger mode")
    trigger_line: str = Field("Line1", description="basler: hardware trigger input")
    trigger_edge: Literal["RisingEdge", "FallingEdge"] = "RisingEdge"
    emulator_images: str | None = Field(
        None, description="basler, pylon's emulation only: an image file or folder to deliver"
    )


class MarkersSection(_Section):
    """Marker sizes, mm (the simulated cameras render them)."""

    disc_diameter_mm: Positive = 8.0
    ring_outer_diameter_mm: Positive = 24.0
    ring_inner_diameter_mm: Positive = 14.0


class ControlSection(_Section):
    controller: ControllerName | None = None
    gain: float | None = Field(None, ge=GAIN_MIN_PER_S, le=20, allow_inf_nan=False)
    kalman: bool | None = None


class RigFile(_Section):
    rig: RigSection = RigSection()
    geometry: GeometrySection = GeometrySection()
    robot: RobotSection = RobotSection()
    cameras: list[CameraSection] = Field(default_factory=list, max_length=8)
    markers: MarkersSection = MarkersSection()
    detector: dict[str, Any] = Field(
        default_factory=dict,
        description="csm_console.controller.vision.detector.DetectorConfig fields",
    )
    control: ControlSection = ControlSection()
    sim: dict[str, Any] = Field(
        default_factory=dict,
        description="simulated world: profile, robot_seed, and any RigConfig field "
        "(csm_console.controller.sim.rig), tables for its dataclass fields",
    )

    @field_validator("sim")
    @classmethod
    def _finite(cls, sim: dict[str, Any]) -> dict[str, Any]:
        _require_finite(sim, "sim")  # pydantic's allow_inf_nan does not reach into it
        return sim

    def world_overrides(self) -> tuple[str | None, int | None, dict[str, Any]]:
        """The simulated world this file describes: (profile, robot seed, overrides of
        the profile's ``RigConfig`` for
        ``csm_console.controller.study.experiments.with_overrides``).

        The overrides are ``[sim]``'s keys, with ``[geometry]``'s values over its
        ``nominal`` table, ``[markers]`` as the ``disc`` and ``ring`` shapes (when given)
        and ``[rig]`` ``period_s``/``exposure_s`` (when given); plain TOML values, so that
        a report can record them as given.
        """
        sim = dict(self.sim)
        profile = sim.pop("profile", None)
        seed = sim.pop("robot_seed", None)
        if profile is not None and not isinstance(profile, str):
            raise ValueError(f"[sim] profile must be a name; got {profile!r}")
        if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool)):
            raise ValueError(f"[sim] robot_seed must be an integer; got {seed!r}")
        geometry = self.geometry.model_dump(exclude_none=True)
        if geometry:
            nominal = sim.get("nominal", {})
            if not isinstance(nominal, dict):
                raise ValueError("[sim] nominal must be a table")
            sim["nominal"] = {**nominal, **geometry}
        if "markers" in self.model_fields_set:
            m = self.markers
            sim["disc"] = {"kind": "disc", "outer_diameter_mm": m.disc_diameter_mm}
            sim["ring"] = {
                "kind": "ring",
                "outer_diameter_mm": m.ring_outer_diameter_mm,
                "inner_diameter_mm": m.ring_inner_diameter_mm,
            }
        if self.rig.period_s is not None:
            sim["period_s"] = self.rig.period_s
        if self.rig.exposure_s is not None:
            sim["exposure_s"] = self.rig.exposure_s
        return profile, seed, sim

    def check(self) -> RigFile:
        """Cross-field rules (pydantic checked each field)."""
        kind = self.rig.kind
        if self.robot.kind == "dynamixel":
            servo_ids = [j.id for j in self.robot.joints]
            if servo_ids and (len(servo_ids) != 3 or len(set(servo_ids)) != 3):
                raise ValueError(
                    f"[[robot.joints]] must be three servos with distinct IDs; {servo_ids}"
                )
            units = self.robot.bus_watchdog_s / 0.02
            if abs(units - round(units)) > 1e-9:
                raise ValueError("[robot] bus_watchdog_s must be a multiple of 0.02 s")
        if kind == "hardware":
            if not self.robot.port:
                raise ValueError("a hardware rig needs [robot] port")
            if len(self.cameras) < 2:
                raise ValueError("a hardware rig needs at least two [[cameras]]")
            sizes = {(c.width, c.height) for c in self.cameras}
            if len(sizes) != 1:
                raise ValueError(f"every camera must deliver one image size; got {sizes}")
            for c in self.cameras:
                if c.kind == "opencv" and c.source is None:
                    raise ValueError(f"camera {c.id!r}: an opencv camera needs a source")
            ids = [c.id for c in self.cameras]
            if len(set(ids)) != len(ids):
                raise ValueError(f"camera ids must be unique; got {ids}")
        elif self.cameras:
            raise ValueError(f"[[cameras]] are for hardware rigs; a {kind} rig renders its own")
        return self


def _require_finite(value: object, path: str) -> None:
    """Refuse NaN and Inf anywhere in ``value``, naming the key."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{path}: {value} is not allowed (NaN and Inf are refused)")
    if isinstance(value, dict):
        for k, v in value.items():
            _require_finite(v, f"{path}.{k}")
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _require_finite(v, f"{path}[{i}]")


def load_rig_file(path: Path) -> RigFile:
    """Read and validate a rig file.

    Raises:
        ValueError: unreadable TOML, an invalid value, or an inconsistent rig (the message
            names the key). A file of bare simulator keys (the bench's old ``--rig``
            format) is refused with the hint to put them under ``[sim]``.
    """
    try:
        doc = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"cannot read rig file {path}: {exc}") from None
    stray = sorted(set(doc) - set(RigFile.model_fields))
    if stray:
        raise ValueError(
            f"rig file {path}: unknown rig parameter(s) {stray}; simulator parameters "
            "(RigConfig fields) go under [sim], e.g. [sim.dynamics] (docs/rig-files.md)"
        )
    try:
        return RigFile.model_validate(doc).check()
    except ValidationError as exc:
        raise ValueError(f"rig file {path}: {exc}") from None
