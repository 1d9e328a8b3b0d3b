"""What the console runs on: the simulated rig (default), the firmware emulator over a
serial link, or real hardware — built from the settings and the rig file."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

from csm_console.app import devices
from csm_console.app.devices import RobotSection
from csm_console.app.rigfile import ControlSection, RigFile, load_rig_file
from csm_console.app.settings import Settings
from csm_console.controller.control.clocks import PacedClock
from csm_console.controller.control.rig import (
    Closeable,
    DriveFaults,
    DriveLimits,
    Drives,
    ReportsStatus,
    Rig,
    SimulatedWorld,
)
from csm_console.controller.control.safety import SafetyLimits
from csm_console.controller.hardware.serial_rig import HardwareRig, HomingDrive, HomingHardwareRig
from csm_console.controller.math.kinematics import DeltaGeometry, as_point
from csm_console.controller.sim.emulated_rig import EmulatedRig, HomingEmulatedRig
from csm_console.controller.sim.links import open_pty
from csm_console.controller.sim.rig import RigConfig, SimRig
from csm_console.controller.sim.scenes import StaticScene
from csm_console.controller.study.experiments import profile_config, with_overrides
from csm_console.controller.vision.detector import DetectorConfig

__all__ = [
    "STAND_MM",
    "RigSetup",
    "WakeClock",
    "build_rig",
    "require_console_engine",
    "sim_world_config",
]

# the ring's stand when no trial moves it: in the workspace, below the robot's home
STAND_MM = (30.0, -20.0, -400.0)


@dataclass
class RigSetup:
    """A rig with everything the runtime needs to know about it.

    Attributes:
        rig: what the control loop drives.
        kind: "sim", "emulator" or "hardware".
        rig_id: identity stored with pre-plans and trials (a pre-plan of another rig is
            refused).
        camera_ids: one per camera, in order.
        image_size: (width, height) of every camera, px.
        geom: the nominal kinematic model.
        period_s, exposure_s: the control period and the cameras' exposure, s.
        world: the simulated scene and ground truth, or None on real hardware.
        true_cameras: the simulated cameras (for the 3D view), or None.
        clock: the loop's clock (the rig's time).
        detector: marker detector settings; control: the rig file's controller choice;
        safety: joint-limit and singularity margins around the rig's drive limits
            (``safety.drive``, which also saturates the controllers' commands).
        home_mm: the protocols' start pose (the simulated rig's home), shape (3,), mm,
            base frame; None: the default home of ``geom``.

    The rig's optional capabilities (:mod:`csm_console.controller.control.rig`) are reached through
    the methods below, each a no-op on a rig without it.
    """

    rig: Rig
    kind: str
    clock: WakeClock
    rig_id: str
    camera_ids: tuple[str, ...]
    image_size: tuple[int, int]
    geom: DeltaGeometry
    period_s: float
    exposure_s: float
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    control: ControlSection = field(default_factory=ControlSection)
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    world: SimulatedWorld | None = None
    true_cameras: tuple[Any, ...] | None = None
    home_mm: tuple[float, float, float] | None = None

    def status(self) -> dict[str, Any]:
        """The hardware's counters (serial link, cameras) for ``GET /api/status``."""
        return self.rig.status() if isinstance(self.rig, ReportsStatus) else {}

    def close(self) -> None:
        """Releases the hardware."""
        if isinstance(self.rig, Closeable):
            self.rig.close()

    def enable(self) -> None:
        """Enables the motor drives (an operator's start)."""
        if isinstance(self.rig, Drives):
            self.rig.enable()

    def disable(self) -> None:
        """Disables the motor drives (the end of a stop)."""
        if isinstance(self.rig, Drives):
            self.rig.disable()

    def drive_fault(self) -> str | None:
        """A fault the drives latched themselves (a Dynamixel hardware error), naming the
        joint; None when there is none."""
        return self.rig.drive_fault() if isinstance(self.rig, DriveFaults) else None

    def reset_drives(self) -> None:
        """The operator's Reset on the drives (reboots a faulted Dynamixel)."""
        if isinstance(self.rig, DriveFaults):
            self.rig.reset_drives()


class WakeClock(PacedClock):
    """The loop's real clock, remembering when the loop last woke (to time its busy
    part and to stamp captures); a simulated rig's pre-plan paces it faster than real
    time (``PacedClock.pace``)."""

    def __init__(self) -> None:
        super().__init__()
        self.woke_at = time.perf_counter()
        self.woke_wall = time.time()

    def sleep_until(self, t: float) -> None:
        super().sleep_until(t)
        self.woke_at = time.perf_counter()
        self.woke_wall = time.time()


def _sim_drive(robot: RobotSection, world: DriveLimits) -> DriveLimits:
    """A simulated robot's drives: the rig file's speed limit, if lower, and the
    simulated dynamics' acceleration and joint range."""
    return replace(world, max_joint_speed=min(robot.max_joint_speed_rad_s, world.max_joint_speed))


def _nominal(rigfile: RigFile, default: DeltaGeometry) -> DeltaGeometry:
    given = {k: v for k, v in rigfile.geometry.model_dump().items() if v is not None}
    return replace(default, **given) if given else default


def sim_world_config(rigfile: RigFile, settings: Settings) -> tuple[RigConfig, int, str]:
    """The simulated world's parameters: (config, robot seed, profile); the rig file's
    ``[sim]`` profile and robot seed win over the settings'."""
    file_profile, file_seed, overrides = rigfile.world_overrides()
    profile = file_profile or settings.profile
    seed = settings.robot_seed if file_seed is None else file_seed
    return with_overrides(profile_config(profile), overrides), seed, profile


def require_console_engine(config: RigConfig) -> None:
    """Refuse a simulated world the console cannot run: the MuJoCo world is the bench's
    and the sweep's for now (the console does not build it yet: its frames took about
    130 ms of rendering per 48 ms cycle, about 16 ms since its markers' pass renders
    boxes, docs/mujoco.md), and a console that ran the project's own world in its place
    would show something else than the rig file says.

    Raises:
        ValueError: ``config.engine`` is not the project's own world.
    """
    if config.engine != "own":
        raise ValueError(
            f"[sim] engine = {config.engine!r} runs in `csm-console bench` and `sweep` only; "
            "the console runs the project's own simulated world (remove the key to use it; "
            "docs/mujoco.md)"
        )


def build_rig(settings: Settings) -> RigSetup:
    """The rig of the settings' rig file; the simulated rig when there is none.

    Raises:
        ValueError: an invalid rig file.
        ConnectionError, TimeoutError: the robot's serial link could not be opened.
    """
    rigfile = load_rig_file(settings.rig_file) if settings.rig_file else RigFile()
    kind = rigfile.rig.kind
    clock = WakeClock()
    detector = DetectorConfig(**rigfile.detector)
    if kind == "hardware":
        return _hardware(rigfile, clock, detector)
    config, seed, profile = sim_world_config(rigfile, settings)
    require_console_engine(config)
    world = SimRig(
        config,
        true_robot=SimRig.draw_robot(config, seed),
        noise_seed=seed + 1,
        scene=StaticScene(position=STAND_MM),
    )
    common: dict[str, Any] = {
        "kind": kind,
        "camera_ids": tuple(f"sim-cam{c}" for c in range(len(world.cameras))),
        "image_size": (config.width, config.height),
        "geom": config.nominal,
        "period_s": config.period_s,
        "exposure_s": config.exposure_s,
        "clock": clock,
        "detector": detector,
        "control": rigfile.control,
        "safety": SafetyLimits(drive=_sim_drive(rigfile.robot, world.drive_limits)),
        "true_cameras": tuple(world.cameras),
        "home_mm": as_point(config.home()),
    }
    # a pre-plan models each camera: rigs with other camera counts keep theirs apart
    n_cameras = len(world.cameras)
    name = f"{profile}-seed{seed}" + ("" if n_cameras == 2 else f"-{n_cameras}cams")
    if kind == "sim":
        return RigSetup(rig=world, rig_id=rigfile.rig.id or f"sim-{name}", world=world, **common)
    return _emulator(rigfile, world, clock, name, common)


def _emulator(
    rigfile: RigFile, world: SimRig, clock: WakeClock, name: str, common: dict[str, Any]
) -> RigSetup:
    """The world's robot behind its driver's emulator on a pty, reached through the
    driver exactly as on hardware (the firmware emulator and the serial link, emulated
    Dynamixel servos and the official SDK, …)."""
    driver = devices.robot_driver(rigfile.robot.kind)
    if driver.emulator is None:
        raise ValueError(f"[robot] kind = {driver.kind!r} has no emulator: use a hardware rig")
    emulator = driver.emulator.start(rigfile.robot, world.robot, clock.now)
    if isinstance(emulator, devices.PortedDevice):  # the simavr harness: its own pty
        emulator.start()
        port = emulator.port
    else:
        master, port = open_pty()
        emulator.attach(master)
        emulator.start()
    robot = driver.open(rigfile.robot, port)
    try:
        robot.connect()
    except Exception:
        emulator.close()
        raise
    # drives that home themselves make a rig that homes (rig.Homing)
    kind = HomingEmulatedRig if isinstance(robot, HomingDrive) else EmulatedRig
    rig = kind(world, emulator, robot, clock, status_key=driver.kind)
    return RigSetup(
        rig=rig,
        rig_id=rigfile.rig.id or f"{driver.emulator.rig_id}-{name}",
        world=rig,
        **common,
    )


def _hardware(rigfile: RigFile, clock: WakeClock, detector: DetectorConfig) -> RigSetup:
    assert rigfile.robot.port is not None  # RigFile.check
    driver = devices.robot_driver(rigfile.robot.kind)
    robot = driver.open(rigfile.robot, rigfile.robot.port)
    robot.connect()
    cameras = []
    for section in rigfile.cameras:
        cameras.append(devices.camera_driver(section.kind).open(section))
    for section, camera in zip(rigfile.cameras, cameras, strict=True):
        ready = devices.camera_driver(section.kind).ready
        if ready is not None:
            ready(camera)
    size = (rigfile.cameras[0].width, rigfile.cameras[0].height)
    period = rigfile.rig.period_s or 0.048
    exposure = rigfile.rig.exposure_s or 0.0
    kind = HomingHardwareRig if isinstance(robot, HomingDrive) else HardwareRig
    rig = kind(
        robot,
        cameras,
        clock,
        period,
        size,
        rigfile.robot.drive_limits(),
        exposure,
        status_key=driver.kind,
    )
    return RigSetup(
        rig=rig,
        kind="hardware",
        rig_id=rigfile.rig.id or f"hardware-{rigfile.robot.port}".replace("/", "_"),
        camera_ids=tuple(c.id for c in rigfile.cameras),
        image_size=size,
        geom=_nominal(rigfile, DeltaGeometry()),
        period_s=period,
        exposure_s=exposure,
        clock=clock,
        detector=detector,
        control=rigfile.control,
        safety=SafetyLimits(drive=rig.drive_limits),
    )
