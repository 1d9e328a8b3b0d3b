"""Minimum-time intercept of a moving target under the drives' limits, by ruckig.

The plan runs in joint space, where the drives' speed and acceleration limits are boxes:
from the joints' predicted state to the target's joint angles at the meeting time, with
the target's joint speeds there. The meeting time is found by re-planning to where the
target will be when the previous plan would end (a few fixed-point passes). The plan is
recomputed every cycle from the newest measurement; the controller commands its speed a
servo lag ahead, so the lagging joints follow the planned speed.

ruckig's profile is continuous; the drives are not: each command is held for a period
and the joints follow it through their lag. Where the target's state can be reached
exactly within a few holds, the commands come instead from the servo's own model of a
hold (:class:`Landing`, eqs L1–L3), which lands the joints on the target's joint angles
and speeds at a hold's end rather than rounding ruckig's last corner through the lag.
In coordinates relative to the target's joint motion θ_g + ω_g t (x = (θ − θ_g, ω − ω_g),
u = c − ω_g), a command held for T through the lag τ, while |c − ω| ≤ a τ keeps the
acceleration limit a out of play (the gap c − ω only shrinks during the hold):

    x_{k+1} = A x_k + B u_k,   A = [[1, τ(1 − ε)], [0, ε]],
                               B = [T − τ(1 − ε), 1 − ε],  ε = e^{−T/τ}          (L1)
    x_i = Aⁱ x_0 + Σ_{j<i} A^{i−1−j} B u_j                                       (L2)

and the N holds' commands solve, per joint, the quadratic program

    minimise Σ_{i=1..N} θ̃_i² + λ² Σ_j u_j² + T² Σ_j (u_j − u_{j−1})²
    subject to   x_N = 0,
        −v_max − ω_g ≤ u_j ≤ v_max − ω_g,   |u_j − ω̃_j| ≤ a τ                  (L3)

(θ̃_i, ω̃_i: the two components of x_i; λ = 10 ms: a command costs the distance it covers
in 10 ms, small beside the gaps, which keeps the program strictly convex; u_{−1} is the
command in effect before the first hold, and a change of the command costs the angle it
would cover in one hold T: without that term the program is a deadbeat law, which turns
every cycle's noise in the target's state into a full step of the command). Summing the
gaps makes the joint close as early as the limits allow. The first command is sent; the
program is solved again next cycle from the new prediction (receding horizon).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import daqp
import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory

from csm_console.controller.arrays import FloatArray
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    inverse_jacobian,
    inverse_kinematics,
)

__all__ = ["InterceptPlan", "InterceptPlanner", "JointLimits", "Landing"]


@dataclass(frozen=True)
class JointLimits:
    """The planner's limits, the same for the three joints: rad/s, rad/s², rad/s³.

    ``brake_accel`` (rad/s², None: ``max_accel``) bounds the acceleration against each
    joint's travel to its goal, ``max_accel`` the acceleration along it: a joint then
    sets off (or turns round) as fast as the drives allow and brakes gently."""

    max_speed: float
    max_accel: float
    max_jerk: float
    brake_accel: float | None = None

    def bounds(self, travel: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The (lowest, highest) acceleration per joint, shape (3,) each, rad/s², for
        the joints' travel to their goals ``travel`` (shape (3,), rad; its sign)."""
        brake = self.max_accel if self.brake_accel is None else self.brake_accel
        forward = np.asarray(travel) >= 0.0
        return (
            np.where(forward, -brake, -self.max_accel),
            np.where(forward, self.max_accel, brake),
        )


@dataclass(frozen=True)
class InterceptPlan:
    """One plan.

    Attributes:
        q_dot: the planned joint speeds ``lead_s`` into the plan, shape (3,), rad/s.
        duration_s: time to the meeting point, s.
        meeting_mm: where the platform meets the target, shape (3,), mm, base frame.
        landing: the commands are the landing's (:class:`Landing`; ``duration_s`` is then
            the holds until its planned gaps have closed), not ruckig's.
    """

    q_dot: FloatArray
    duration_s: float
    meeting_mm: FloatArray
    landing: bool = False


_EFFORT_S = 0.01  # λ of eq (L3), s
LANDED_RAD = 1e-3  # a planned angle gap this small has landed (~0.2 mm at the platform)


class Landing:
    """The last holds of an intercept through the servo's model of a hold (eqs L1–L3).

    Args:
        tau_s: the joints' servo lag τ, s.
        period_s: how long each command holds, T, s.
        holds: the horizon N, ≥ 2 (two holds are the fewest that can zero both the angle
            and the speed gap).
    """

    def __init__(self, tau_s: float, period_s: float, holds: int) -> None:
        if not (tau_s > 0 and period_s > 0):
            raise ValueError(f"Landing needs τ > 0 and T > 0; got {tau_s}, {period_s}")
        if holds < 2:
            raise ValueError(f"Landing needs at least 2 holds; got {holds}")
        self.tau_s, self.period_s, self.holds = tau_s, period_s, holds
        eps = math.exp(-period_s / tau_s)
        a = np.array([[1.0, tau_s * (1.0 - eps)], [0.0, eps]])  # (L1)
        b = np.array([period_s - tau_s * (1.0 - eps), 1.0 - eps])
        powers = [np.eye(2)]
        for _ in range(holds):
            powers.append(a @ powers[-1])
        n = holds
        # (L2), row by row: the angle gap after hold i (i = 1..n), the speed gap at the
        # start of hold i (i = 0..n-1), the state after the last
        gap = np.zeros((n, n))
        speed = np.zeros((n, n))
        for i in range(n):
            for j in range(i + 1):
                gap[i, j] = (powers[i - j] @ b)[0]
            for j in range(i):
                speed[i, j] = (powers[i - 1 - j] @ b)[1]
        self._gap, self._speed = gap, speed
        self._gap_free = np.stack([powers[i + 1][0] for i in range(n)])  # (n, 2)
        self._speed_free = np.stack([powers[i][1] for i in range(n)])  # (n, 2)
        self._end_free = powers[n]
        end = np.stack([powers[n - 1 - j] @ b for j in range(n)], axis=1)  # (2, n)
        # the command's changes: D u − e₁ u_{−1}, D the first difference of the holds
        diff = np.eye(n) - np.eye(n, k=-1)
        self._hessian = gap.T @ gap + _EFFORT_S**2 * np.eye(n) + period_s**2 * diff.T @ diff  # (L3)
        self._change_linear = -(period_s**2) * diff[0]  # ∂/∂u of the first change's cost / u_{−1}
        self._constraints = np.vstack([np.eye(n) - speed, end])
        # daqp: the first n bounds are u's own, then one row per constraint; sense 5 marks
        # an equality, and it reads one entry per bound (a short array overruns)
        self._sense = np.array([0] * (2 * n) + [5, 5], dtype=np.int32)

    def command(
        self,
        gap_rad: FloatArray,
        speed_gap: FloatArray,
        goal_speed: FloatArray,
        max_speed: float,
        max_accel: float,
        last_command: FloatArray | None = None,
    ) -> tuple[FloatArray, int] | None:
        """The first command of the landing, or None if a joint cannot land within the
        horizon under the limits.

        Args:
            gap_rad: θ − θ_g when the command acts, shape (3,), rad.
            speed_gap: ω − ω_g then, shape (3,), rad/s.
            goal_speed: the target's joint speeds ω_g, shape (3,), rad/s.
            max_speed, max_accel: the planner's limits, rad/s and rad/s².
            last_command: the command in effect before the first hold, shape (3,),
                rad/s (None: the joints' speed then, ω).
        Returns:
            (the joint commands c, shape (3,), rad/s; the holds after which the planned
            angle gaps stay below ``LANDED_RAD``, at most the horizon).
        """
        n = self.holds
        # no joint closes its gap faster than v_max + |ω_g|: skip the programs that
        # cannot be feasible (most cycles of a long approach)
        reach = n * self.period_s * (max_speed + np.abs(goal_speed))
        if bool(np.any(np.abs(gap_rad) > reach)):
            return None
        step = max_accel * self.tau_s  # |c − ω| ≤ a τ
        # u_{−1}, relative to the goal's speed
        last = speed_gap if last_command is None else np.asarray(last_command) - goal_speed
        out = np.empty(3)
        landed = 0
        for j in range(3):
            x0 = np.array([gap_rad[j], speed_gap[j]])
            speed0 = self._speed_free @ x0
            end = -(self._end_free @ x0)
            lo = -max_speed - goal_speed[j]
            hi = max_speed - goal_speed[j]
            upper = np.concatenate([np.full(n, hi), step + speed0, end])
            lower = np.concatenate([np.full(n, lo), -step + speed0, end])
            u, _, flag, _ = daqp.solve(
                self._hessian,
                self._gap.T @ (self._gap_free @ x0) + self._change_linear * last[j],
                self._constraints,
                upper,
                lower,
                self._sense,
            )
            if flag != 1:
                return None
            out[j] = u[0] + goal_speed[j]
            # (L2): the angle gap now and after holds 1..n; landed after the last hold
            # that leaves it open
            gaps = np.concatenate([[gap_rad[j]], self._gap @ u + self._gap_free @ x0])
            open_ = np.flatnonzero(np.abs(gaps) > LANDED_RAD)
            landed = max(landed, int(open_[-1]) + 1 if open_.size else 0)
        return out, landed


class InterceptPlanner:
    """Plans intercepts; owns ruckig's calculator and buffers (reused every cycle).

    Args:
        landing: the landing's model (None: ruckig's plan to the end).
    """

    def __init__(self, landing: Landing | None = None) -> None:
        self.otg = Ruckig(3)
        self.inp = InputParameter(3)
        self.traj = Trajectory(3)
        self.landing = landing

    def plan(
        self,
        theta: FloatArray,
        omega: FloatArray,
        accel: FloatArray,
        target_mm: FloatArray,
        target_velocity_mm_s: FloatArray,
        geom: DeltaGeometry,
        limits: JointLimits,
        lead_s: float,
        *,
        passes: int = 3,
        land: bool = True,
        last_command: FloatArray | None = None,
    ) -> InterceptPlan:
        """Plan the intercept (see the module's docstring).

        Args:
            theta, omega, accel: the joints' state when the command acts, each shape (3,):
                rad, rad/s, rad/s².
            target_mm: the target's position at that instant, shape (3,), mm, base frame
                (nominal model's frame).
            target_velocity_mm_s: its velocity, shape (3,), mm/s.
            geom: the nominal model.
            limits: the planner's limits.
            lead_s: how far into the plan to read the commanded speed, s (the servo lag).
            land: let the landing (if the planner has one) command the last holds.
            last_command: the command in effect when this one acts, shape (3,), rad/s
                (the landing's u_{−1}; None: ``omega``).
        Raises:
            ValueError: the meeting point is out of reach (IK), or ruckig fails.
        """
        # the target's joint state when the command acts: the landing's goal, and the
        # ruckig plan's first pass (a meeting time of zero)
        theta_now = inverse_kinematics(target_mm, geom)
        omega_now = inverse_jacobian(theta_now, target_mm, geom) @ target_velocity_mm_s
        landing_model = self.landing if land else None
        if landing_model is not None and float(np.abs(omega_now).max()) < limits.max_speed:
            landing = landing_model.command(
                theta - theta_now,
                omega - omega_now,
                omega_now,
                limits.max_speed,
                limits.max_accel,
                last_command,
            )
            if landing is not None:
                c, holds = landing
                duration = holds * landing_model.period_s
                meeting = target_mm + target_velocity_mm_s * duration
                return InterceptPlan(c, duration, meeting, landing=True)
        inp, traj = self.inp, self.traj
        inp.current_position = [float(v) for v in theta]
        inp.current_velocity = [float(v) for v in omega]
        a_lo, a_hi = limits.bounds(theta_now - theta)
        inp.current_acceleration = [float(v) for v in np.clip(accel, a_lo, a_hi)]
        inp.max_velocity = [limits.max_speed] * 3
        inp.min_acceleration = [float(v) for v in a_lo]
        inp.max_acceleration = [float(v) for v in a_hi]
        inp.max_jerk = [limits.max_jerk] * 3
        inp.target_acceleration = [0.0, 0.0, 0.0]
        duration = 0.0
        meeting = np.asarray(target_mm, dtype=np.float64)
        for k in range(passes):
            meeting = target_mm + target_velocity_mm_s * duration
            if k == 0:
                theta_goal, omega_goal = theta_now, omega_now
            else:
                theta_goal = inverse_kinematics(meeting, geom)
                omega_goal = inverse_jacobian(theta_goal, meeting, geom) @ target_velocity_mm_s
            omega_goal = np.clip(omega_goal, -0.95 * limits.max_speed, 0.95 * limits.max_speed)
            inp.target_position = [float(v) for v in theta_goal]
            inp.target_velocity = [float(v) for v in omega_goal]
            try:
                result = self.otg.calculate(inp, traj)
            except RuntimeError as exc:
                raise ValueError(f"intercept plan failed: {exc}") from None
            if result not in (Result.Working, Result.Finished):
                raise ValueError(f"intercept plan failed: {result}")
            duration = float(traj.duration)
        _, vel, _ = traj.at_time(min(lead_s, duration))
        if lead_s > duration:  # past the meeting point: move with the target
            vel = inp.target_velocity
        return InterceptPlan(np.asarray(vel, dtype=np.float64), duration, meeting)
