"""The CSM controller's intercept blend: how much of the command the intercept plan has.

The servo (eq (26), the feed-forward, the integral) commands alone close to the target;
far from it, or while the platform moves unlike the servo's command, the minimum-time
intercept plan (``csm_console.controller.control.intercept``) takes a share, blended in
with a smoothstep so that neither end jumps. A still target is planned with gentler
limits; :meth:`PlanBlend.follow_stillness` decides when a target counts as still.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.cycle import CyclePlan
from csm_console.controller.control.intercept import InterceptPlanner, JointLimits
from csm_console.controller.control.servo_model import ServoModel
from csm_console.controller.control.tracking import TrackedTarget
from csm_console.controller.math.control_law import saturate
from csm_console.controller.math.kinematics import DeltaGeometry, inverse_jacobian

__all__ = ["STILL_RELEASE_FRAMES", "PlanBlend"]

# frames in a row the motion test must say "moving" before a target the planner treats
# as still counts as moving again (4 frames, 0.19 s at 20.8 Hz: the consistency test's
# fast window)
STILL_RELEASE_FRAMES = 4


class PlanBlend:
    """The planner's share of the command, cycle by cycle.

    Args:
        planner: the intercept planner (None: the servo alone commands).
        limits: the joint limits it plans within (a moving target).
        still_limits: … and for a target the motion test calls still.
        blend_mm: (lo, hi): the servo alone below ``lo``, the plan alone above ``hi``, mm.
        servo: the loop's servo model (its delay and lag, the commands sent).
        period_s: the control period, s.
    """

    def __init__(
        self,
        planner: InterceptPlanner | None,
        limits: JointLimits,
        still_limits: JointLimits,
        blend_mm: tuple[float, float],
        servo: ServoModel,
        period_s: float,
    ) -> None:
        self.planner = planner
        self.limits = limits
        self.still_limits = still_limits
        self.blend_mm = blend_mm
        self.servo = servo
        self.period_s = period_s
        self.engaged = False  # the planner had a share of the last command
        self.decided = False  # the motion test has decided since the start
        self.target_still = False  # … and the planner treats the target as still
        self.moving_frames = 0  # … and the frames in a row its motion test said moving
        self.last_gap: FloatArray | None = None  # last cycle's v − x_servo, mm/s

    def reset(self) -> None:
        """A start: no plan engaged, the target's motion not yet known."""
        self.engaged, self.last_gap = False, None
        self.decided, self.target_still, self.moving_frames = False, False, 0

    def follow_stillness(self, target: TrackedTarget | None) -> None:
        """Whether the planner knows the target's motion yet, and treats it as still
        (:meth:`_limits`).

        Unknown from a start until the filter's motion test first decides (its first
        STILL_MIN_FRAMES fully measured frames, 0.4 s); that decision holds either way.
        After it, still once the test says still (weight below ½), moving again once it
        says moving for STILL_RELEASE_FRAMES frames in a row: a moment's motion (the disc
        crossing the ring's edge close in) would otherwise swap the plan's limits for a
        cycle or two, and every swap is a step of the command."""
        if target is None or not target.motion_known:
            return
        still = target.moving < 0.5
        if not self.decided:
            self.decided, self.target_still = True, still
        elif still:
            self.target_still, self.moving_frames = True, 0
        elif self.target_still:
            self.moving_frames += 1
            if self.moving_frames >= STILL_RELEASE_FRAMES:
                self.target_still = False

    def _limits(self) -> JointLimits:
        """The plan's limits: a still target's gentle ones; one not yet known to be
        still or moving sets off at the drives' whole acceleration but brakes gently
        (limits that come after the motion test's decision could not stop an
        arm already at speed, while a belt's intercept loses only the gentler braking
        it has not yet begun); a moving target's, the drives' whole."""
        if not self.decided:
            return replace(self.limits, brake_accel=self.still_limits.max_accel)
        return self.still_limits if self.target_still else self.limits

    def blend(
        self,
        q_servo: FloatArray,
        theta_c: FloatArray,
        omega_c: FloatArray,
        p_c: FloatArray,
        x_err: FloatArray,
        x_ff: FloatArray,
        x_servo: FloatArray,
        moving: bool,
        k: float,
        max_joint_speed: float,
        geom: DeltaGeometry,
    ) -> tuple[FloatArray, CyclePlan | None]:
        """Blend the intercept plan's speeds into the servo's by how far the state is
        from what the servo alone would command: returns (q̇, the plan with its weight
        in (0, 1], or None where the servo alone commands). The landing commands the
        last holds only to a ``moving`` target: it is there to meet a target's speed,
        and a still one is better approached by ruckig's jerk-limited end (which does
        not commit to the identified delay: docs/loop-identification.md §4).

        The servo commands the Cartesian velocity ``x_servo`` (k·x_err, the target's
        feed-forward ``x_ff`` and the integral); a platform moving at v (its predicted
        velocity J·ω, when the command acts) differs from it by v − x_servo, which the
        servo alone would have to take out at once, through the drives' lag and
        acceleration limit — an overshoot. The mismatch goes on for about the servo lag
        τ before the joints answer, then decays with the servo's own time constant 1/k:
        an overshoot of |v − x_servo|·(τ + 1/k). While a plan has a share of the
        command, the blend's distance is the larger of that and |x_err|, so the planner
        keeps the deceleration of a fast approach even once the predicted error has
        closed; from pure servoing only an error beyond the blend's lower bound starts a
        plan (a noisy feed-forward's mismatch started them on its own). Only the part of
        the mismatch that persists from the last cycle counts: a plan's own chatter
        reverses it every cycle, and a mismatch it made itself must not keep it engaged.

        Args:
            q_servo: the servo's command, shape (3,), rad/s.
            theta_c, omega_c, p_c: the joints (rad, rad/s) and the nominal platform (mm)
                when the command acts.
            x_err, x_ff, x_servo: the Cartesian error (mm), the target's feed-forward
                and the servo's commanded velocity (mm/s), shape (3,) each.
            moving: the target moves (its feed-forward is above the threshold).
            k: the servo's gain, 1/s.
            max_joint_speed: the command's saturation, rad/s.
            geom: the nominal model.
        """
        loop = self.servo.loop
        lo, hi = self.blend_mm
        v_ee = np.linalg.solve(inverse_jacobian(theta_c, p_c, geom), omega_c)
        gap = v_ee - x_servo
        # the mismatch that persists from the last cycle (its component along the last
        # one): an approach's deceleration keeps its direction, a plan's own chatter
        # reverses it every cycle and keeps no plan engaged
        last_gap, self.last_gap = self.last_gap, gap
        persistent = (
            gap
            if last_gap is None
            else last_gap * max(0.0, float(gap @ last_gap) / max(float(last_gap @ last_gap), 1e-12))
        )
        mismatch = float(np.linalg.norm(persistent)) * (loop.tau_s + 1.0 / k)
        distance = float(np.linalg.norm(x_err))
        if self.engaged or distance > lo:
            distance = max(distance, mismatch)
        self.engaged = distance > lo
        if distance <= lo or self.planner is None:
            return q_servo, None
        u = min(1.0, (distance - lo) / (hi - lo))
        weight = u * u * (3.0 - 2.0 * u)  # smoothstep: no jump at either end
        # the joints' acceleration when this command acts, under the previous command
        t_act = (self.servo.t_model or 0.0) + loop.delay_s
        last_command = self.servo.command_at(t_act)
        accel = (last_command - omega_c) / loop.tau_s
        # the plan's speed read a servo lag and a period ahead: the command holds for a
        # period and the joints reach it a lag later
        lead = loop.tau_s + self.period_s
        try:
            plan = self.planner.plan(
                theta_c,
                omega_c,
                accel,
                p_c + x_err,
                x_ff,
                geom,
                self._limits(),
                lead,
                land=moving,
                last_command=last_command,
            )
        except ValueError:  # the meeting point is out of reach: servo only
            return q_servo, None
        q_dot, _ = saturate(weight * plan.q_dot + (1.0 - weight) * q_servo, max_joint_speed)
        return q_dot, CyclePlan(
            t_act=t_act,
            t_meet=t_act + plan.duration_s,
            meeting_mm=plan.meeting_mm,
            landing=plan.landing,
            weight=weight,
        )
