"""The rig whose robot is behind a serial link and whose cameras are real.

:class:`HardwareRig` implements :class:`csm_console.controller.control.rig.Rig` for the control
loop: a robot's drives (:class:`JointDrive`: a ``SerialRobot``, or a
:class:`~csm_console.controller.hardware.dynamixel_robot.DynamixelRobot`) and cameras (``Camera``
protocol, e.g. :class:`OpenCVCamera`) — a real lab rig. The same drive side, with the
simulated world's cameras, is :class:`csm_console.controller.sim.emulated_rig.EmulatedRig`.

Time: the loop's clock (seconds since the loop started) is the rig's time; frames and
telemetry stamped with ``time.monotonic()`` are converted with the clock's origin.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.clocks import RealClock
from csm_console.controller.control.rig import DriveLimits, Observation
from csm_console.controller.hardware.camera import Camera

__all__ = [
    "FaultingDrive",
    "HardwareRig",
    "HomingDrive",
    "HomingHardwareRig",
    "HomingRig",
    "JointDrive",
]

log = logging.getLogger(__name__)


class _Reading(Protocol):
    @property
    def host_time_s(self) -> float: ...

    @property
    def encoders(self) -> FloatArray: ...

    @property
    def velocities(self) -> FloatArray: ...


class JointDrive(Protocol):
    """The robot's drives as the rigs use them (``SerialRobot`` and the Dynamixel
    driver): the newest encoder reading, velocity commands, enable and stop."""

    @property
    def connected(self) -> bool: ...

    def latest_telemetry(self) -> _Reading | None: ...

    def command(self, q_dot: ArrayLike) -> bool: ...

    def enable(self) -> None: ...

    def stop(self) -> None: ...

    def status(self) -> dict[str, Any]: ...

    def close(self) -> None: ...


@runtime_checkable
class FaultingDrive(Protocol):
    """Drives that latch faults of their own (the Dynamixel driver)."""

    def fault(self) -> str | None: ...

    def reset(self) -> None: ...


@runtime_checkable
class HomingDrive(Protocol):
    """Drives that home to endstops of their own (``SerialRobot``: the firmware's HOME)."""

    @property
    def homing(self) -> bool: ...

    def home(self) -> None: ...

    def heartbeat(self) -> bool: ...


class _SerialRobotRig:
    """What both rigs share: time from the loop's clock, encoders from the telemetry and
    commands over the serial link.

    ``status_key`` names the drives' counters in :meth:`status` ("serial", "dynamixel").
    """

    def __init__(
        self,
        robot: JointDrive,
        clock: RealClock,
        period_s: float,
        drive_limits: DriveLimits,
        status_key: str = "serial",
    ) -> None:
        self.robot = robot
        self.drive_limits = drive_limits
        self.clock = clock
        self.period_s = period_s
        self.status_key = status_key
        # loop time = monotonic − origin (RealClock counts from its construction)
        self._origin = time.monotonic() - clock.now()

    @property
    def t(self) -> float:
        return self.clock.now()

    def loop_time(self, monotonic_s: float) -> float:
        return monotonic_s - self._origin

    def encoders(self, t: float) -> FloatArray:
        """The joint angles at loop time ``t`` (s), rad, shape (3,): the newest reading
        moved on by the joint velocities it reported, over its age. The drives report on
        their own schedule (a Dynamixel bus cycle is 25 ms), so a reading is up to a
        cycle old when the control cycle starts — 50 mrad at 2 rad/s, which put the
        emulated Dynamixel drives' 30 rad/s² at 21 in the loop identification. NaN when
        the link is down or the reading is older than two periods (the controller then
        faults and commands nothing)."""
        sample = self.robot.latest_telemetry()
        if (
            sample is None
            or not self.robot.connected
            or time.monotonic() - sample.host_time_s > 2 * self.period_s
        ):
            return np.full(3, np.nan)
        age = t - self.loop_time(sample.host_time_s)
        theta = np.asarray(sample.encoders, dtype=np.float64)
        return theta + np.asarray(sample.velocities, dtype=np.float64) * age

    def command(self, q_dot: ArrayLike, t_effective: float) -> None:
        """Send now (the firmware applies a command when it arrives). A down link or a
        disabled firmware drops it: nothing moves until the operator enables."""
        q = np.asarray(q_dot, dtype=np.float64)
        if q.shape != (3,) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint velocity command must be 3 finite numbers; got {q!r}")
        if self.robot.connected:
            self.robot.command(q)

    def enable(self) -> None:
        self.robot.enable()

    def stop(self) -> None:
        if self.robot.connected:
            self.robot.stop()

    def disable(self) -> None:
        """The end of a stop: the drives hold nothing
        (:class:`csm_console.controller.control.rig.Drives`)."""
        self.stop()

    def _stop_at_close(self) -> None:
        """:meth:`stop` at shutdown: a link that fails meanwhile is no reason to keep
        the rest (the drives' own watchdog stops them without the host)."""
        try:
            self.stop()
        except (ConnectionError, TimeoutError, RuntimeError) as exc:
            log.warning("stopping the drives at close failed: %s", exc)

    def drive_fault(self) -> str | None:
        return self.robot.fault() if isinstance(self.robot, FaultingDrive) else None

    def reset_drives(self) -> None:
        """The operator's Reset on the drives (reboots a faulted Dynamixel servo).

        Raises:
            ConnectionError: the link to the drives is down: a Reset now would clear a
                fault that returns within a cycle (the encoders are NaN), so it waits
                for the link, which the driver reopens by itself.
        """
        if not self.robot.connected:
            raise ConnectionError(
                "the link to the robot's drives is down (see the rig status); Reset is "
                "refused until the driver has reconnected"
            )
        if isinstance(self.robot, FaultingDrive):
            self.robot.reset()

    def status(self) -> dict[str, Any]:
        return {self.status_key: self.robot.status()}


class HomingRig(_SerialRobotRig):
    """A rig whose drives home themselves (:class:`HomingDrive`):
    :class:`csm_console.controller.control.rig.Homing`. While they home, the loop's
    commands (rest) go out as heartbeats: the firmware moves the joints and refuses
    velocity commands, but its watchdog still wants to hear from the host."""

    robot: Any  # a JointDrive that is a HomingDrive too

    def home(self) -> None:
        """Start homing (returns once the drives have accepted it)."""
        self.robot.home()

    def homing(self) -> bool:
        return bool(self.robot.homing)

    def command(self, q_dot: ArrayLike, t_effective: float) -> None:
        if self.robot.connected and self.robot.homing:
            q = np.asarray(q_dot, dtype=np.float64)
            if q.shape != (3,) or not np.all(np.isfinite(q)):
                raise ValueError(f"joint velocity command must be 3 finite numbers; got {q!r}")
            self.robot.heartbeat()
            return
        super().command(q_dot, t_effective)


class HardwareRig(_SerialRobotRig):
    """A real robot over serial and real cameras.

    Args:
        robot: the connected serial robot.
        cameras: one per view, started.
        clock: the loop's clock.
        period_s: control period, s.
        image_size: (width, height) every camera delivers, px.
        drive_limits: the drives' limits (the rig file's ``[robot]`` table).
        exposure_s: the cameras' exposure, s: a frame is stamped when it arrives, about
            half an exposure after its middle.
    """

    def __init__(
        self,
        robot: JointDrive,
        cameras: Sequence[Camera],
        clock: RealClock,
        period_s: float,
        image_size: tuple[int, int],
        drive_limits: DriveLimits,
        exposure_s: float = 0.0,
        status_key: str = "serial",
    ) -> None:
        super().__init__(robot, clock, period_s, drive_limits, status_key)
        self.exposure_s = exposure_s
        self.cameras = tuple(cameras)
        self.image_size = image_size
        self._blank = np.zeros((image_size[1], image_size[0]), np.uint8)

    def camera_health(self) -> tuple[bool, ...]:
        """Per camera: connected and neither stale nor frozen (its own watchdog)."""
        return tuple(bool(cam.status()["ok"]) for cam in self.cameras)

    def advance_to(self, t: float) -> None:
        """Real time passes by itself (the loop's clock already waited)."""

    def capture(self, t: float) -> Observation:
        """The newest frame of every camera and the newest encoder reading. A frame older
        than two periods, or of the wrong size, is replaced by a blank image: the
        detector reports the markers lost and the controller does not move on it."""
        now = time.monotonic()
        frames: list[NDArray[np.uint8]] = []
        times: list[float] = []
        for cam in self.cameras:
            frame = cam.latest()
            fresh = frame is not None and now - frame.t <= 2 * self.period_s
            if frame is not None and fresh and frame.image.shape == self._blank.shape:
                frames.append(frame.image)
                times.append(self.loop_time(frame.t) - 0.5 * self.exposure_s)
            else:
                frames.append(self._blank)
                times.append(t)
        return Observation(
            t=t, frames=tuple(frames), frame_times=tuple(times), encoders=self.encoders(t)
        )

    def status(self) -> dict[str, Any]:
        return {
            **super().status(),
            "cameras": [dict(cam.status()) for cam in self.cameras],
        }

    def close(self) -> None:
        self._stop_at_close()
        for cam in self.cameras:
            cam.close()
        self.robot.close()


class HomingHardwareRig(HomingRig, HardwareRig):
    """:class:`HardwareRig` on drives that home themselves (:class:`HomingDrive`)."""
