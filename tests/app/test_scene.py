"""The viser view: the frustum's orientation, a real server that a real websocket client
hears from, and the target button's error path (its geometry is tested with
csm_console.controller.math.kinematics and csm_console.controller.math.camera_space)."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest
import viser.transforms as vtf

from csm_console.app.scene import SceneView, frustum_wxyz
from csm_console.app.snapshot import CameraView, PreplanProgress, Snapshot
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    forward_kinematics,
    inverse_kinematics,
)
from csm_console.controller.sim.camera_model import camera_pose_from_pinhole, default_camera_pair

GEOM = DeltaGeometry()
LO, HI = GEOM.workspace_bounds()


def _rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle of Ra·Rbᵀ, rad."""
    c = 0.5 * (np.trace(Ra @ Rb.T) - 1.0)
    return math.acos(min(1.0, max(-1.0, c)))


# ---- the frustum ---------------------------------------------------------------


def test_frustum_quaternion_maps_camera_axes_to_base():
    pose = camera_pose_from_pinhole(default_camera_pair(GEOM.workspace_center)[1], "c")
    R_cam_to_base = vtf.SO3(frustum_wxyz(pose)).as_matrix()
    np.testing.assert_allclose(R_cam_to_base @ np.array([0.0, 0.0, 1.0]), pose.forward, atol=1e-9)
    np.testing.assert_allclose(R_cam_to_base, pose.R_base_to_cam.T, atol=1e-9)


# ---- the server ---------------------------------------------------------------------


def _snapshot(seq: int, p_mm: np.ndarray, *, lost: bool = False) -> Snapshot:
    theta = inverse_kinematics(p_mm, GEOM)
    e = None if lost else np.array([3.0, -4.0]) / (1 + seq)
    views = tuple(
        CameraView(
            frame=np.zeros((480, 640), np.uint8),
            frame_t=0.05 * seq,
            detections=None,
            s=None if lost else np.array([320.0, 240.0]),
            s_star=np.array([330.0, 250.0]),
            e=e,
        )
        for _ in range(2)
    )
    return Snapshot(
        seq=seq,
        t=0.05 * seq,
        captured_at=time.time(),
        state="tracking",
        message="following the target",
        theta=theta,
        q_dot=np.zeros(3),
        p_mm=forward_kinematics(theta, GEOM),
        cameras=views,
        target_mm=None if seq % 5 == 0 else p_mm + np.array([10.0, 0.0, 0.0]),
        err_true_mm=0.4,
        err_vms_mm=None,
        cycle_ms=1.2,
        preplan=PreplanProgress(running=True, index=seq, total=50),
        trial=None,
        stopped=False,
        fault=None,
    )


def _circle(k: int) -> np.ndarray:
    c = np.asarray(GEOM.workspace_center)
    return c + 60.0 * np.array([math.cos(0.2 * k), math.sin(0.2 * k), 0.1 * math.sin(0.5 * k)])


def _port_is_free(port: int) -> bool:
    """Whether a server could listen on ``port`` now (with SO_REUSEADDR, as asyncio's
    servers do: the closed connection's TIME_WAIT would block a plain bind)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


@pytest.fixture()
def view():
    v = SceneView(GEOM, port=0)
    try:
        yield v
    finally:
        v.close()


def test_a_websocket_client_receives_the_scene_and_close_frees_the_port():
    import viser
    from websockets.sync.client import connect

    view = SceneView(GEOM, port=0)
    port = view.port
    try:
        assert port > 0 and view.server.get_host() == "127.0.0.1"
        view.set_cameras(
            [
                camera_pose_from_pinhole(c, f"cam{k}")
                for k, c in enumerate(default_camera_pair(GEOM.workspace_center))
            ]
        )
        rng = np.random.default_rng(0)
        view.set_preplan(rng.uniform(LO, HI, size=(300, 3)))
        times = []
        for k in range(60):
            snap = _snapshot(k, _circle(k), lost=k % 9 == 0)
            t0 = time.perf_counter()
            view.draw(snap)
            times.append(time.perf_counter() - t0)
        # The first draw also encodes both frustum JPEGs; the rest (< 0.25 s later) don't.
        ms = 1e3 * np.array(times)
        print(
            f"\ndraw(): {ms[0]:.2f} ms with 2 frustum images; without: median "
            f"{np.median(ms[1:]):.2f} ms, p90 {np.percentile(ms[1:], 90):.2f} ms, "
            f"max {ms[1:].max():.2f} ms"
        )

        received: list[bytes] = []
        with connect(
            f"ws://127.0.0.1:{port}",
            subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
            open_timeout=5,
        ) as ws:
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline and sum(map(len, received)) < 20_000:
                view.draw(_snapshot(100 + len(received), _circle(len(received))))
                try:
                    msg = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                received.append(msg if isinstance(msg, bytes) else msg.encode())
        # The backlog carries the meshes, frustums with JPEGs and the 300-point cloud.
        assert len(received) >= 1
        assert sum(map(len, received)) >= 20_000
    finally:
        view.close()
    deadline = time.monotonic() + 5.0
    while not _port_is_free(port) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _port_is_free(port)
    with pytest.raises(OSError):  # nobody listens any more
        socket.create_connection(("127.0.0.1", port), timeout=1.0).close()


def test_draw_handles_clearing_and_jumps(view):
    view.set_preplan(np.asarray([GEOM.workspace_center]))
    view.set_preplan(None)
    view.draw(_snapshot(0, _circle(0)))  # target None at seq 0: hidden
    assert not view._robot.target.visible
    for k in range(1, 10):
        view.draw(_snapshot(k, _circle(k)))
    assert view._robot.target.visible and len(view._robot.trail) == 10
    far = np.asarray(GEOM.workspace_center) + np.array([0.0, 0.0, 100.0])
    view.draw(_snapshot(10, far))  # a jump clears the trail
    assert len(view._robot.trail) == 1 and not view._robot.trail_handle.visible


def test_send_button_shows_a_rejected_target_and_survives():
    sent: list[np.ndarray] = []

    def reject(p_mm: np.ndarray) -> None:
        sent.append(p_mm)
        raise ValueError("target outside the workspace box")

    view = SceneView(GEOM, port=0, on_target_mm=reject)
    try:
        view.gizmo_position_mm = [0.0, 0.0, 100.0]
        # The button's registered callback (what viser calls on click).
        (callback,) = view._panel.send_button._impl.update_cb
        callback(None)
        assert "outside the workspace box" in view.target_status
        assert "Target rejected" in view.target_status
        np.testing.assert_allclose(sent[0], [0.0, 0.0, 100.0], atol=1e-3)
        view.draw(_snapshot(1, _circle(1)))  # still alive
    finally:
        view.close()


def test_send_button_passes_the_gizmo_position_in_mm():
    sent: list[np.ndarray] = []
    view = SceneView(GEOM, port=0, on_target_mm=sent.append)
    try:
        p = np.asarray(GEOM.workspace_center) + np.array([20.0, -30.0, 40.0])
        view.gizmo_position_mm = p
        assert view.send_gizmo_target()
        np.testing.assert_allclose(sent[0], p, atol=1e-3)
        assert "Target proposed" in view.target_status
    finally:
        view.close()
