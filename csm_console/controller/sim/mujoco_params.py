"""The MuJoCo world's physical parameters: a lab-sized Delta robot and its drives.

Every figure is stated with where it comes from. Units are SI here (kg, m, N·m, s), as
MuJoCo's; the project's geometry (mm) is converted where the model is written
(:mod:`csm_console.controller.sim.mujoco_world.mjcf`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from csm_console.controller.math.validation import require_numbers

__all__ = ["MujocoParams"]


@dataclass(frozen=True)
class MujocoParams:
    """Masses, inertias, drives and solver of the MuJoCo world.

    Attributes:
        timestep_s: MuJoCo's integration step, s (≤ 1 ms).
        solref_s: time constant of the chains' equality constraints, s (MuJoCo needs
            ≥ 2 timesteps).
        gear: gear ratio motor : joint (a 50:1 planetary gearhead, the usual class for
            a lab Delta's 200 mm arms).
        rotor_inertia_kgm2: motor rotor inertia, kg·m² (1.2e-5: the catalogue class of a
            60–100 W brushless servo motor); the joint's ``armature`` is gear² times it.
        motor_peak_torque_nm: the drive's torque (current) limit at the motor, N·m (0.03:
            1.5 N·m at the joint through the gear, a small drive's current limit chosen
            so that the emergent acceleration limit is of the order of the project's
            own rig, about 30 rad/s²); MuJoCo's ``forcerange``.
        kv_motor: the drive's velocity-loop gain at the motor, N·m·s/rad: torque =
            kv·(ω_cmd − ω) at the motor. With the gear it is kv·gear² at the joint; the
            servo's time constant is I_eff / (kv·gear² + damping).
        ki_motor: the velocity loop's integral gain at the motor, N·m/rad: torque +=
            ki·∫(ω_cmd − ω) dt at the motor (a drive's PI velocity loop holds a pose
            against gravity; integral time kv/ki = 0.1 s).
        motor_max_speed: the drive's speed limit parameter at the motor, rad/s (100 rad/s
            ≈ 955 rpm: 2 rad/s at the joint, the project's own rig's speed limit, so that
            the two worlds differ by their physics, not by that setting); MuJoCo's
            ``ctrlrange`` (the drive's own clamp, not the controller's).
        joint_damping: viscous friction of the gearhead at the joint, N·m·s/rad.
        joint_frictionloss: Coulomb friction of the gearhead at the joint, N·m (about 3 %
            of the peak torque, a planetary head's no-load torque).
        arm_tube_kg: the upper arm's aluminium tube (20 × 20 × 1.5 mm, 200 mm,
            2700 kg/m³: 111 mm² × 0.2 m × 2700 ≈ 0.06 kg), a uniform rod.
        arm_hub_kg: the clamp hub on the gearhead's shaft (at the hinge).
        elbow_kg: the elbow block with its two ball studs (at the arm's end).
        rod_kg: one forearm rod: a carbon-fibre tube Ø 8/6 mm, 400 mm, 1600 kg/m³
            (≈ 0.014 kg) and two ball cups of 8 g.
        rod_width_mm: distance between the two rods of a parallelogram, mm.
        platform_kg: the moving platform: an aluminium disc Ø 100 × 6 mm (≈ 0.13 kg),
            six ball studs and the marker.
        platform_radius_mm: the platform disc's radius, mm (its inertia).
        payload_kg: a payload on the platform (a gripper stub by default).
        gravity: gravitational acceleration, m/s² (downwards, −z).
        settle_s: how long the drives hold the start pose before the world's clock
            starts, s (the gravity sag settles: the robot stood still before t0).
    """

    timestep_s: float = 0.0005
    solref_s: float = 0.001
    gear: float = 50.0
    rotor_inertia_kgm2: float = 1.2e-5
    motor_peak_torque_nm: float = 0.03
    kv_motor: float = 5.6e-4
    ki_motor: float = 5.6e-3
    motor_max_speed: float = 100.0
    joint_damping: float = 0.02
    joint_frictionloss: float = 0.05
    arm_tube_kg: float = 0.06
    arm_hub_kg: float = 0.08
    elbow_kg: float = 0.04
    rod_kg: float = 0.03
    rod_width_mm: float = 50.0
    platform_kg: float = 0.16
    platform_radius_mm: float = 50.0
    payload_kg: float = 0.05
    gravity: float = 9.81
    settle_s: float = 1.0

    def __post_init__(self) -> None:
        require_numbers(
            self,
            positive=(
                "timestep_s",
                "solref_s",
                "gear",
                "rotor_inertia_kgm2",
                "motor_peak_torque_nm",
                "kv_motor",
                "ki_motor",
                "motor_max_speed",
                "arm_tube_kg",
                "rod_kg",
                "rod_width_mm",
                "platform_kg",
                "platform_radius_mm",
            ),
            non_negative=(
                "joint_damping",
                "joint_frictionloss",
                "arm_hub_kg",
                "elbow_kg",
                "payload_kg",
                "gravity",
                "settle_s",
            ),
        )
        if self.timestep_s > 0.001:
            raise ValueError(f"MujocoParams.timestep_s must be ≤ 1 ms; got {self.timestep_s}")
        if self.solref_s < 2.0 * self.timestep_s - 1e-12:
            raise ValueError("MujocoParams.solref_s must be ≥ 2 timesteps (MuJoCo's limit)")

    @property
    def armature(self) -> float:
        """The rotor's inertia reflected to the joint, gear² · J_rotor, kg·m²."""
        return self.gear**2 * self.rotor_inertia_kgm2

    @property
    def joint_peak_torque(self) -> float:
        """The drive's torque limit at the joint, N·m."""
        return self.gear * self.motor_peak_torque_nm

    @property
    def joint_max_speed(self) -> float:
        """The drive's speed limit at the joint, rad/s."""
        return self.motor_max_speed / self.gear

    @property
    def joint_kv(self) -> float:
        """The velocity loop's gain seen at the joint, kv·gear², N·m·s/rad."""
        return self.kv_motor * self.gear**2

    @property
    def joint_ki(self) -> float:
        """The velocity loop's integral gain seen at the joint, ki·gear², N·m/rad."""
        return self.ki_motor * self.gear**2

    def servo_tau_s(self, inertia_kgm2: float) -> float:
        """The velocity servo's time constant for an effective joint inertia, s."""
        if not (math.isfinite(inertia_kgm2) and inertia_kgm2 > 0):
            raise ValueError(f"inertia must be positive; got {inertia_kgm2}")
        return inertia_kgm2 / (self.joint_kv + self.joint_damping)
