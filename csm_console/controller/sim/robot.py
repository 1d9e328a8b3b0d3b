"""The simulated robot: a *true* Delta drawn from the nominal model with seeded errors,
velocity-commanded joints with lag, limits and stiction, and quantised encoders
(docs/math.md §7). Ground truth: the controller only ever sees the encoder readings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    as_point,
    forward_kinematics,
    forward_kinematics_batch,
    inverse_kinematics,
    inverse_kinematics_batch,
)
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.math.prediction import servo_step
from csm_console.controller.math.validation import require_numbers

__all__ = ["JointDynamics", "RobotErrors", "SimRobot", "TrueRobot"]


@dataclass(frozen=True)
class RobotErrors:
    """Standard deviations of the drawn robot's deviations from the nominal model.

    Attributes:
        length_mm: each of R, r, L1, L2 is off by N(0, length_mm).
        arm_angle_deg: each α_i is off by N(0, arm_angle_deg).
        encoder_offset_deg: each encoder's zero is off by N(0, encoder_offset_deg).
    """

    length_mm: float = 1.0
    arm_angle_deg: float = 0.5
    encoder_offset_deg: float = 0.5

    def __post_init__(self) -> None:
        require_numbers(self, non_negative=("length_mm", "arm_angle_deg", "encoder_offset_deg"))


@dataclass(frozen=True)
class TrueRobot:
    """The robot as built: its true geometry and encoder zero offsets.

    Attributes:
        geometry: true geometry (the nominal one plus errors).
        encoder_offsets: reading − true angle, shape (3,), rad.
    """

    geometry: DeltaGeometry
    encoder_offsets: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def draw(
        cls, nominal: DeltaGeometry, errors: RobotErrors, rng: np.random.Generator
    ) -> TrueRobot:
        """A robot whose dimensions deviate from ``nominal`` as ``errors`` says."""
        lengths = {
            name: getattr(nominal, name) + rng.normal(0.0, errors.length_mm)
            for name in ("R", "r", "L1", "L2")
        }
        alpha = np.asarray(nominal.alpha) + np.radians(rng.normal(0.0, errors.arm_angle_deg, 3))
        geometry = replace(nominal, alpha=as_point(alpha), **lengths)
        offsets = np.radians(rng.normal(0.0, errors.encoder_offset_deg, 3))
        return cls(
            geometry=geometry,
            encoder_offsets=as_point(offsets),
        )

    def true_angles(self, encoder_theta: ArrayLike) -> FloatArray:
        """True joint angles for encoder readings, shape (..., 3), rad."""
        out: FloatArray = np.asarray(encoder_theta, dtype=np.float64) - np.asarray(
            self.encoder_offsets
        )
        return out

    def open_loop_errors(self, nominal: DeltaGeometry, points: ArrayLike) -> FloatArray:
        """Positioning error of the robot's original kinematic control: command the nominal
        IK of each point (shape (N, 3), mm), servo the encoders onto it, and measure
        where the platform really is. Returns distances, shape (N,), mm."""
        P = np.asarray(points, dtype=np.float64)
        theta_cmd = inverse_kinematics_batch(P, nominal)
        reached = forward_kinematics_batch(self.true_angles(theta_cmd), self.geometry)
        out: FloatArray = np.linalg.norm(reached - P, axis=1)
        return out


@dataclass(frozen=True)
class JointDynamics:
    """Velocity-commanded joint servo model.

    Attributes:
        tau_s: first-order lag of joint velocity behind its command, s.
        max_speed: joint speed limit, rad/s. 2 (≈ 400 mm/s at the platform, a modest
            lab drive) rather than 3: the paper gives no limit, and with 3 its method
            reaches a fast belt too early and beats its own published numbers
            (docs/math.md §7, measured in docs/honest-rig.md).
        max_accel: joint acceleration limit, rad/s² (the drives' default,
            :class:`csm_console.controller.math.limits.DriveLimits`).
        stiction: commands with |q̇| below this do not move the joint, rad/s.
        encoder_resolution_deg: encoder quantisation step, degrees.
        substep_s: step at which the drives' exact solution is recorded, s (the cameras
            integrate their exposure over these).
        joint_limits: (min, max) true joint angle, rad (hard stops; the drives'
            default range).
        command_delay_s: transport delay the drives add to every command (a bus or a
            drive's own cycle), s.
    """

    tau_s: float = 0.040
    max_speed: float = 2.0
    max_accel: float = DriveLimits.max_joint_accel
    stiction: float = 0.002
    encoder_resolution_deg: float = 0.01
    substep_s: float = 0.002
    joint_limits: tuple[float, float] = DriveLimits.joint_limits
    command_delay_s: float = 0.0

    def __post_init__(self) -> None:
        require_numbers(
            self,
            positive=("tau_s", "max_speed", "max_accel", "substep_s"),
            non_negative=("stiction", "encoder_resolution_deg", "command_delay_s"),
        )
        if not self.joint_limits[0] < self.joint_limits[1]:
            raise ValueError(
                f"JointDynamics.joint_limits must be (min, max); got {self.joint_limits}"
            )


class SimRobot:
    """A true robot with joint dynamics, integrated in fixed substeps.

    ``command(q_dot, t_effective)`` queues a joint-velocity command that takes effect at
    ``t_effective``; ``advance_to(t)`` integrates up to time t (s) and records the
    platform's true position at every substep so that cameras can integrate over their
    exposure (``positions_between``).
    """

    def __init__(
        self, true_robot: TrueRobot, dynamics: JointDynamics, start_p: ArrayLike, t0: float = 0.0
    ) -> None:
        self.true_robot = true_robot
        self.dynamics = dynamics
        self._theta = [float(v) for v in inverse_kinematics(start_p, true_robot.geometry)]
        self._omega = [0.0, 0.0, 0.0]
        self.t = float(t0)
        self.t_start = float(t0)  # the robot stood still here before t0
        self._command: tuple[float, ...] = (0.0, 0.0, 0.0)
        self._pending: list[tuple[float, tuple[float, ...]]] = []
        self._history_t: list[float] = [self.t]
        self._history_theta: list[tuple[float, ...]] = [tuple(self._theta)]

    def position(self) -> FloatArray:
        """True platform centre now, shape (3,), mm, base frame."""
        return forward_kinematics(self.theta, self.true_robot.geometry)

    def command(self, q_dot: ArrayLike, t_effective: float) -> None:
        """Queue joint velocities (shape (3,), rad/s) to apply from ``t_effective`` (s)."""
        q = np.asarray(q_dot, dtype=np.float64)
        if q.shape != (3,) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint velocity command must be 3 finite numbers; got {q!r}")
        self._pending.append((float(t_effective), tuple(float(v) for v in q)))
        self._pending.sort(key=lambda item: item[0])

    def _step(self, dt: float) -> None:
        """One substep for the three joints (plain floats: numpy is slower on 3-vectors)."""
        dyn = self.dynamics
        lo, hi = dyn.joint_limits
        for i in range(3):
            target = min(max(float(self._command[i]), -dyn.max_speed), dyn.max_speed)
            if abs(target) < dyn.stiction:
                target = 0.0
            # first-order lag under the acceleration limit, solved exactly over the
            # substep (a continuous drive; an Euler step would lead it by half a substep)
            theta, omega = servo_step(
                self._theta[i], self._omega[i], target, dt, dyn.tau_s, dyn.max_accel
            )
            if theta < lo or theta > hi:  # hard stop
                theta, omega = min(max(theta, lo), hi), 0.0
            self._omega[i], self._theta[i] = omega, theta

    def advance_to(self, t: float) -> None:
        """Integrate the dynamics up to time ``t`` (s), applying queued commands on time."""
        if t < self.t - 1e-12:
            raise ValueError(f"cannot go back in time from {self.t} to {t}")
        h = self.dynamics.substep_s
        while self.t < t - 1e-12:
            while self._pending and self._pending[0][0] <= self.t + 1e-12:
                self._command = self._pending.pop(0)[1]
            t_next = min(t, self.t + h)
            if self._pending:
                t_next = min(t_next, max(self._pending[0][0], self.t + 1e-9))
            self._step(t_next - self.t)
            self.t = t_next
            self._history_t.append(self.t)
            self._history_theta.append(tuple(self._theta))
        self._trim_history(keep_s=1.0)

    def place(self, theta: ArrayLike) -> None:
        """Stand the joints at ``theta`` (shape (3,), rad, true angles) from the start
        on: a robot switched on with its joints there. Only before anything moved it.

        Raises:
            ValueError: not 3 finite angles, or the robot has moved already.
        """
        th = _angles(theta)
        if self.t != self.t_start or len(self._history_t) != 1:
            raise ValueError("SimRobot.place: the robot has moved already")
        self._theta, self._omega = th, [0.0, 0.0, 0.0]
        self._history_theta = [tuple(th)]

    def record(self, t: float, theta: ArrayLike) -> bool:
        """The joints' true angles ``theta`` (shape (3,), rad) at time ``t`` (s) as
        something outside this model moved them (a simulated board's step output): they
        become the robot's state and history, the velocity the difference from the
        previous record. The model's own dynamics and commands are not used meanwhile.
        Returns False (nothing recorded) for a time not after the last one.

        Raises:
            ValueError: not 3 finite angles, or a time that is not finite.
        """
        th = _angles(theta)
        if not math.isfinite(t):
            raise ValueError(f"SimRobot.record: time must be finite; got {t!r}")
        if t <= self.t:
            return False
        dt = t - self.t
        self._omega = [(a - b) / dt for a, b in zip(th, self._theta, strict=True)]
        self._theta, self.t = th, float(t)
        self._history_t.append(self.t)
        self._history_theta.append(tuple(th))
        self._trim_history(keep_s=1.0)
        return True

    @property
    def theta(self) -> FloatArray:
        """True joint angles now, shape (3,), rad."""
        return np.array(self._theta)

    @property
    def omega(self) -> FloatArray:
        """True joint velocities now, shape (3,), rad/s."""
        return np.array(self._omega)

    def _trim_history(self, keep_s: float) -> None:
        cut = 0
        while cut < len(self._history_t) - 2 and self._history_t[cut + 1] < self.t - keep_s:
            cut += 1
        if cut:
            del self._history_t[:cut], self._history_theta[:cut]

    def angles_at(self, t: ArrayLike) -> FloatArray:
        """True joint angles at recorded times (interpolated), shape (n, 3), rad."""
        times = np.asarray(self._history_t)
        tt = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if tt.min() < times[0] - 1e-9 or tt.max() > times[-1] + 1e-9:
            raise ValueError(
                f"times {tt.min()}…{tt.max()} s are outside the recorded "
                f"history {times[0]}…{times[-1]} s"
            )
        V = np.asarray(self._history_theta)
        out: FloatArray = np.stack([np.interp(tt, times, V[:, k]) for k in range(3)], axis=-1)
        return out

    def positions_at(self, t: ArrayLike) -> FloatArray:
        """True platform positions at recorded times, shape (n, 3), mm."""
        return forward_kinematics_batch(self.angles_at(t), self.true_robot.geometry)

    def encoders_at(self, t: float) -> FloatArray:
        """Encoder readings at a recorded time t (s): true angle + zero offset, quantised
        to the encoder resolution. Shape (3,), rad."""
        theta = self.angles_at(t)[0]
        reading = theta + np.asarray(self.true_robot.encoder_offsets)
        step = math.radians(self.dynamics.encoder_resolution_deg)
        if step > 0:
            reading = np.round(reading / step) * step
        out: FloatArray = reading
        return out


def _angles(theta: ArrayLike) -> list[float]:
    """Three finite joint angles as floats, rad."""
    th = np.asarray(theta, dtype=np.float64)
    if th.shape != (3,) or not np.all(np.isfinite(th)):
        raise ValueError(f"joint angles must be 3 finite numbers; got {th!r}")
    return [float(v) for v in th]
