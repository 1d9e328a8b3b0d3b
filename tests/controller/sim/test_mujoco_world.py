"""The MuJoCo world (csm_console.controller.sim.mujoco_world): the closed chains against the
project's FK of the true robot, the drives' step response against their parameters, and
the rendered marker's centroid against its true projection (docs/mujoco.md).

Outside CI the tests are skipped when ``mujoco`` is not installed; under ``CI=true`` a
missing ``mujoco`` fails them (.ci/run installs it and Mesa's EGL).
"""

from __future__ import annotations

import gc
import importlib
import math
import os
from dataclasses import replace

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: headless on the CPU
if os.environ.get("CI", "").lower() in ("1", "true"):
    importlib.import_module("mujoco")
else:
    pytest.importorskip("mujoco", reason="the optional mujoco extra is not installed")

import mujoco

from csm_console.controller.math.kinematics import forward_kinematics, inverse_kinematics
from csm_console.controller.sim.mujoco_params import MujocoParams
from csm_console.controller.sim.mujoco_world.rig import MujocoRig, build_model, symmetric_inertia
from csm_console.controller.sim.rig import RigConfig, SimRig
from csm_console.controller.sim.robot import TrueRobot

CFG = RigConfig()


def _rig(params: MujocoParams | None = None, robot: TrueRobot | None = None) -> MujocoRig:
    tr = robot if robot is not None else SimRig.draw_robot(CFG, 0)
    return MujocoRig(CFG, true_robot=tr, noise_seed=0, params=params)


def _quat_angle_deg(q: np.ndarray) -> float:
    return math.degrees(2.0 * math.acos(min(1.0, abs(float(q[0])) / float(np.linalg.norm(q)))))


@pytest.mark.timeout(300)
def test_platform_matches_fk_of_true_robot_at_200_poses() -> None:
    rig = _rig()
    robot, m = rig.robot, rig.model
    free = m.jnt_qposadr[m.joint("platform").id]
    rng = np.random.default_rng(7)
    lo, hi = CFG.nominal.workspace_bounds()
    pos_err, rot_err = [], []
    for _ in range(200):
        P = rng.uniform(lo, hi)
        # start 1 mm off the chains' manifold: MuJoCo's constraints must close them
        robot.set_pose(inverse_kinematics(P, robot.true_robot.geometry), rng.normal(0, 0.6, 3))
        for _ in range(100):  # 50 ms held by the drives, gravity on
            mujoco.mj_step(m, robot.data)
        fk = forward_kinematics(robot.theta, robot.true_robot.geometry)
        pos_err.append(float(np.linalg.norm(robot.position() - fk)))
        rot_err.append(_quat_angle_deg(robot.data.qpos[free + 3 : free + 7]))
    assert max(pos_err) <= 0.05, max(pos_err)
    assert max(rot_err) <= 0.05, max(rot_err)


def test_constraints_hold_while_moving() -> None:
    rig = _rig()
    robot = rig.robot
    worst = 0.0
    for k, cmd in enumerate(([1.5, -1.0, 1.0], [-2.0, 2.0, 0.5], [0.0, -1.0, -1.5])):
        robot.command(cmd, 0.2 * k)
        for j in range(1, 21):
            robot.advance_to(0.2 * k + 0.01 * j)
            fk = forward_kinematics(robot.theta, robot.true_robot.geometry)
            worst = max(worst, float(np.linalg.norm(robot.position() - fk)))
    assert worst <= 0.05, worst


def _step_rig(gravity: bool) -> MujocoRig:
    """The nominal robot (no drawn errors) at the workspace centre, friction off."""
    params = replace(MujocoParams(), joint_frictionloss=0.0, gravity=9.81 if gravity else 0.0)
    rig = MujocoRig(
        CFG,
        true_robot=TrueRobot(CFG.nominal),
        noise_seed=0,
        params=params,
        start_p=CFG.nominal.workspace_center,
    )
    return rig


def _predicted_speed(
    params: MujocoParams, inertia: float, w_cmd: float, t: np.ndarray
) -> np.ndarray:
    """The PI velocity loop on a rigid inertia, I·ω̇ = Kv(ωc − ω) + Ki(ωc·t − q) − b·ω,
    integrated finely; no torque limit."""
    Kv, Ki, b = params.joint_kv, params.joint_ki, params.joint_damping
    h = 1e-5
    q = w = 0.0
    out, k = [], 0
    for n in range(int(t[-1] / h) + 2):
        tn = n * h
        while k < len(t) and t[k] <= tn + 1e-12:
            out.append(w)
            k += 1
        a = (Kv * (w_cmd - w) + Ki * (w_cmd * tn - q) - b * w) / inertia
        w += a * h
        q += w * h
    return np.asarray(out)


def test_velocity_step_follows_the_drive_model() -> None:
    rig = _step_rig(gravity=False)
    inertia = symmetric_inertia(rig.robot)
    w_cmd = 0.4  # small: the torque limit is not reached (Kv·ωc ≈ 0.56 N·m < 1.5 N·m)
    rig.command([w_cmd] * 3, 0.0)
    times = np.arange(0.005, 0.2, 0.005)
    measured = []
    for t in times:
        rig.advance_to(float(t))
        measured.append(float(np.mean(rig.robot.omega)))
    predicted = _predicted_speed(rig.params, inertia, w_cmd, times)
    assert np.max(np.abs(np.asarray(measured) - predicted)) <= 0.05 * w_cmd
    # the time constant the parameters give: I / (Kv + b) ≈ 26 ms
    assert 0.015 < rig.params.servo_tau_s(inertia) < 0.04


def test_large_step_is_torque_limited_and_speed_limited() -> None:
    rig = _step_rig(gravity=False)
    inertia = symmetric_inertia(rig.robot)
    p = rig.params
    rig.command([5.0] * 3, 0.0)  # beyond the drives' 2 rad/s
    rig.advance_to(0.01)
    accel = float(np.mean(rig.robot.omega)) / 0.01
    # the acceleration the torque limit allows on that inertia (less the damping)
    assert accel == pytest.approx(p.joint_peak_torque / inertia, rel=0.08)
    assert np.allclose(np.abs(rig.robot.joint_torque()), p.joint_peak_torque, rtol=1e-6)
    rig.advance_to(0.6)
    assert np.allclose(rig.robot.omega, p.joint_max_speed, atol=0.03)


def test_gravity_makes_the_limits_pose_and_direction_dependent() -> None:
    up_down = []
    for sign in (1.0, -1.0):  # +: the elbows go down (with gravity), −: up
        rig = _step_rig(gravity=True)
        rig.command([sign * 5.0] * 3, 0.0)
        rig.advance_to(0.01)
        up_down.append(abs(float(np.mean(rig.robot.omega))) / 0.01)
    assert up_down[0] > 1.1 * up_down[1]


def test_encoders_read_hinges_with_offsets_and_resolution() -> None:
    rig = _rig()
    rig.advance_to(0.1)
    enc = rig.robot.encoders_at(0.05)
    true = rig.robot.hinge_angles_at(0.05)
    step = math.radians(CFG.dynamics.encoder_resolution_deg)
    assert np.allclose(enc / step, np.round(enc / step))
    assert np.all(
        np.abs(enc - true - np.asarray(rig.true_robot.encoder_offsets)) <= step / 2 + 1e-12
    )


def test_command_is_held_for_the_control_period() -> None:
    rig = _rig()
    rig.command([0.5, 0.5, 0.5], 0.048)
    rig.advance_to(0.047)
    assert np.all(rig.robot.data.ctrl == 0.0)
    rig.advance_to(0.0965)
    assert np.allclose(rig.robot.data.ctrl[0:6:2], 0.5 * rig.params.gear)


@pytest.mark.timeout(300)
def test_rendered_disc_centroid_is_unbiased() -> None:
    """The centroid of the disc's rendered coverage (MuJoCo's render of the marker pass,
    through the lens) against the true projection of MuJoCo's site ``ee``: MuJoCo's 4×
    multisampling as the anti-aliasing."""
    rig = _rig()
    robot, imager = rig.robot, rig.imager
    rng = np.random.default_rng(3)
    lo, hi = CFG.nominal.workspace_bounds()
    errs = []
    for _ in range(12):
        robot.set_pose(inverse_kinematics(rng.uniform(lo, hi), robot.true_robot.geometry))
        q = robot.data.qpos.copy()
        ee = robot.position()
        cover = imager.coverages([q], [None])
        for k, cam in enumerate(rig.cameras):
            diff = imager.undistorted(cover[k][0], k).astype(np.float64)
            uv = cam.project(ee)
            u0, v0 = (int(np.rint(c)) for c in uv)
            vv, uu = np.mgrid[v0 - 15 : v0 + 16, u0 - 15 : u0 + 16]
            win = diff[v0 - 15 : v0 + 16, u0 - 15 : u0 + 16]
            errs.append(
                [(win * uu).sum() / win.sum() - uv[0], (win * vv).sum() / win.sum() - uv[1]]
            )
    e = np.asarray(errs)
    assert np.all(np.abs(e.mean(axis=0)) <= 0.05), e.mean(axis=0)  # the bias
    assert float(np.sqrt(np.mean(e**2))) <= 0.05  # and the scatter of single poses


def test_frames_are_8bit_grey_with_both_markers_detectable() -> None:
    from csm_console.controller.vision.detector import MarkerDetector

    rig = _rig()
    rig.advance_to(0.06)
    obs = rig.capture(0.0)
    assert all(f.dtype == np.uint8 and f.shape == (480, 640) for f in obs.frames)
    det = MarkerDetector()
    truth = rig.truth_at(0.005)
    for k, frame in enumerate(obs.frames):
        found = det.detect(frame)
        uv_ee = rig.cameras[k].project(truth.end_effector)
        uv_t = rig.cameras[k].project(truth.target)
        assert found.disc.uv is not None and found.ring.uv is not None
        assert np.linalg.norm(found.disc.uv - uv_ee) < 0.5
        assert np.linalg.norm(found.ring.uv - uv_t) < 0.5


@pytest.mark.timeout(300)
def test_windowed_frames_equal_full_frame_renders() -> None:
    """The markers' pass in boxes around the markers gives the frames of the pass over
    the whole render (noise off): moving fast (the blur widens the boxes), the target
    hidden, and the target on the disc (the two boxes merge; the depth test decides)."""
    rig = _rig()
    rig.imager.read_noise = 0.0
    rig.command([2.0, -2.0, 1.5], 0.0)
    rig.advance_to(0.3)
    cases = []
    for t in (0.05, 0.15, 0.25):
        times = rig.exposure_times(t)
        qpos = [rig.robot.qpos_at(float(s)) for s in times]
        targets = [row * 1e-3 for row in rig.target_at(times)]
        cases.append((qpos, targets))
        cases.append((qpos, [None] * len(times)))
    on_disc = [1e-3 * rig.truth_at(float(s)).end_effector for s in times]
    cases.append((qpos, on_disc))
    merged = 0
    for qpos, targets in cases:
        boxes = rig.imager.marker_boxes(qpos, targets)
        merged += sum(len(b) == 1 for b in boxes)
        rig.imager.windowed = False
        full = rig.imager.frames(qpos, targets)
        rig.imager.windowed = True
        windowed = rig.imager.frames(qpos, targets)
        for a, b in zip(full, windowed, strict=True):
            assert int(np.max(np.abs(a.astype(int) - b.astype(int)))) <= 1
    assert merged >= 2 * 3 + 2  # hidden target: the disc's box alone; on the disc: merged


def test_a_collected_world_leaves_the_other_worlds_renders_alone() -> None:
    """Each world's cameras have their own GL context; freeing one world's MuJoCo
    context while another's was current deleted that one's buffers and display lists
    (the same ids), and its marker pass rendered something else."""
    first, second = _rig(), _rig()
    q = second.robot.data.qpos.copy()
    before = [disc.copy() for disc, _ in second.imager.coverages([q], [None])]
    del first
    gc.collect()
    after = [disc for disc, _ in second.imager.coverages([q], [None])]
    assert all(np.array_equal(a, b) for a, b in zip(before, after, strict=True))
    third = _rig()
    del second
    gc.collect()
    assert all(
        np.array_equal(a, b)
        for a, (b, _) in zip(before, third.imager.coverages([q], [None]), strict=True)
    )


def test_model_is_the_true_robot() -> None:
    tr = SimRig.draw_robot(CFG, 4)
    model, _ = build_model(CFG, tr, MujocoParams())
    assert model.opt.timestep <= 0.001
    for i in range(3):
        body = model.body(f"arm{i}")
        a = tr.geometry.alpha[i]
        assert np.allclose(body.pos, 1e-3 * tr.geometry.R * np.array([math.cos(a), math.sin(a), 0]))
