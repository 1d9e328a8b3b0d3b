"""The MuJoCo world's figures for docs/mujoco.md:
``python -m csm_console.controller.sim.mujoco_world.measure`` prints them (a few tens of seconds).

- the closed chains against the project's FK of the true robot (200 random poses, each
  started 1 mm off the constraints and held 50 ms by the drives, gravity on) and the
  platform's rotation;
- the constraint drift while moving (three joint-speed commands of 0.2 s, every 10 ms);
- the servo's time constant and the emergent acceleration limit at the workspace centre;
- the disc's centroid bias in the rendered coverage against its true projection;
- the wall time of MuJoCo's physics and of one frame pair.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import mujoco
import numpy as np

from csm_console.controller.math.kinematics import forward_kinematics, inverse_kinematics
from csm_console.controller.sim.mujoco_params import MujocoParams
from csm_console.controller.sim.mujoco_world.rig import MujocoRig, symmetric_inertia
from csm_console.controller.sim.rig import RigConfig, SimRig
from csm_console.controller.sim.robot import TrueRobot

__all__ = ["main"]


def main() -> None:
    cfg = RigConfig(engine="mujoco")
    rig = MujocoRig(cfg, true_robot=SimRig.draw_robot(cfg, 0), noise_seed=0)
    robot, m = rig.robot, rig.model
    free = m.jnt_qposadr[m.joint("platform").id]
    rng = np.random.default_rng(7)
    lo, hi = cfg.nominal.workspace_bounds()
    pos, rot, viol = [], [], []
    for _ in range(200):
        P = rng.uniform(lo, hi)
        robot.set_pose(inverse_kinematics(P, robot.true_robot.geometry), rng.normal(0, 0.6, 3))
        for _ in range(100):
            mujoco.mj_step(m, robot.data)
        fk = forward_kinematics(robot.theta, robot.true_robot.geometry)
        pos.append(float(np.linalg.norm(robot.position() - fk)))
        q = robot.data.qpos[free + 3 : free + 7]
        cos_half = min(1.0, abs(float(q[0])) / float(np.linalg.norm(q)))
        rot.append(math.degrees(2 * math.acos(cos_half)))
        viol.append(float(np.max(np.abs(robot.data.efc_pos[: robot.data.ne]))) * 1e3)
    print(f"engine: mujoco {mujoco.__version__}; timestep {m.opt.timestep * 1e3:g} ms, solver")
    print(f"  Newton, integrator implicitfast, equality solref {rig.params.solref_s * 1e3:g} ms")
    print(
        f"FK of the true robot, 200 poses: max {max(pos):.5f} mm, mean {np.mean(pos):.5f} mm;"
        f" platform rotation max {max(rot):.5f}°; constraint residual max {max(viol):.5f} mm"
    )
    rig = MujocoRig(cfg, true_robot=SimRig.draw_robot(cfg, 0), noise_seed=0)
    worst = 0.0
    t0 = time.perf_counter()
    for k, cmd in enumerate(([1.5, -1.0, 1.0], [-2.0, 2.0, 0.5], [0.0, -1.0, -1.5])):
        rig.robot.command(cmd, 0.2 * k)
        for j in range(1, 21):
            rig.robot.advance_to(0.2 * k + 0.01 * j)
            fk = forward_kinematics(rig.robot.theta, rig.robot.true_robot.geometry)
            worst = max(worst, float(np.linalg.norm(rig.robot.position() - fk)))
    physics_s = time.perf_counter() - t0
    print(f"drift while moving (up to 2 rad/s): max {worst:.5f} mm")
    print(f"physics: {physics_s / 0.6:.3f} s wall per simulated s (with the checks)")

    params = replace(MujocoParams(), joint_frictionloss=0.0, gravity=0.0)
    step = MujocoRig(
        cfg,
        true_robot=TrueRobot(cfg.nominal),
        noise_seed=0,
        params=params,
        start_p=cfg.nominal.workspace_center,
    )
    inertia = symmetric_inertia(step.robot)
    print(
        f"workspace centre: inertia per joint (three together) {inertia:.5f} kg·m²; servo"
        f" τ = I/(Kv + b) = {params.servo_tau_s(inertia) * 1e3:.1f} ms; torque limit"
        f" {params.joint_peak_torque:g} N·m → {params.joint_peak_torque / inertia:.1f} rad/s²"
    )
    for label, g in (("down", 1.0), ("up", -1.0)):
        r = MujocoRig(
            cfg,
            true_robot=TrueRobot(cfg.nominal),
            noise_seed=0,
            params=replace(MujocoParams(), gravity=9.81),
            start_p=cfg.nominal.workspace_center,
        )
        r.command([5.0 * g] * 3, 0.0)
        r.advance_to(0.01)
        accel = abs(float(np.mean(r.robot.omega))) / 0.01
        print(f"  with gravity and friction, elbows {label}: {accel:.1f} rad/s² over 10 ms")

    rig = MujocoRig(cfg, true_robot=SimRig.draw_robot(cfg, 0), noise_seed=0)
    rng = np.random.default_rng(3)
    errs = []
    for _ in range(40):
        rig.robot.set_pose(inverse_kinematics(rng.uniform(lo, hi), rig.true_robot.geometry))
        q = rig.robot.data.qpos.copy()
        ee = rig.robot.position()
        cover = rig.imager.coverages([q], [None])
        for k, cam in enumerate(rig.cameras):
            a = rig.imager.undistorted(cover[k][0], k).astype(np.float64)
            uv = cam.project(ee)
            u0, v0 = (int(np.rint(c)) for c in uv)
            vv, uu = np.mgrid[v0 - 15 : v0 + 16, u0 - 15 : u0 + 16]
            w = a[v0 - 15 : v0 + 16, u0 - 15 : u0 + 16]
            errs.append([(w * uu).sum() / w.sum() - uv[0], (w * vv).sum() / w.sum() - uv[1]])
    e = np.asarray(errs)
    print(
        f"disc centroid − true projection, 40 poses × 2 cameras, MSAA 4×: mean"
        f" ({e[:, 0].mean():+.4f}, {e[:, 1].mean():+.4f}) px, rms {np.sqrt((e**2).mean()):.4f}"
        f" px, max {np.abs(e).max():.4f} px"
    )
    rig.advance_to(0.5)
    t0 = time.perf_counter()
    for k in range(10):
        rig.capture(0.048 * k)
    per = (time.perf_counter() - t0) / 10
    print(f"one capture (2 cameras × {cfg.exposure_samples} instants): {per * 1e3:.0f} ms wall")


if __name__ == "__main__":
    main()
