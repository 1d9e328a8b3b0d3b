"""A planned point-to-point joint move (the console's move to a trial's start pose).

The move is planned once, in joint space, by ruckig: from the encoders at rest to the
goal's joint angles, within the drives' speed, acceleration and jerk limits, all three
joints arriving together. Each cycle commands the plan's speed one period ahead (the
command acts at the next cycle's start) plus a proportional pull onto the planned
position, which absorbs the servo lag; the move is done once the joints are within
``tolerance_rad`` of the goal and still.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory

from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.cycle import CycleResult, LoopState
from csm_console.controller.control.rig import Observation
from csm_console.controller.math.validation import require_numbers

__all__ = ["JointMove", "JointMoveConfig"]


@dataclass(frozen=True)
class JointMoveConfig:
    """Limits and tolerances of a planned joint move.

    Attributes:
        max_speed: rad/s; max_accel: rad/s²; max_jerk: rad/s³ (per joint).
        gain: pull onto the planned position, 1/s.
        tolerance_rad: arrived: every joint this close to the goal, rad.
        still_rad: and moved less than this in one cycle, rad.
        timeout_s: the move fails (``failed``) when not arrived this long after its
            planned end, s.
    """

    max_speed: float = 1.5
    max_accel: float = 10.0
    max_jerk: float = 200.0
    gain: float = 4.0
    tolerance_rad: float = 2e-3
    still_rad: float = 1e-4
    timeout_s: float = 3.0

    def __post_init__(self) -> None:
        require_numbers(
            self,
            positive=(
                "max_speed",
                "max_accel",
                "max_jerk",
                "gain",
                "tolerance_rad",
                "still_rad",
                "timeout_s",
            ),
        )


class JointMove:
    """A controller (``step(obs) -> CycleResult``) that moves the joints to ``goal``.

    Args:
        goal: joint angles to reach, shape (3,), rad.
        period_s: the control period, s.
        config: limits and tolerances.
    """

    def __init__(self, goal: FloatArray, period_s: float, config: JointMoveConfig) -> None:
        self.goal = np.asarray(goal, dtype=np.float64)
        if self.goal.shape != (3,) or not np.all(np.isfinite(self.goal)):
            raise ValueError(f"the goal must be 3 finite joint angles, rad; got {goal!r}")
        if not period_s > 0:
            raise ValueError(f"period_s must be positive; got {period_s!r}")
        self.period_s = period_s
        self.config = config
        self._traj: Trajectory | None = None
        self._t0 = 0.0
        self._last_theta: FloatArray | None = None
        self.done = False
        self.failed = False

    def _plan(self, theta: FloatArray, t: float) -> Trajectory:
        c = self.config
        inp = InputParameter(3)
        inp.current_position = [float(v) for v in theta]
        inp.current_velocity = [0.0, 0.0, 0.0]
        inp.current_acceleration = [0.0, 0.0, 0.0]
        inp.target_position = [float(v) for v in self.goal]
        inp.target_velocity = [0.0, 0.0, 0.0]
        inp.target_acceleration = [0.0, 0.0, 0.0]
        inp.max_velocity = [c.max_speed] * 3
        inp.max_acceleration = [c.max_accel] * 3
        inp.max_jerk = [c.max_jerk] * 3
        traj = Trajectory(3)
        result = Ruckig(3).calculate(inp, traj)
        if result not in (Result.Working, Result.Finished):
            raise ValueError(f"the joint move could not be planned: {result}")
        self._t0 = t
        return traj

    @property
    def duration_s(self) -> float:
        """The planned move's duration, s (0 before the first step)."""
        return 0.0 if self._traj is None else float(self._traj.duration)

    def step(self, obs: Observation) -> CycleResult:
        t_start, cpu_start = time.perf_counter(), time.thread_time()
        theta = np.asarray(obs.encoders, dtype=np.float64)
        if self._traj is None:
            self._traj = self._plan(theta, obs.t)
        c = self.config
        tau = obs.t - self._t0
        duration = float(self._traj.duration)
        q_ref, _, _ = self._traj.at_time(min(tau, duration))
        _, v_ahead, _ = self._traj.at_time(min(tau + self.period_s, duration))
        q_dot = np.asarray(v_ahead, dtype=np.float64) + c.gain * (np.asarray(q_ref) - theta)
        q_dot = np.clip(q_dot, -c.max_speed, c.max_speed)
        still = self._last_theta is not None and bool(
            np.max(np.abs(theta - self._last_theta)) < c.still_rad
        )
        self._last_theta = theta
        near = bool(np.max(np.abs(self.goal - theta)) < c.tolerance_rad)
        if tau >= duration and near and still:
            self.done = True
        elif tau > duration + c.timeout_s:
            self.failed = True
        if self.done or self.failed:
            q_dot = np.zeros(3)
        return CycleResult(
            t=obs.t,
            state=LoopState.APPROACHING,
            q_dot=q_dot,
            theta=theta,
            detections=(),
            compute_s=time.perf_counter() - t_start,
            cpu_s=time.thread_time() - cpu_start,
            message="moving to the start pose",
        )
