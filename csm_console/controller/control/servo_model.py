"""The CSM controller's servo model: the joints predicted from the commands sent.

The commands a controller sends act an identified delay later and reach the joints
through a first-order servo with speed and acceleration limits
(``csm_console.controller.math.prediction``). :class:`ServoModel` keeps the recent
encoder readings and the schedule of commands with the times they act, and from them
gives the joint angles at any time: interpolated in the past, predicted ahead (the
Smith predictor's "as it will be when the command acts").
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray
from csm_console.controller.math.identification import LoopModel
from csm_console.controller.math.prediction import advance_joints, command_at

__all__ = ["ServoModel"]


class ServoModel:
    """The joints of one loop, as its commands move them.

    Args:
        loop: the loop model (delay, servo lag τ, speed limit).
        accel_limit: the servo model's acceleration limit, rad/s².
    """

    def __init__(self, loop: LoopModel, accel_limit: float) -> None:
        self.loop = loop
        self.accel_limit = accel_limit
        self.encoders: deque[tuple[float, FloatArray]] = deque(maxlen=8)
        # the commands with the times they act, (t_act s, q̇ rad/s)
        self.schedule: deque[tuple[float, FloatArray]] = deque(maxlen=8)
        self.omega = np.zeros(3)  # the modelled joint speeds at t_model, rad/s
        self.t_model: float | None = None

    def read(self, t: float, theta: FloatArray) -> None:
        """An encoder reading ``theta``, shape (3,), rad, at ``t``, s; the model's speeds
        brought to ``t`` through the commands sent."""
        self.encoders.append((t, theta))
        if self.t_model is not None and t > self.t_model:
            _, self.omega = self._advance(np.zeros(3), self.omega, self.t_model, t)
        self.t_model = t

    def command(self, t_act: float, q_dot: FloatArray) -> None:
        """A command, shape (3,), rad/s, that acts at ``t_act``, s."""
        self.schedule.append((t_act, q_dot))

    def sent(self, q_dot: ArrayLike) -> None:
        """The last command as the drives were actually sent it, shape (3,), rad/s
        (a safety filter after the controller changed it)."""
        if self.schedule:
            t_act, _ = self.schedule[-1]
            self.schedule[-1] = (t_act, np.array(q_dot, dtype=np.float64))

    def command_at(self, t: float) -> FloatArray:
        """The command acting at ``t``, s, shape (3,), rad/s."""
        return command_at(self.schedule, t)

    def ahead(self, theta: FloatArray, t_now: float, t: float) -> tuple[FloatArray, FloatArray]:
        """The joints' angles (rad) and speeds (rad/s) at ``t`` ≥ ``t_now``, s, from the
        newest reading ``theta`` (at ``t_now``) and the modelled speeds."""
        return self._advance(theta, self.omega, t_now, t)

    def theta_at(self, t: float, theta: FloatArray, t_now: float) -> FloatArray:
        """Joint angles at time t (s): encoders interpolated in the past, the servo model
        ahead of the newest reading ``theta`` (at ``t_now``)."""
        if t >= t_now:
            th, _ = self.ahead(theta, t_now, t)
            return th
        times = [tt for tt, _ in self.encoders]
        values = np.stack([v for _, v in self.encoders])
        return np.array([np.interp(t, times, values[:, i]) for i in range(3)])

    def _advance(
        self, theta: FloatArray, omega: FloatArray, t0: float, t1: float
    ) -> tuple[FloatArray, FloatArray]:
        return advance_joints(
            theta,
            omega,
            t0,
            t1,
            self.schedule,
            self.loop.tau_s,
            self.loop.max_speed,
            self.accel_limit,
        )
