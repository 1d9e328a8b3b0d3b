"""The device registry: each camera and robot driver declares its rig-file section, its
factory and its status type once, and the rig file, the rig builder and the status
schema are made from what is registered (docs/rig-files.md, "Adding a driver").

A camera driver is a :class:`CameraDriver` (its ``[[cameras]]`` table, a factory that
opens and starts the camera, the model of its ``status()``); a robot driver a
:class:`RobotDriver` (its ``[robot]`` table, a factory of the unconnected drive, the model
of its ``status()`` and, optionally, the :class:`RobotEmulator` that plays the device on a
``kind = "emulator"`` rig). The rig file's tables are discriminated unions on ``kind``
(:func:`camera_section_type`, :func:`robot_section_type`); ``GET /api/status``'s rig
counters are :func:`hardware_status_type`. Those types are built when
``csm_console.app.rigfile`` and ``csm_console.app.schemas`` are imported: a driver
registers before, at the import of its module (``csm_console.app.devices`` imports every
module of ``csm_console.app.devices.drivers``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Any, Generic, Protocol, TypeVar, Union, runtime_checkable

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag
from typing_extensions import TypedDict

from csm_console.controller.hardware.camera import Camera
from csm_console.controller.hardware.serial_rig import JointDrive
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.sim.emulated_rig import RobotEmulator as _Emulator
from csm_console.controller.sim.links import Stream
from csm_console.controller.sim.robot import SimRobot

__all__ = [
    "CameraDriver",
    "CameraSection",
    "CameraStatus",
    "Drive",
    "EmulatedDevice",
    "PortedDevice",
    "Positive",
    "RobotDriver",
    "RobotEmulator",
    "RobotSection",
    "Section",
    "StatusModel",
    "camera_driver",
    "camera_drivers",
    "camera_section_type",
    "default_robot_section",
    "hardware_status_type",
    "register_camera",
    "register_robot",
    "robot_driver",
    "robot_drivers",
    "robot_section_type",
]

_DRIVE = DriveLimits()  # the drives' defaults (csm_console.controller.math.limits)

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class Section(BaseModel):
    """A rig-file table: unknown keys, NaN and Inf refused, frozen."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class CameraSection(Section):
    """What every ``[[cameras]]`` table has; a driver's section adds its own keys and
    narrows ``kind`` to its name (and aliases)."""

    id: str = Field(pattern=r"^[\w.-]{1,64}$")
    kind: str
    width: int = Field(640, gt=0, le=8192)
    height: int = Field(480, gt=0, le=8192)
    fps: Positive | None = None

    def check(self) -> None:
        """Cross-field rules of a hardware rig's camera (pydantic checked each field).

        Raises:
            ValueError: the message names the camera and the key.
        """


class RobotSection(Section):
    """What every ``[robot]`` table has: the link and the drives' limits; a driver's
    section adds its own keys and narrows ``kind`` to its name."""

    kind: str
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

    def check(self) -> None:
        """Cross-field rules of the robot's table (pydantic checked each field).

        Raises:
            ValueError: the message names the key.
        """

    def drive_limits(self) -> DriveLimits:
        """The drives' limits as the table states them."""
        return DriveLimits(
            max_joint_speed=self.max_joint_speed_rad_s,
            max_joint_accel=self.max_joint_accel_rad_s2,
            joint_limits=self.joint_limits_rad,
        )


class StatusModel(BaseModel):
    """A device's ``status()`` as ``GET /api/status`` reports it. Keys a driver reports
    beyond the model's fields pass through unchanged."""

    model_config = ConfigDict(extra="allow")


class CameraStatus(StatusModel):
    """A camera's health, as every camera reports it
    (:class:`csm_console.controller.hardware.camera.CameraStatus`)."""

    source: str
    connected: bool = Field(description="the source is open (and not given up on)")
    ok: bool = Field(description="connected, with a fresh and changing newest frame")
    fps: float | None = Field(description="measured frame rate, Hz (null before two frames)")
    frames: int = Field(description="frames delivered since creation")
    dropped: int = Field(description="frames replaced before any caller fetched them")
    failed_reads: int = Field(description="reads that failed or gave an unusable image")
    stale: bool = Field(description="no frame yet, or the newest is too old")
    frozen: bool = Field(description="the last frames were identical")
    reconnects: int = Field(description="successful re-opens after the first connection")
    stale_events: int = Field(description="times the watchdog saw the camera go stale")
    loops: int = Field(description="times a file replay started again")
    ended: bool = Field(description="a file replay (without loop) reached its end")
    last_error: str | None = Field(description="the most recent error (kept after recovery)")
    age_s: float | None = Field(description="age of the newest frame, s")
    width: int | None
    height: int | None
    warnings: list[str] = Field(description="settings the source did not take")


class Drive(JointDrive, Protocol):
    """A robot driver as the rig builder uses it: connected once, then a
    :class:`~csm_console.controller.hardware.serial_rig.JointDrive`."""

    def connect(self) -> object: ...


class EmulatedDevice(_Emulator, Protocol):
    """An emulator as the rig builder uses it: attached to a link, then started; then
    what :class:`~csm_console.controller.sim.emulated_rig.EmulatedRig` drives."""

    def attach(self, stream: Stream) -> None: ...

    def start(self) -> object: ...


@runtime_checkable
class PortedDevice(_Emulator, Protocol):
    """An emulator that opens its own port when started (the simavr harness's pty):
    the driver connects to ``port`` instead of a pty the rig builder opens."""

    port: str

    def start(self) -> object: ...


C = TypeVar("C", bound=CameraSection)
R = TypeVar("R", bound=RobotSection)


@dataclass(frozen=True)
class CameraDriver(Generic[C]):
    """A camera driver's registration.

    Attributes:
        kind: the ``[[cameras]]`` ``kind`` that selects it.
        section: its table; its ``kind`` field is a ``Literal`` of ``kind`` and
            ``aliases``.
        status: the model of its ``status()``.
        open: builds and starts the camera of a table.
        ready: called for each camera once every camera is started (e.g. wait for the
            first frame of a camera that opens in its own thread); None: nothing to wait
            for.
        aliases: other spellings of ``kind``.
        default: the kind of a table without ``kind`` (one driver).
    """

    kind: str
    section: type[C]
    status: type[StatusModel]
    open: Callable[[C], Camera]
    ready: Callable[[Camera], None] | None = None
    aliases: tuple[str, ...] = ()
    default: bool = False


@dataclass(frozen=True)
class RobotEmulator(Generic[R]):
    """How a robot driver's device is emulated on a ``kind = "emulator"`` rig: the
    simulated world's robot behind an emulator on a pty, reached through the driver.

    Attributes:
        start: the emulator of a table, driving the world's robot on the rig's clock
            (not yet attached to a link, or one that opens its own port).
        status: the model of the emulator's ``status()``.
        rig_id: the rig id's prefix (``{rig_id}-{profile}-seed{seed}``).
    """

    start: Callable[[R, SimRobot, Callable[[], float]], EmulatedDevice | PortedDevice]
    status: type[StatusModel]
    rig_id: str


@dataclass(frozen=True)
class RobotDriver(Generic[R]):
    """A robot driver's registration.

    Attributes:
        kind: the ``[robot]`` ``kind`` that selects it; also the key of its counters in
            ``GET /api/status``'s ``rig.hardware``.
        section: its table; its ``kind`` field is ``Literal[kind]``.
        status: the model of its ``status()``.
        open: builds the driver of a table on a port (not yet connected).
        emulator: how a ``kind = "emulator"`` rig plays its device; None: not emulated.
        default: the kind of a ``[robot]`` table without ``kind`` (one driver).
    """

    kind: str
    section: type[R]
    status: type[StatusModel]
    open: Callable[[R, str], Drive]
    emulator: RobotEmulator[R] | None = None
    default: bool = False


@dataclass
class _Registry:
    cameras: dict[str, CameraDriver[Any]] = field(default_factory=dict)
    robots: dict[str, RobotDriver[Any]] = field(default_factory=dict)
    camera_kinds: dict[str, str] = field(default_factory=dict)  # kind or alias → kind


_REGISTRY = _Registry()

# the functional TypedDict of fields known at run time (pydantic needs typing_extensions')
_typed_dict: Any = TypedDict


def register_camera(driver: CameraDriver[C]) -> CameraDriver[C]:
    """Register a camera driver (at its module's import, before the console builds its
    schemas).

    Raises:
        ValueError: its kind (or an alias) is taken, or a second default.
    """
    names = (driver.kind, *driver.aliases)
    taken = [n for n in names if n in _REGISTRY.camera_kinds]
    if taken:
        raise ValueError(f"camera kind(s) {taken} are registered already")
    if driver.default and any(d.default for d in _REGISTRY.cameras.values()):
        raise ValueError("there is a default camera driver already")
    _REGISTRY.cameras[driver.kind] = driver
    for name in names:
        _REGISTRY.camera_kinds[name] = driver.kind
    return driver


def register_robot(driver: RobotDriver[R]) -> RobotDriver[R]:
    """Register a robot driver (at its module's import, before the console builds its
    schemas).

    Raises:
        ValueError: its kind is taken (or is ``cameras`` or ``emulator``, the other keys
            of the rig's counters), or a second default.
    """
    if driver.kind in _REGISTRY.robots or driver.kind in ("cameras", "emulator"):
        raise ValueError(f"robot kind {driver.kind!r} is registered already")
    if driver.default and any(d.default for d in _REGISTRY.robots.values()):
        raise ValueError("there is a default robot driver already")
    _REGISTRY.robots[driver.kind] = driver
    return driver


def camera_drivers() -> tuple[CameraDriver[Any], ...]:
    """The registered camera drivers, in registration order."""
    return tuple(_REGISTRY.cameras.values())


def robot_drivers() -> tuple[RobotDriver[Any], ...]:
    """The registered robot drivers, in registration order."""
    return tuple(_REGISTRY.robots.values())


def camera_driver(kind: str) -> CameraDriver[Any]:
    """The camera driver of a ``kind`` (or alias)."""
    return _REGISTRY.cameras[_REGISTRY.camera_kinds[kind]]


def robot_driver(kind: str) -> RobotDriver[Any]:
    """The robot driver of a ``kind``."""
    return _REGISTRY.robots[kind]


def _default(drivers: tuple[CameraDriver[Any], ...] | tuple[RobotDriver[Any], ...]) -> str:
    return next((d.kind for d in drivers if d.default), drivers[0].kind)


def default_robot_section() -> RobotSection:
    """The ``[robot]`` table of a rig file without one: the default driver's defaults."""
    section: RobotSection = robot_driver(_default(robot_drivers())).section()
    return section


def _tagged_union(
    members: dict[str, type[BaseModel]],
    tag: Callable[[Any], str | None],
    what: str,
    names: list[str] | None = None,
) -> Any:
    """``members`` as one discriminated union, the member chosen by ``tag`` (an error
    names ``names``, default the members' tags)."""
    tagged = tuple(Annotated[model, Tag(name)] for name, model in members.items())
    if len(tagged) == 1:
        return members[next(iter(members))]
    return Annotated[
        Union[tagged],  # noqa: UP007 (a union of a tuple of types)
        Discriminator(
            tag,
            custom_error_type="invalid_kind",
            custom_error_message=f"{what} must be one of {sorted(names or members)}",
        ),
    ]


def camera_section_type() -> Any:
    """One ``[[cameras]]`` table: the registered drivers' sections, chosen by ``kind``
    (or its alias; the default driver's without one)."""
    default = _default(camera_drivers())

    def kind_of(value: Any) -> str | None:
        kind = value.get("kind", default) if isinstance(value, dict) else value.kind
        return _REGISTRY.camera_kinds.get(kind) if isinstance(kind, str) else None

    members = {d.kind: d.section for d in camera_drivers()}
    return _tagged_union(members, kind_of, "[[cameras]] kind", list(_REGISTRY.camera_kinds))


def robot_section_type() -> Any:
    """The ``[robot]`` table: the registered drivers' sections, chosen by ``kind`` (the
    default driver's without one)."""
    default = _default(robot_drivers())

    def kind_of(value: Any) -> str | None:
        kind = value.get("kind", default) if isinstance(value, dict) else value.kind
        return kind if isinstance(kind, str) and kind in _REGISTRY.robots else None

    members = {d.kind: d.section for d in robot_drivers()}
    return _tagged_union(members, kind_of, "[robot] kind")


def _status_union(members: dict[str, type[StatusModel]], what: str) -> Any:
    """Status models as one union: a status carries no ``kind``, so a dict is the member
    whose required keys it holds, the one that requires the most of them (a driver's
    status that extends another's is the more specific)."""
    required = {
        name: {k for k, f in model.model_fields.items() if f.is_required()}
        for name, model in members.items()
    }
    tags: dict[type[BaseModel], str] = {model: name for name, model in members.items()}

    def kind_of(value: Any) -> str | None:
        if isinstance(value, BaseModel):
            return tags.get(type(value))
        if not isinstance(value, dict):
            return None
        fits = [name for name, keys in required.items() if keys <= value.keys()]
        return max(fits, key=lambda name: len(required[name]), default=None)

    return _tagged_union(dict(members), kind_of, what)


def hardware_status_type() -> Any:
    """``GET /api/status``'s ``rig.hardware``: each robot driver's counters under its
    kind, the emulator's under ``emulator`` and the cameras' under ``cameras`` (each key
    present only on a rig that has it; none on the simulated rig)."""
    fields: dict[str, Any] = {d.kind: d.status for d in robot_drivers()}
    emulators = {d.kind: d.emulator.status for d in robot_drivers() if d.emulator}
    if emulators:
        fields["emulator"] = _status_union(emulators, "the emulator's status")
    cameras = {d.kind: d.status for d in camera_drivers()}
    fields["cameras"] = list[_status_union(cameras, "a camera's status")]  # type: ignore[misc]
    status = _typed_dict("HardwareStatus", fields, total=False)
    status.__doc__ = (
        "the rig's device counters: each robot driver's under its kind, the emulator's "
        "and the cameras' (not on the simulated rig)"
    )
    return status
