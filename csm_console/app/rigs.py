"""What the console runs on: the simulated rig (default), the firmware emulator over a
serial link, or real hardware — built from the settings and the rig file."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from csm_console.app.rigfile import (
    ControlSection,
    DynamixelJointSection,
    RigFile,
    RobotSection,
    load_rig_file,
)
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
from csm_console.controller.hardware.basler_camera import BaslerCamera, BaslerSettings
from csm_console.controller.hardware.dynamixel_table import JointConfig
from csm_console.controller.hardware.opencv_camera import CameraSettings, OpenCVCamera
from csm_console.controller.hardware.serial_rig import HardwareRig
from csm_console.controller.hardware.serial_robot import SerialRobot
from csm_console.controller.math.kinematics import DeltaGeometry, as_point
from csm_console.controller.sim.dynamixel_bus import BusConfig, DynamixelBus
from csm_console.controller.sim.emulated_rig import EmulatedRig
from csm_console.controller.sim.firmware import FirmwareConfig, FirmwareEmulator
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

if TYPE_CHECKING:  # the driver imports pyserial (termios, fcntl): only when one is built
    from csm_console.controller.hardware.dynamixel_robot import DynamixelRobot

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


def _drive(robot: RobotSection) -> DriveLimits:
    """The drives' limits as the rig file's ``[robot]`` table states them."""
    return DriveLimits(
        max_joint_speed=robot.max_joint_speed_rad_s,
        max_joint_accel=robot.max_joint_accel_rad_s2,
        joint_limits=robot.joint_limits_rad,
    )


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
    and the sweep's for now (its frames take about 130 ms of rendering per 48 ms cycle,
    docs/mujoco.md), and a console that ran the project's own world in its place would
    show something else than the rig file says.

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
    if rigfile.robot.kind == "dynamixel":
        return _dynamixel_emulator(rigfile, world, clock, name, common)
    # the firmware emulator drives the world's robot; the controller reaches it through
    # the real serial code path over a pty
    emulator = FirmwareEmulator(
        world.robot, config=FirmwareConfig(watchdog_s=rigfile.robot.watchdog_s), clock=clock.now
    )
    master, slave = open_pty()
    emulator.attach(master)
    emulator.start()
    robot = SerialRobot(
        slave, baudrate=rigfile.robot.baudrate, link_timeout_s=rigfile.robot.link_timeout_s
    )
    try:
        robot.connect()
    except Exception:
        emulator.close()
        raise
    rig = EmulatedRig(world, emulator, robot, clock)
    return RigSetup(
        rig=rig,
        rig_id=rigfile.rig.id or f"emulator-{name}",
        world=rig,
        **common,
    )


def _dynamixel_joints(robot: RobotSection) -> tuple[JointConfig, ...]:
    """The rig file's servos (default IDs 1, 2, 3, direct drive, zero at 2048 ticks)."""
    given = robot.joints or [DynamixelJointSection(id=i) for i in (1, 2, 3)]
    return tuple(
        JointConfig(
            id=j.id,
            sign=j.sign,
            gear_ratio=j.gear_ratio,
            zero_ticks=j.zero_ticks,
            max_speed_rad_s=j.max_speed_rad_s or robot.max_joint_speed_rad_s,
            limits_rad=j.limits_rad or robot.joint_limits_rad,
        )
        for j in given
    )


def _dynamixel_robot(robot: RobotSection, url: str) -> DynamixelRobot:
    from csm_console.controller.hardware.dynamixel_robot import DynamixelRobot

    return DynamixelRobot(
        url,
        _dynamixel_joints(robot),
        baudrate=robot.baudrate,
        bus_period_s=robot.bus_period_s,
        bus_watchdog_s=robot.bus_watchdog_s,
        link_timeout_s=robot.link_timeout_s,
        return_delay_s=robot.return_delay_us * 1e-6,
    )


def _dynamixel_emulator(
    rigfile: RigFile, world: SimRig, clock: WakeClock, name: str, common: dict[str, Any]
) -> RigSetup:
    """The world's robot behind emulated Dynamixel servos on a pty, driven through the
    official SDK exactly as on hardware."""
    joints = _dynamixel_joints(rigfile.robot)
    bus = DynamixelBus(
        world.robot, joints, config=BusConfig(baudrate=rigfile.robot.baudrate), clock=clock.now
    )
    master, slave = open_pty()
    bus.attach(master)
    bus.start()
    drive = _dynamixel_robot(rigfile.robot, slave)
    try:
        drive.connect()
    except Exception:
        bus.close()
        raise
    rig = EmulatedRig(world, bus, drive, clock, status_key="dynamixel")
    return RigSetup(
        rig=rig,
        rig_id=rigfile.rig.id or f"dynamixel-emulator-{name}",
        world=rig,
        **common,
    )


def _hardware(rigfile: RigFile, clock: WakeClock, detector: DetectorConfig) -> RigSetup:
    assert rigfile.robot.port is not None  # RigFile.check
    robot: SerialRobot | DynamixelRobot

    if rigfile.robot.kind == "dynamixel":
        robot = _dynamixel_robot(rigfile.robot, rigfile.robot.port)
    else:
        robot = SerialRobot(
            rigfile.robot.port,
            baudrate=rigfile.robot.baudrate,
            link_timeout_s=rigfile.robot.link_timeout_s,
        )
    robot.connect()
    cameras: list[OpenCVCamera | BaslerCamera] = []
    for cam in rigfile.cameras:
        camera: OpenCVCamera | BaslerCamera
        if cam.kind in ("pylon", "basler"):
            camera = BaslerCamera(
                BaslerSettings(
                    serial_number=cam.serial_number,
                    user_name=cam.user_name,
                    width=cam.width,
                    height=cam.height,
                    offset_x=cam.offset_x,
                    offset_y=cam.offset_y,
                    exposure_us=cam.exposure_us,
                    gain_db=cam.gain_db,
                    fps=cam.fps,
                    trigger=cam.trigger,
                    trigger_line=cam.trigger_line,
                    trigger_edge=cam.trigger_edge,
                    emulator_images=cam.emulator_images,
                ),
                name=cam.id,
            )
        else:
            assert cam.source is not None  # RigFile.check
            camera = OpenCVCamera(
                CameraSettings(
                    source=cam.source,
                    width=cam.width,
                    height=cam.height,
                    fps=cam.fps,
                    exposure=cam.exposure,
                    loop=cam.loop,
                )
            )
        camera.start()
        cameras.append(camera)
    for camera in cameras:  # a Basler camera opens in its grab thread: let it connect
        if isinstance(camera, BaslerCamera):
            camera.wait_frame(timeout=5.0)
    size = (rigfile.cameras[0].width, rigfile.cameras[0].height)
    period = rigfile.rig.period_s or 0.048
    exposure = rigfile.rig.exposure_s or 0.0
    key = "dynamixel" if rigfile.robot.kind == "dynamixel" else "serial"
    rig = HardwareRig(
        robot, cameras, clock, period, size, _drive(rigfile.robot), exposure, status_key=key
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
