"""The robot integrated by MuJoCo: drives, encoders, held commands, a state history.

:class:`MujocoRobot` owns the model and its :class:`mujoco.MjData`. It applies each
joint-velocity command from its effective time and holds it (a drive holds its last
command for the control period); MuJoCo integrates the arms, the parallelograms and the
drives' torque, friction and limits. Encoders read the hinge angles plus the true robot's
zero offsets, quantised to the rig's resolution. Every step's ``qpos`` is kept for a
second so that the cameras can expose over past instants and ground truth can be read at
any recorded time, from MuJoCo's own sites (``ee``).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray
from csm_console.controller.math.kinematics import forward_kinematics, inverse_kinematics
from csm_console.controller.sim.mujoco_params import MujocoParams
from csm_console.controller.sim.robot import TrueRobot

__all__ = ["MujocoRobot", "quat_between"]

MM = 1e-3
_HISTORY_S = 1.0


def quat_between(a: FloatArray, b: FloatArray) -> FloatArray:
    """Unit quaternion (w, x, y, z) of the smallest rotation taking unit ``a`` to unit ``b``."""
    c = float(np.dot(a, b))
    axis = np.cross(a, b)
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        if c > 0:
            return np.array([1.0, 0.0, 0.0, 0.0])
        ortho = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(ortho) < 1e-6:
            ortho = np.cross(a, [0.0, 1.0, 0.0])
        ortho /= np.linalg.norm(ortho)
        return np.concatenate([[0.0], ortho])
    angle = math.atan2(s, c)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis / s])


def _rot_about(axis: FloatArray, angle: float) -> FloatArray:
    """Rotation matrix about a unit axis (Rodrigues), shape (3, 3)."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    out: FloatArray = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * (K @ K)
    return out


class MujocoRobot:
    """The true robot as MuJoCo physics.

    Args:
        model: the compiled model of
        :func:`csm_console.controller.sim.mujoco_world.mjcf.build_mjcf`. true_robot: the robot as
        built (its geometry places the initial state; its
            encoder offsets shift the readings).
        params: the drives' gear (commands are joint speeds, MuJoCo's ``ctrl`` motor
            speeds).
        encoder_resolution_deg: encoder quantisation, degrees.
        start_p: the platform's start position, shape (3,), mm, base frame.
        t0: the start time, s.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        true_robot: TrueRobot,
        params: MujocoParams,
        *,
        encoder_resolution_deg: float,
        start_p: ArrayLike,
        t0: float = 0.0,
    ) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self._kin = mujoco.MjData(model)  # kinematics of recorded states (ground truth)
        self.true_robot = true_robot
        self.params = params
        self.encoder_resolution_deg = float(encoder_resolution_deg)
        self._hinge_q = np.array(
            [model.jnt_qposadr[model.joint(f"hinge{i}").id] for i in range(3)], dtype=np.intp
        )
        self._hinge_v = np.array(
            [model.jnt_dofadr[model.joint(f"hinge{i}").id] for i in range(3)], dtype=np.intp
        )
        self.set_pose(inverse_kinematics(start_p, true_robot.geometry))
        # the drives hold the start pose against gravity before the clock starts
        for _ in range(round(params.settle_s / model.opt.timestep)):
            mujoco.mj_step(model, self.data)
        self.data.qvel[:] = 0.0
        self.t = float(t0)
        self.t_start = float(t0)
        self._steps = 0  # steps since t0: the clock is t0 + steps·h (no summed rounding)
        self.data.time = 0.0
        self._pending: list[tuple[float, FloatArray]] = []
        self._hist_t: list[float] = [self.t]
        self._hist_q: list[FloatArray] = [self.data.qpos.copy()]

    # -- state -------------------------------------------------------------------------
    def set_pose(self, theta: ArrayLike, platform_offset_mm: ArrayLike = (0.0, 0.0, 0.0)) -> None:
        """Place the robot at the true joint angles ``theta`` (shape (3,), rad) at rest:
        the hinges at ``theta``, the platform at the true FK (plus ``platform_offset_mm``,
        shape (3,), mm, to start off the constraints' manifold in tests), each rod
        pointing from its elbow to its stud. Only the initial state uses the project's
        FK; from here MuJoCo's constraints hold the chains together."""
        m, d = self.model, self.data
        th = np.asarray(theta, dtype=np.float64)
        g = self.true_robot.geometry
        P = forward_kinematics(th, g) * MM + np.asarray(platform_offset_mm, float) * MM
        mujoco.mj_resetData(m, d)
        free = m.jnt_qposadr[m.joint("platform").id]
        d.qpos[free : free + 3] = P
        d.qpos[free + 3 : free + 7] = (1.0, 0.0, 0.0, 0.0)
        w2 = 0.5 * self.params.rod_width_mm * MM
        for i in range(3):
            a = g.alpha[i]
            u_r = np.array([math.cos(a), math.sin(a), 0.0])
            u_t = np.array([-math.sin(a), math.cos(a), 0.0])
            d.qpos[self._hinge_q[i]] = th[i]
            R_arm = _rot_about(u_t, th[i])  # arm frame → world
            shoulder = g.R * MM * u_r
            for k, sgn in enumerate((-1.0, 1.0)):
                elbow = shoulder + R_arm @ (g.L1 * MM * u_r + sgn * w2 * u_t)
                stud = P + g.r * MM * u_r + sgn * w2 * u_t
                direction = stud - elbow
                direction /= np.linalg.norm(direction)
                # the rod's local −z onto the direction, expressed in the arm's frame
                q = quat_between(np.array([0.0, 0.0, -1.0]), R_arm.T @ direction)
                adr = m.jnt_qposadr[m.joint(f"ball{i}{k}").id]
                d.qpos[adr : adr + 4] = q
        d.ctrl[:] = 0.0
        # the drives' integral part starts where the joints are (motor side: gear · θ)
        d.act[:] = self.params.gear * th
        mujoco.mj_forward(m, d)

    @property
    def theta(self) -> FloatArray:
        """True hinge angles now, shape (3,), rad."""
        out: FloatArray = self.data.qpos[self._hinge_q].copy()
        return out

    @property
    def omega(self) -> FloatArray:
        """True hinge speeds now, shape (3,), rad/s."""
        out: FloatArray = self.data.qvel[self._hinge_v].copy()
        return out

    def position(self) -> FloatArray:
        """The platform's centre now (MuJoCo's site ``ee``), shape (3,), mm, base frame."""
        return self.site_at(self.data.qpos, "ee")

    def site_at(self, qpos: FloatArray, site: str) -> FloatArray:
        """Where MuJoCo puts ``site`` for the state ``qpos`` (its kinematics), shape
        (3,), mm, base frame."""
        kin = self._kin
        kin.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, kin)
        out: FloatArray = kin.site_xpos[self.model.site(site).id] / MM
        return out

    def ee_at(self, t: float) -> FloatArray:
        """The platform's centre at a recorded time ``t`` (s) from MuJoCo's site ``ee``,
        shape (3,), mm, base frame (ground truth)."""
        return self.site_at(self.qpos_at(t), "ee")

    def joint_torque(self) -> FloatArray:
        """The drives' torque at the joints now, shape (3,), N·m."""
        out: FloatArray = self.data.qfrc_actuator[self._hinge_v].copy()
        return out

    # -- commands and time -------------------------------------------------------------
    def command(self, q_dot: ArrayLike, t_effective: float) -> None:
        """Queue joint speeds (shape (3,), rad/s) that the drives apply and hold from
        ``t_effective`` (s)."""
        q = np.asarray(q_dot, dtype=np.float64)
        if q.shape != (3,) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint velocity command must be 3 finite numbers; got {q!r}")
        self._pending.append((float(t_effective), q.copy()))
        self._pending.sort(key=lambda item: item[0])

    def advance_to(self, t: float) -> None:
        """Integrate up to ``t`` (s) in MuJoCo's steps, applying queued commands at the
        first step at or after their effective time."""
        if t < self.t - 1e-12:
            raise ValueError(f"cannot go back in time from {self.t} to {t}")
        m, d = self.model, self.data
        h = m.opt.timestep
        gear = self.params.gear
        # the first step count whose time is at or after t (to a nanosecond)
        target = max(self._steps, math.ceil((t - self.t_start) / h - 1e-6))
        while self._steps < target:
            while self._pending and self._pending[0][0] <= self.t + 1e-9:
                cmd = gear * self._pending.pop(0)[1]
                d.ctrl[0:6:2] = cmd  # the loop's proportional part
                d.ctrl[1:6:2] = cmd  # and its integral part
            mujoco.mj_step(m, d)
            self._steps += 1
            self.t = self.t_start + self._steps * h
            self._hist_t.append(self.t)
            self._hist_q.append(d.qpos.copy())
        self._trim()

    def _trim(self) -> None:
        cut = 0
        while cut < len(self._hist_t) - 2 and self._hist_t[cut + 1] < self.t - _HISTORY_S:
            cut += 1
        if cut:
            del self._hist_t[:cut], self._hist_q[:cut]

    def qpos_at(self, t: float) -> FloatArray:
        """The recorded state at time ``t`` (s), interpolated between MuJoCo's steps
        (quaternions renormalised), shape (nq,)."""
        times = self._hist_t
        if t < times[0] - 1e-9 or t > times[-1] + 1e-9:
            raise ValueError(f"time {t} s is outside the recorded history {times[0]}…{times[-1]} s")
        k = int(np.searchsorted(np.asarray(times), t))
        if k <= 0:
            return self._hist_q[0].copy()
        if k >= len(times):
            return self._hist_q[-1].copy()
        t0, t1 = times[k - 1], times[k]
        w = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
        q: FloatArray = (1.0 - w) * self._hist_q[k - 1] + w * self._hist_q[k]
        m = self.model
        for j in range(m.njnt):
            adr = m.jnt_qposadr[j]
            if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL:
                q[adr : adr + 4] /= np.linalg.norm(q[adr : adr + 4])
            elif m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
                q[adr + 3 : adr + 7] /= np.linalg.norm(q[adr + 3 : adr + 7])
        return q

    def hinge_angles_at(self, t: float) -> FloatArray:
        """True hinge angles at a recorded time ``t`` (s), shape (3,), rad."""
        out: FloatArray = self.qpos_at(t)[self._hinge_q]
        return out

    def encoders_at(self, t: float) -> FloatArray:
        """Encoder readings at a recorded time ``t`` (s): hinge angle + zero offset,
        quantised to the encoder resolution. Shape (3,), rad."""
        reading = self.hinge_angles_at(t) + np.asarray(self.true_robot.encoder_offsets)
        step = math.radians(self.encoder_resolution_deg)
        if step > 0:
            reading = np.round(reading / step) * step
        out: FloatArray = reading
        return out
