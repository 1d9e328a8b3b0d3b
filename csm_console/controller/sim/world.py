"""The simulated world a rig file asks for: the project's own or MuJoCo's
(``RigConfig.engine``, the rig file's ``[sim] engine``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from numpy.typing import ArrayLike

from csm_console.controller.sim.rig import RigConfig, SimRig
from csm_console.controller.sim.robot import TrueRobot
from csm_console.controller.sim.scenes import Scene

if TYPE_CHECKING:  # the optional extra is imported only when a rig asks for it
    from csm_console.controller.sim.mujoco_world.rig import MujocoRig

__all__ = ["engine_name", "make_world", "worker_start_method"]


def make_world(
    config: RigConfig,
    *,
    true_robot: TrueRobot,
    noise_seed: int,
    scene: Scene | None = None,
    start_p: ArrayLike | None = None,
    t0: float = 0.0,
) -> SimRig | MujocoRig:
    """The world of ``config.engine``, with :class:`SimRig`'s arguments: a
    :class:`SimRig`, or a :class:`csm_console.controller.sim.mujoco_world.rig.MujocoRig` (the same
    protocols; imported only when asked for, since ``mujoco`` is an optional extra)."""
    if config.engine == "mujoco":
        from csm_console.controller.sim.mujoco_world.rig import MujocoRig

        return MujocoRig(
            config,
            true_robot=true_robot,
            noise_seed=noise_seed,
            scene=scene,
            start_p=start_p,
            t0=t0,
            params=config.mujoco,
        )
    return SimRig(
        config, true_robot=true_robot, noise_seed=noise_seed, scene=scene, start_p=start_p, t0=t0
    )


def engine_name(config: RigConfig) -> str:
    """The engine and its version: ``own`` or ``mujoco <version>``."""
    if config.engine == "mujoco":
        from csm_console.controller.sim.mujoco_world.rig import engine_version

        return engine_version()
    return "own"


def worker_start_method(config: RigConfig) -> str | None:
    """How worker processes that build this world must start: ``"spawn"`` for MuJoCo's
    (its EGL renderer, Mesa's llvmpipe, keeps threads that a fork does not copy: a forked
    worker waits for them for ever when it makes its own context, as the bench's did
    after the pre-plan had rendered in the parent), None for the platform's default."""
    return "spawn" if config.engine == "mujoco" else None
