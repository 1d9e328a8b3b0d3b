"""The MuJoCo model (MJCF) of the true robot, its markers and the cameras.

Written from the *true* robot (:class:`csm_console.controller.sim.robot.TrueRobot`: the drawn
geometry with its errors) and the true cameras
(:class:`csm_console.controller.sim.camera_model.PinholeCamera`):

- three upper arms on hinges at the fixed platform's radius R, at the true angles α_i,
  each hinge's axis tangent to the base circle so that a positive angle lowers the elbow
  (θ_i1 of docs/math.md §1, the same sign and zero as the project's kinematics);
- each forearm a parallelogram: two rods of length L2, ``rod_width_mm`` apart along the
  hinge axis, each on a ball joint at the elbow; their lower ends are tied to the
  platform's six ball studs by ``connect`` equality constraints (site to site). The
  parallelograms keep the platform's orientation: it is a free body that only
  translates as long as the constraints hold;
- every body's mass and inertia given explicitly (``inertiafromgeom="false"``), from
  :class:`~csm_console.controller.sim.mujoco_params.MujocoParams`;
- each hinge driven through the gear by the drive's PI velocity loop: a ``velocity``
  actuator (``kv``, the proportional part) and an ``intvelocity`` actuator (``kp`` on the
  integrated command: the integral part), both fed the same command; the joint's
  ``actuatorfrcrange`` is the drive's torque limit on their sum, ``ctrlrange`` its speed
  limit; the joint has the rotor's ``armature``, the gearhead's ``damping`` and ``frictionloss``,
  and the hard stops as its range;
- the end-effector disc (a thin cylinder at the platform's centre, site ``ee``) and the
  target ring (an annulus mesh on a mocap body, site ``target``), both facing the
  cameras; a textured background wall and a table; one light;
- MuJoCo's tessellation of the disc (a cylinder): 64 slices, its outline; 2 stacks
  (one ring per cap): stacks only subdivide the flat caps and the side into smaller
  flat pieces with the same outline, and MuJoCo's default 16 costs a software
  rasteriser 10× the triangles (the rasteriser's rounding of the other tessellation
  flips one multisample in about 80 renders: docs/mujoco.md);
- the robot's structure in geom group 3, which the cameras do not render (phase 1: the
  detector sees the markers on the textured background, as in the project's own
  renderer); the scene (wall, table) in group 0, the markers in group 1.

Pixel levels: the scene's materials are emissive (their grey level set by ``rgba``) plus
one weak directional light, so that the background is about the level the detector
expects (≈ 40). The markers are rendered apart, unlit, in two colour channels (disc blue,
ring green) so that each channel of MuJoCo's multisampled render is that marker's
coverage of the pixel; :mod:`csm_console.controller.sim.mujoco_world.cameras` composites them at
their grey levels (ring ≈ 150, disc saturating) over the scene's render.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from csm_console.controller.arrays import FloatArray
from csm_console.controller.sim.camera_model import PinholeCamera
from csm_console.controller.sim.mujoco_params import MujocoParams
from csm_console.controller.sim.render import MarkerShape, RenderConfig
from csm_console.controller.sim.robot import TrueRobot

__all__ = ["MARKER_GROUP", "RENDER_MARGIN_PX", "SITE_GROUP", "STRUCTURE_GROUP", "build_mjcf"]

MM = 1e-3  # m per mm
RENDER_MARGIN_PX = 4
"""Pixels rendered beyond each edge of the 640 × 480 image, so that the k1 remap of the
corners finds rendered pixels (barrel distortion pulls them in from outside)."""
STRUCTURE_GROUP = 3
"""Geom group of the robot's structure (arms, rods, platform): not rendered by the cameras."""
MARKER_GROUP = 1
"""Geom group of the two markers, rendered in a pass of their own (their coverage)."""
SITE_GROUP = 5
"""Site group (the chains' studs, ``ee``, ``target``): not rendered by the cameras."""
_LIGHT_DIFFUSE = 0.15
_RING_SEGMENTS = 128


def _v(x: ArrayLike) -> str:
    return " ".join(f"{float(c):.9g}" for c in np.asarray(x, dtype=np.float64).ravel())


def _quat_z_to(n: FloatArray) -> FloatArray:
    """Unit quaternion (w, x, y, z) rotating the +z axis onto the unit vector ``n``."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, n))
    axis = np.cross(z, n)
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0]) if c > 0 else np.array([0.0, 1.0, 0.0, 0.0])
    angle = math.atan2(s, c)
    axis /= s
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def _annulus_mesh(outer_mm: float, inner_mm: float, thick_mm: float) -> tuple[str, str]:
    """A flat annulus (a ring with a hole) as a closed triangle mesh: vertices (m) and faces."""
    n = _RING_SEGMENTS
    a = 2.0 * math.pi * np.arange(n) / n
    h = 0.5 * thick_mm * MM
    verts: list[FloatArray] = []
    for radius in (outer_mm * MM, inner_mm * MM):
        for z in (h, -h):
            verts.extend(np.stack([radius * np.cos(a), radius * np.sin(a), np.full(n, z)], 1))
    # vertex blocks: 0 outer top, 1 outer bottom, 2 inner top, 3 inner bottom
    faces: list[tuple[int, int, int]] = []

    def quad(b0: int, b1: int, k: int, flip: bool) -> None:
        k1 = (k + 1) % n
        p, q, r, s = b0 * n + k, b0 * n + k1, b1 * n + k1, b1 * n + k
        if flip:
            faces.extend([(p, r, q), (p, s, r)])
        else:
            faces.extend([(p, q, r), (p, r, s)])

    for k in range(n):
        quad(2, 0, k, False)  # top face (normal +z)
        quad(3, 1, k, True)  # bottom face (normal −z)
        quad(0, 1, k, True)  # outer wall
        quad(2, 3, k, False)  # inner wall
    return _v(np.asarray(verts)), " ".join(f"{i} {j} {k}" for i, j, k in faces)


def _grey(level: float) -> str:
    g = min(max(level / 255.0 / (1.0 + _LIGHT_DIFFUSE), 0.0), 1.0)
    return f"{g:.6g} {g:.6g} {g:.6g} 1"


def build_mjcf(
    true_robot: TrueRobot,
    params: MujocoParams,
    cameras: Sequence[PinholeCamera],
    *,
    disc: MarkerShape,
    ring: MarkerShape,
    marker_normal: ArrayLike,
    render: RenderConfig,
    platform_mm: ArrayLike,
    joint_limits: tuple[float, float],
    offsamples: int = 4,
) -> str:
    """The MJCF text of the world.

    Args:
        true_robot: the robot as built (geometry in mm, rad).
        params: masses, drives, solver.
        cameras: the true cameras (their images are 640 × 480 or their own size).
        disc, ring: the end-effector and target markers.
        marker_normal: the markers' facing direction, shape (3,), base frame.
        render: the grey levels (background, ring, disc).
        platform_mm: the platform's position in the written model (qpos0), shape (3,),
            mm, base frame; the arms are written at θ = 0 (each state is set later).
        joint_limits: the hinges' hard stops (min, max), rad.
        offsamples: MuJoCo's multisampling of the offscreen buffer (anti-aliasing).
    """
    g = true_robot.geometry
    p = params
    n = np.asarray(marker_normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    q_marker = _quat_z_to(n)
    width = max(c.width for c in cameras) + 2 * RENDER_MARGIN_PX
    height = max(c.height for c in cameras) + 2 * RENDER_MARGIN_PX
    w2 = 0.5 * p.rod_width_mm * MM
    L1, L2, R, r = g.L1 * MM, g.L2 * MM, g.R * MM, g.r * MM
    lo, hi = joint_limits

    # upper arm: tube (uniform rod), hub at the hinge, elbow block at L1 (docstring above)
    m_arm = p.arm_tube_kg + p.arm_hub_kg + p.elbow_kg
    com_arm = (p.arm_tube_kg * 0.5 * L1 + p.elbow_kg * L1) / m_arm
    I_hinge = p.arm_tube_kg * L1**2 / 3.0 + p.elbow_kg * L1**2 + p.arm_hub_kg * (0.02**2) / 2
    I_arm = max(I_hinge - m_arm * com_arm**2, 1e-7)
    # forearm rod: tube + a ball cup of 8 g at each end
    m_cups = max(p.rod_kg - 0.014, 0.0)
    m_tube = p.rod_kg - m_cups
    I_rod = m_tube * L2**2 / 12.0 + m_cups * (0.5 * L2) ** 2
    I_rod_axial = 0.5 * m_tube * (0.004**2 + 0.003**2) + 1e-8
    # platform disc with payload (a disc of the platform's radius)
    m_plat = p.platform_kg + p.payload_kg
    rp = p.platform_radius_mm * MM
    I_plat_xy, I_plat_z = m_plat * rp**2 / 4.0, m_plat * rp**2 / 2.0

    cam_xml = []
    for k, cam in enumerate(cameras):
        Rm = cam.rotation
        fovy = math.degrees(2.0 * math.atan((0.5 * cam.height + RENDER_MARGIN_PX) / cam.focal_px))
        cam_xml.append(
            f'<camera name="cam{k}" pos="{_v(np.asarray(cam.position) * MM)}" '
            f'xyaxes="{_v(Rm[0])} {_v(-Rm[1])}" fovy="{fovy:.9g}"/>'
        )
    centre = np.asarray(g.workspace_center) * MM
    cam_mean = np.mean([np.asarray(c.position) * MM for c in cameras], axis=0)
    light_dir = centre - cam_mean
    light_dir /= np.linalg.norm(light_dir)

    legs, rods_eq, actuators = [], [], []
    for i in range(3):
        a = g.alpha[i]
        u_r = np.array([math.cos(a), math.sin(a), 0.0])
        u_t = np.array([-math.sin(a), math.cos(a), 0.0])
        rods = []
        for k, sgn in enumerate((-1.0, 1.0)):
            rods.append(
                f'<body name="rod{i}{k}" pos="{_v(L1 * u_r + sgn * w2 * u_t)}">'
                f'<joint name="ball{i}{k}" type="ball" damping="1e-5" armature="1e-7"/>'
                f'<inertial pos="0 0 {-0.5 * L2:.9g}" mass="{p.rod_kg:.9g}" '
                f'diaginertia="{I_rod:.9g} {I_rod:.9g} {I_rod_axial:.9g}"/>'
                f'<geom class="structure" type="capsule" size="0.004" '
                f'fromto="0 0 0 0 0 {-L2:.9g}"/>'
                f'<site name="rod{i}{k}_end" pos="0 0 {-L2:.9g}"/>'
                "</body>"
            )
            rods_eq.append(f'<connect site1="rod{i}{k}_end" site2="stud{i}{k}"/>')
        legs.append(
            f'<body name="arm{i}" pos="{_v(R * u_r)}">'
            f'<joint name="hinge{i}" type="hinge" axis="{_v(u_t)}" range="{lo:.9g} {hi:.9g}" '
            f'armature="{p.armature:.9g}" damping="{p.joint_damping:.9g}" '
            f'frictionloss="{p.joint_frictionloss:.9g}" solreffriction="{p.solref_s:.9g} 1" '
            f'actuatorfrcrange="{-p.joint_peak_torque:.9g} {p.joint_peak_torque:.9g}"/>'
            f'<inertial pos="{_v(com_arm * u_r)}" mass="{m_arm:.9g}" '
            f'fullinertia="{_v(_rod_inertia(u_r, I_arm))}"/>'
            f'<geom class="structure" type="capsule" size="0.01" fromto="0 0 0 {_v(L1 * u_r)}"/>'
            + "".join(rods)
            + "</body>"
        )
        ctrlrange = f'ctrlrange="{-p.motor_max_speed:.9g} {p.motor_max_speed:.9g}"'
        actuators.append(
            f'<velocity name="drive{i}" joint="hinge{i}" gear="{p.gear:.9g}" '
            f'kv="{p.kv_motor:.9g}" {ctrlrange}/>'
            f'<intvelocity name="drive{i}_int" joint="hinge{i}" gear="{p.gear:.9g}" '
            f'kp="{p.ki_motor:.9g}" {ctrlrange} actrange="-1e6 1e6"/>'
        )
    studs = []
    for i in range(3):
        a = g.alpha[i]
        u_r = np.array([math.cos(a), math.sin(a), 0.0])
        u_t = np.array([-math.sin(a), math.cos(a), 0.0])
        for k, sgn in enumerate((-1.0, 1.0)):
            studs.append(f'<site name="stud{i}{k}" pos="{_v(r * u_r + sgn * w2 * u_t)}"/>')

    verts, faces = _annulus_mesh(ring.outer_radius_mm, ring.inner_radius_mm, 0.5)
    bg = render.background
    plat = np.asarray(platform_mm, dtype=np.float64) * MM
    solimp = "0.99 0.9999 0.0001 0.5 2"
    return f"""<mujoco model="csm-delta">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{p.timestep_s:.9g}" gravity="0 0 {-p.gravity:.9g}" integrator="implicitfast"
          solver="Newton" iterations="100" tolerance="1e-12" cone="elliptic">
    <flag contact="disable"/>
  </option>
  <visual>
    <quality shadowsize="0" offsamples="{int(offsamples)}" numslices="64" numstacks="2"/>
    <global offwidth="{width}" offheight="{height}"/>
    <headlight active="0" ambient="0 0 0" diffuse="0 0 0" specular="0 0 0"/>
    <map znear="0.01" zfar="50"/>
  </visual>
  <asset>
    <texture name="wall" type="2d" builtin="checker" width="256" height="256"
             rgb1="{_grey(bg - 3)[:-2]}" rgb2="{_grey(bg + 3)[:-2]}" mark="random" random="0.05"
             markrgb="{_grey(bg + 8)[:-2]}"/>
    <material name="wall" texture="wall" texrepeat="40 40" emission="1" specular="0" shininess="0"/>
    <material name="table" rgba="{_grey(bg + 4)}" emission="1" specular="0" shininess="0"/>
    <material name="disc" rgba="0 0 1 1" emission="1" specular="0" shininess="0"/>
    <material name="ring" rgba="0 1 0 1" emission="1" specular="0" shininess="0"/>
    <mesh name="ring" vertex="{verts}" face="{faces}"/>
  </asset>
  <default>
    <geom contype="0" conaffinity="0" group="0"/>
    <site group="{SITE_GROUP}"/>
    <equality solref="{p.solref_s:.9g} 1" solimp="{solimp}"/>
    <default class="structure">
      <geom group="{STRUCTURE_GROUP}" rgba="0.6 0.6 0.65 1"/>
    </default>
  </default>
  <worldbody>
    <light name="key" directional="true" pos="{_v(cam_mean)}" dir="{_v(light_dir)}"
           diffuse="{_LIGHT_DIFFUSE} {_LIGHT_DIFFUSE} {_LIGHT_DIFFUSE}" specular="0 0 0"
           castshadow="false"/>
    <geom name="wall" type="plane" size="2 2 1" pos="0 0.4 {centre[2]:.9g}"
          zaxis="0 -1 0" material="wall"/>
    <geom name="table" type="box" size="0.8 0.6 0.02" pos="0 0 -0.5" material="table"/>
    {"".join(cam_xml)}
    {"".join(legs)}
    <body name="platform" pos="{_v(plat)}">
      <freejoint name="platform"/>
      <inertial pos="0 0 0" mass="{m_plat:.9g}"
                diaginertia="{I_plat_xy:.9g} {I_plat_xy:.9g} {I_plat_z:.9g}"/>
      <geom class="structure" type="cylinder" size="{rp:.9g} 0.003"/>
      <site name="ee" pos="0 0 0"/>
      {"".join(studs)}
      <geom name="disc" group="{MARKER_GROUP}" type="cylinder"
            size="{disc.outer_radius_mm * MM:.9g} 0.00025" quat="{_v(q_marker)}" material="disc"/>
    </body>
    <body name="target" mocap="true" pos="{_v(centre)}">
      <site name="target" pos="0 0 0"/>
      <geom name="ring" group="{MARKER_GROUP}" type="mesh" mesh="ring" quat="{_v(q_marker)}"
            material="ring"/>
    </body>
  </worldbody>
  <equality>
    {"".join(rods_eq)}
  </equality>
  <actuator>
    {"".join(actuators)}
  </actuator>
</mujoco>
"""


def _rod_inertia(axis: FloatArray, I_perp: float) -> FloatArray:
    """Full inertia (Ixx Iyy Izz Ixy Ixz Iyz) of a slender rod along ``axis`` (unit,
    shape (3,)) about its centre: I_perp across it, ~0 along it."""
    M = I_perp * (np.eye(3) - np.outer(axis, axis)) + 1e-7 * np.outer(axis, axis)
    return np.array([M[0, 0], M[1, 1], M[2, 2], M[0, 1], M[0, 2], M[1, 2]])
