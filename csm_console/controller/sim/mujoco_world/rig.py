"""The MuJoCo rig: the same protocols as the project's simulated rig
(:class:`csm_console.controller.sim.rig.SimRig`), on MuJoCo's physics and images.

It implements :class:`csm_console.controller.control.rig.Rig`,
:class:`~csm_console.controller.control.rig.HasDriveLimits`,
:class:`~csm_console.controller.control.rig.SimulatedWorld` and
:class:`~csm_console.controller.control.rig.Closeable`. The controller gets rendered frames and
encoder readings only; ground truth (``truth_at``) comes from MuJoCo's sites ``ee`` (the platform's
centre) and ``target``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.rig import Observation
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.sim.camera_model import PinholeCamera
from csm_console.controller.sim.mujoco_params import MujocoParams
from csm_console.controller.sim.mujoco_world.cameras import MujocoCameras
from csm_console.controller.sim.mujoco_world.mjcf import build_mjcf
from csm_console.controller.sim.mujoco_world.physics import MM, MujocoRobot
from csm_console.controller.sim.render import marker_normal_towards
from csm_console.controller.sim.rig import RigConfig, Truth
from csm_console.controller.sim.robot import TrueRobot
from csm_console.controller.sim.scenes import Scene, StaticScene

__all__ = ["MujocoRig", "build_model", "engine_version"]


def engine_version() -> str:
    """``mujoco <version>``: the engine the world runs on."""
    return f"mujoco {mujoco.__version__}"


@dataclass(frozen=True)
class _World:
    model: mujoco.MjModel
    marker_normal: FloatArray
    cameras: tuple[PinholeCamera, ...]


def build_model(
    config: RigConfig, true_robot: TrueRobot, params: MujocoParams, *, offsamples: int = 4
) -> tuple[mujoco.MjModel, FloatArray]:
    """The compiled MuJoCo model of ``true_robot`` in front of ``config``'s cameras, and
    the markers' facing direction (shape (3,), base frame)."""
    cams = config.cameras()
    centre = np.asarray(config.nominal.workspace_center)
    normal = marker_normal_towards(centre, np.array([c.position for c in cams]))
    xml = build_mjcf(
        true_robot,
        params,
        cams,
        disc=config.disc,
        ring=config.ring,
        marker_normal=normal,
        render=config.render,
        platform_mm=config.home(),
        joint_limits=config.dynamics.joint_limits,
        offsamples=offsamples,
    )
    return mujoco.MjModel.from_xml_string(xml), normal


class MujocoRig:
    """A drawn robot as MuJoCo physics in front of MuJoCo's cameras, with a scene.

    Args:
        config: the rig's parameters (cameras, markers, timing, encoders, the drives'
            transport delay and joint range); its ``dynamics`` servo model is not used:
            MuJoCo integrates the drives of ``params``.
        true_robot: the robot as built.
        noise_seed: seeds the read noise.
        scene, start_p, t0: as :class:`csm_console.controller.sim.rig.SimRig`'s.
        params: the world's masses, drives and solver.
    """

    def __init__(
        self,
        config: RigConfig,
        *,
        true_robot: TrueRobot,
        noise_seed: int,
        scene: Scene | None = None,
        start_p: ArrayLike | None = None,
        t0: float = 0.0,
        params: MujocoParams | None = None,
    ) -> None:
        self.config = config
        self.true_robot = true_robot
        self.params = params or MujocoParams()
        self.model, self.marker_normal = build_model(config, true_robot, self.params)
        self.cameras = config.cameras()
        self.scene: Scene = scene or StaticScene()
        self.target_visible = True
        self.t0 = t0
        start = np.asarray(start_p if start_p is not None else config.home(), dtype=np.float64)
        self.robot = MujocoRobot(
            self.model,
            true_robot,
            self.params,
            encoder_resolution_deg=config.dynamics.encoder_resolution_deg,
            start_p=start,
            t0=t0,
        )
        rng = np.random.default_rng(noise_seed)
        self.imager = MujocoCameras(
            self.model,
            self.cameras,
            read_noise=config.render.read_noise,
            rng=rng,
            disc_level=config.render.disc_level,
            ring_level=config.render.ring_level,
        )

    @property
    def t(self) -> float:
        return self.robot.t

    @property
    def engine(self) -> str:
        return engine_version()

    @property
    def drive_limits(self) -> DriveLimits:
        """The drives' rated limits: the speed limit of their ``ctrlrange``, the
        acceleration of the torque limit on the arm's inertia at rest (gravity and
        friction take some of it; the pose changes it), the rig's joint range."""
        p = self.params
        accel = p.joint_peak_torque / _reference_inertia(self)
        return DriveLimits(p.joint_max_speed, float(accel), self.config.dynamics.joint_limits)

    def close(self) -> None:
        self.imager.close()

    def set_scene(self, scene: Scene, t0: float) -> None:
        self.scene = scene
        self.t0 = t0

    def target_at(self, t: ArrayLike) -> FloatArray:
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        return self.scene.target_at(np.maximum(tt - self.t0, 0.0))

    def command(self, q_dot: ArrayLike, t_effective: float) -> None:
        """Queue a command; the drives apply it ``command_delay_s`` after ``t_effective``
        and hold it until the next one."""
        self.robot.command(q_dot, t_effective + self.config.dynamics.command_delay_s)

    def advance_to(self, t: float) -> None:
        self.robot.advance_to(t)

    def exposure_times(self, t: float) -> FloatArray:
        cfg = self.config
        start = max(t - cfg.camera_latency_s, self.robot.t_start)
        out: FloatArray = start + np.linspace(0.0, cfg.exposure_s, cfg.exposure_samples)
        return out

    def capture(self, t: float) -> Observation:
        """Frames exposed over [t − latency, t − latency + exposure] (MuJoCo renders at
        the exposure's instants, averaged) and the encoders latched at t; stamped
        t + exposure / 2 as :class:`csm_console.controller.sim.rig.SimRig` stamps them."""
        times = self.exposure_times(t)
        qpos = [self.robot.qpos_at(float(s)) for s in times]
        targets: list[FloatArray | None]
        if self.target_visible:
            targets = [row * MM for row in self.target_at(times)]
        else:
            targets = [None] * len(times)
        frames = self.imager.frames(qpos, targets)
        stamp = t + 0.5 * self.config.exposure_s
        return Observation(
            t=t,
            frames=frames,
            frame_times=tuple(stamp for _ in frames),
            encoders=self.robot.encoders_at(t),
        )

    def truth_at(self, t: float) -> Truth:
        """Ground truth from MuJoCo: the site ``ee`` of the recorded state at ``t`` and
        the scene's target."""
        return Truth(t=t, end_effector=self.robot.ee_at(t), target=self.target_at(t)[0])

    def true_image_points(self, X: ArrayLike) -> FloatArray:
        """True (distorted) projections of base-frame points in every camera, shape
        (n_cams, ..., 2), px."""
        return np.stack([cam.project(X) for cam in self.cameras])


def _reference_inertia(rig: MujocoRig) -> float:
    """The arms' inertia at the start pose for a common motion of the three joints
    (kinetic energy of a unit speed of each), kg·m²."""
    return symmetric_inertia(rig.robot)


def symmetric_inertia(robot: MujocoRobot) -> float:
    """Each joint's share of the mechanism's inertia, at the robot's current pose, for
    the three joints turning together at unit speed: 2·KE / 3, kg·m². The platform's
    and the rods' inertia reach the joints through the chains (the rods' constraint
    velocities from two assembled poses a small step apart)."""
    m = robot.model
    theta = robot.theta
    saved = (robot.data.qpos.copy(), robot.data.qvel.copy(), robot.data.act.copy())
    h = 1e-6
    robot.set_pose(theta)
    q0 = robot.data.qpos.copy()
    robot.set_pose(theta + h)
    q1 = robot.data.qpos.copy()
    v = np.zeros(m.nv)
    mujoco.mj_differentiatePos(m, v, h, q0, q1)
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    mujoco.mj_forward(m, d)
    Mv = np.zeros(m.nv)
    mujoco.mj_mulM(m, d, Mv, v)
    robot.data.qpos[:], robot.data.qvel[:], robot.data.act[:] = saved
    mujoco.mj_forward(m, robot.data)
    return float(v @ Mv) / 3.0
