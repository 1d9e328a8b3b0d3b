"""What the console runs on: the simulated rig (default), the firmware emulator over a
serial link, or real hardware — built from the settings and the rig file."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from app.settings import Settings
from controller.experiments import profile_config, with_overrides
from controller.hardware import Rig
from controller.kinematics import DeltaGeometry
from controller.sim.rig import RigConfig, SimRig, Truth
from controller.sim.scenes import Scene, StaticScene

__all__ = ["STAND_MM", "RigSetup", "SimWorld", "build_rig", "sim_rig_config"]

# the ring's stand when no trial moves it: in the workspace, below the robot's home
STAND_MM = (30.0, -20.0, -400.0)


class SimWorld(Protocol):
    """What only a simulated world offers: a scene that moves the target, and ground truth."""

    target_visible: bool

    def set_scene(self, scene: Scene, t0: float) -> None: ...

    def truth_at(self, t: float) -> Truth: ...

    def true_image_points(self, X: ArrayLike) -> NDArray[np.float64]: ...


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
        status: the hardware's counters (serial link, cameras) for ``GET /api/status``.
        close: releases the hardware.
    """

    rig: Rig
    kind: str
    rig_id: str
    camera_ids: tuple[str, ...]
    image_size: tuple[int, int]
    geom: DeltaGeometry
    period_s: float
    exposure_s: float
    world: SimWorld | None = None
    true_cameras: tuple[Any, ...] | None = None
    status: Callable[[], dict[str, Any]] = field(default=lambda: {})
    close: Callable[[], None] = field(default=lambda: None)


def sim_rig_config(settings: Settings) -> RigConfig:
    """The simulated rig: the settings' profile with the rig file's overrides."""
    config = profile_config(settings.profile)
    if settings.rig_file is not None:
        try:
            overrides = tomllib.loads(settings.rig_file.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"cannot read rig file {settings.rig_file}: {exc}") from None
        config = with_overrides(config, overrides)
    return config


def build_rig(settings: Settings) -> RigSetup:
    """The simulated rig of the settings (the default whenever no hardware is configured)."""
    config = sim_rig_config(settings)
    rig = SimRig(
        config,
        true_robot=SimRig.draw_robot(config, settings.robot_seed),
        noise_seed=settings.robot_seed + 1,
        scene=StaticScene(position=STAND_MM),
    )
    return RigSetup(
        rig=rig,
        kind="sim",
        rig_id=f"sim-{settings.profile}-seed{settings.robot_seed}",
        camera_ids=tuple(f"sim-cam{c}" for c in range(len(rig.cameras))),
        image_size=(config.width, config.height),
        geom=config.nominal,
        period_s=config.period_s,
        exposure_s=config.exposure_s,
        world=rig,
        true_cameras=tuple(rig.cameras),
    )
