"""Rig files (TOML): one schema for the console and the bench (docs/rig-files.md).

``csm-console serve --rig rig.toml`` runs the console on the rig; ``csm-console bench
--rig rig.toml`` (and a sweep's ``rig.files``) run the simulated world it describes:
:meth:`RigFile.world_overrides` turns ``[sim]``, ``[geometry]``, ``[markers]`` and
``[rig]`` ``period_s``/``exposure_s`` into the simulated rig's parameters for both.
Every key is optional except, for real hardware, ``[robot] port`` and the
``[[cameras]]``; unknown keys, NaN and Inf are errors. The ``[robot]`` and
``[[cameras]]`` tables are the registered drivers' sections, chosen by their ``kind``
(:mod:`csm_console.app.devices`). ``docs/rig-real.toml`` documents
every field for a real robot; ``docs/rig-emulator.toml`` runs the real serial code path
against the firmware emulator with the simulated cameras.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import Field, ValidationError, field_validator

from csm_console.app import devices
from csm_console.app.devices import CameraSection, RobotSection
from csm_console.app.devices import Section as _Section
from csm_console.app.devices.registry import Positive
from csm_console.app.settings import GAIN_MIN_PER_S, ControllerName

__all__ = ["RigFile", "load_rig_file"]

# [robot] and [[cameras]]: the registered drivers' tables, discriminated by kind
# (csm_console.app.devices); to the type checker, what every driver's table has
if TYPE_CHECKING:
    AnyRobotSection = RobotSection
    AnyCameraSection = CameraSection
else:
    AnyRobotSection = devices.robot_section_type()
    AnyCameraSection = devices.camera_section_type()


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
    robot: AnyRobotSection = Field(default_factory=devices.default_robot_section)
    cameras: list[AnyCameraSection] = Field(default_factory=list, max_length=8)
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
        self.robot.check()
        if kind == "hardware":
            if not self.robot.port:
                raise ValueError("a hardware rig needs [robot] port")
            if len(self.cameras) < 2:
                raise ValueError("a hardware rig needs at least two [[cameras]]")
            sizes = {(c.width, c.height) for c in self.cameras}
            if len(sizes) != 1:
                raise ValueError(f"every camera must deliver one image size; got {sizes}")
            for c in self.cameras:
                c.check()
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
