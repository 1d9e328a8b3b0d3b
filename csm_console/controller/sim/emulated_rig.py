"""The simulated world whose robot is behind a real serial link: the hardware code path
without hardware.

:class:`EmulatedRig` implements :class:`csm_console.controller.control.rig.Rig`: the simulated world
(scene, cameras, ground truth) whose robot is driven by an emulator (:class:`RobotEmulator`: a
``FirmwareEmulator``, or a Dynamixel bus emulator) at the other end of a serial link,
reached through the same drivers as on hardware.

Time: the loop's clock (seconds since the loop started) is the rig's time; telemetry
stamped with ``time.monotonic()`` is converted with the clock's origin.
"""

from __future__ import annotations

import time
from contextlib import AbstractContextManager
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.clocks import RealClock
from csm_console.controller.control.rig import Observation
from csm_console.controller.hardware.serial_rig import HomingRig, JointDrive, _SerialRobotRig
from csm_console.controller.sim.rig import SimRig, Truth
from csm_console.controller.sim.robot import SimRobot
from csm_console.controller.sim.scenes import Scene

__all__ = ["EmulatedRig", "HomingEmulatedRig", "RobotEmulator"]


class RobotEmulator(Protocol):
    """An emulator driving the simulated world's robot in real time (its thread owns the
    robot; read it under ``lock``)."""

    @property
    def lock(self) -> AbstractContextManager[Any]: ...

    @property
    def robot(self) -> SimRobot: ...

    def true_time(self) -> float: ...

    def status(self) -> dict[str, object]: ...

    def close(self) -> None: ...


class EmulatedRig(_SerialRobotRig):
    """The simulated world, its robot behind the firmware emulator and a serial link.

    The frames are rendered from the emulator's true robot (under its lock); the
    controller's encoders and commands go through ``robot`` (a :class:`SerialRobot`
    talking to ``emulator``), exactly as on hardware.

    Args:
        world: the simulated rig; its ``robot`` must be the emulator's robot.
        emulator: the firmware emulator (started, running on ``clock``).
        robot: the serial robot connected to the emulator.
        clock: the loop's clock (the emulator's too).
    """

    def __init__(
        self,
        world: SimRig,
        emulator: RobotEmulator,
        robot: JointDrive,
        clock: RealClock,
        status_key: str = "serial",
    ) -> None:
        if world.robot is not emulator.robot:
            raise ValueError("the world's robot must be the emulator's robot")
        super().__init__(robot, clock, world.config.period_s, world.drive_limits, status_key)
        self.world = world
        self.emulator = emulator
        self.cameras = world.cameras

    # the simulated world (scene, ground truth): csm_console.controller.control.rig.SimulatedWorld
    @property
    def target_visible(self) -> bool:
        return self.world.target_visible

    @target_visible.setter
    def target_visible(self, visible: bool) -> None:
        self.world.target_visible = visible

    def set_scene(self, scene: Scene, t0: float) -> None:
        self.world.set_scene(scene, t0)

    def truth_at(self, t: float) -> Truth:
        with self.emulator.lock:
            return self.world.truth_at(min(t, self.emulator.robot.t))

    def true_image_points(self, X: ArrayLike) -> FloatArray:
        return self.world.true_image_points(X)

    def advance_to(self, t: float) -> None:
        """Wait (briefly) until the emulator's robot has reached ``t``."""
        deadline = time.monotonic() + 0.05
        while self.emulator.true_time() < t and time.monotonic() < deadline:
            time.sleep(0.0005)

    def capture(self, t: float) -> Observation:
        # only the robot's history is read under the emulator's lock; rendering is not
        with self.emulator.lock:
            t = min(t, self.emulator.robot.t)
            times = np.minimum(self.world.exposure_times(t), self.emulator.robot.t)
            ee = self.world.robot.positions_at(times)
        frames, t_mid = self.world.render(times, ee)
        return Observation(
            t=t,
            frames=frames,
            frame_times=tuple(t_mid for _ in frames),
            encoders=self.encoders(t),
        )

    def status(self) -> dict[str, Any]:
        return {**super().status(), "emulator": self.emulator.status()}

    def close(self) -> None:
        self._stop_at_close()
        self.robot.close()
        self.emulator.close()


class HomingEmulatedRig(HomingRig, EmulatedRig):
    """:class:`EmulatedRig` whose drives home themselves (the firmware emulator's and the
    firmware's HOME): :class:`csm_console.controller.control.rig.Homing`."""
