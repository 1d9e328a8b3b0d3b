"""The viser 3D view: a sink that draws snapshots, and never changes them.

The view only draws; its geometry is the controller's: the arm's joints come from
:func:`csm_console.controller.math.kinematics.arm_joint_positions`, the cameras' poses from
:func:`csm_console.controller.math.camera_space.camera_pose_from_view_parameters` (fitted) or
:func:`csm_console.controller.sim.camera_model.camera_pose_from_pinhole` (the simulator's).

The view draws the robot posed from its encoders through the nominal geometry, both
camera frustums with their live images, the pre-plan samples, the target and the end
effector with a trail, and a GUI panel with the image errors, the pre-plan progress and
the state. The only thing it sends back is a 3D target the operator dragged with the
gizmo *and* confirmed with the "Propose gizmo as target" button (the console applies
it: only the operator holding the control lease can).

Units and frames: every public argument is in mm in the robot base frame (origin at the
centre of the fixed platform, z up, workspace at z < 0). The scene itself is in metres
(``M_PER_MM``) so viser's default grid, camera near/far planes and line thicknesses
make sense; conversion happens only at this module's boundary.

Nothing runs at import time; the server starts in :class:`SceneView`'s constructor and
binds to 127.0.0.1 unless told otherwise. The view composes two parts
(:mod:`csm_console.app.scene_parts`): the robot's scene and the GUI panel.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence

import cv2
import numpy as np
import viser
import viser.transforms as vtf
from numpy.typing import ArrayLike, NDArray

from csm_console.app.scene_parts import (
    CAMERA_COLORS,
    M_PER_MM,
    RobotScene,
    ScenePanel,
    to_m,
    to_scene,
)
from csm_console.app.snapshot import CameraView, Snapshot
from csm_console.controller.arrays import FloatArray
from csm_console.controller.math.camera_space import CameraPose
from csm_console.controller.math.kinematics import DeltaGeometry

__all__ = ["SceneView", "frustum_wxyz"]


_IMAGE_PERIOD_S = 0.25  # frustum images at ~4 Hz: assigning .image re-encodes a JPEG
_GUI_PERIOD_S = 0.2  # error plot and state text at ~5 Hz
_IMAGE_SIZE = (320, 240)  # frustum image (width, height), px, downscaled from the camera's


def frustum_wxyz(pose: CameraPose) -> FloatArray:
    """The camera-to-base rotation of ``pose`` as a quaternion (w, x, y, z), shape (4,).

    viser's frustum looks along +z of its own frame with x right and y down (the
    OpenCV convention), so this is the frustum node's orientation.
    """
    return np.asarray(vtf.SO3.from_matrix(pose.R_base_to_cam.T).wxyz, dtype=np.float64)


# --------------------------------------------------------------------------------------
# The view
# --------------------------------------------------------------------------------------


def _frustum_image(view: CameraView) -> NDArray[np.uint8]:
    """The camera's frame, downscaled to ``_IMAGE_SIZE``, RGB, with s (green) and s*
    (red) marked: shape (240, 320, 3), uint8."""
    frame = view.frame
    h, w = frame.shape[:2]
    small = cv2.resize(frame, _IMAGE_SIZE, interpolation=cv2.INTER_AREA)
    rgb = cv2.cvtColor(small, cv2.COLOR_GRAY2RGB) if small.ndim == 2 else small[..., :3].copy()
    sx, sy = _IMAGE_SIZE[0] / w, _IMAGE_SIZE[1] / h
    for point, color in ((view.s, (0, 220, 0)), (view.s_star, (230, 30, 30))):
        if point is not None and np.all(np.isfinite(point)):
            center = (round(float(point[0]) * sx), round(float(point[1]) * sy))
            cv2.circle(rgb, center, 4, color, thickness=2)
    return np.ascontiguousarray(rgb)


class SceneView:
    """A viser sink: draws snapshots; the only thing it sends back is a 3D target the
    operator dragged.

    ``draw`` is meant to be called by one scene thread at ≤ 20 Hz with the newest
    snapshot; ``set_cameras`` and ``set_preplan`` may come from other threads (a lock
    serialises them). GUI callbacks run on viser's thread pool.

    Args:
        geom: the nominal geometry (the robot is drawn through it).
        host: interface to bind; 127.0.0.1 unless the configuration says otherwise.
        port: port to try first (viser moves on to the next free one; 0 lets the OS
            choose); read the actual one from :attr:`port`.
        on_target_mm: called with the gizmo position, shape (3,), mm, base frame, when
            the operator presses "Propose gizmo as target". It may raise (e.g. ValueError
            for an unreachable target); the message is shown in the panel.
    """

    def __init__(
        self,
        geom: DeltaGeometry,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        on_target_mm: Callable[[FloatArray], None] | None = None,
    ) -> None:
        self._geom = geom
        self._on_target_mm = on_target_mm
        self._lock = threading.Lock()
        self._server = viser.ViserServer(
            host=host, port=port, label="csm-console 3D", verbose=False
        )
        self._last_image_t: dict[int, float] = {}
        self._last_gui_t = -math.inf
        self._frustums: list[viser.CameraFrustumHandle] = []
        self._preplan: viser.PointCloudHandle | None = None
        self._closed = False
        # dark like the console; the panel docked and minimized to its rail: open, it
        # covered half of the console's small 3D view (the operator opens it for the
        # gizmo's button)
        self._server.gui.configure_theme(control_width="small", dark_mode=True, show_logo=False)
        self._server.gui.main_panel.dock_right()
        self._server.gui.main_panel.minimize()
        with self._server.atomic():
            self._robot = RobotScene(self._server.scene, geom)
            lo, hi = geom.workspace_bounds()
            self._gizmo = self._server.scene.add_transform_controls(
                "/target_gizmo",
                scale=0.12,
                disable_rotations=True,
                position=to_scene(0.5 * (lo + hi)),
            )
            self._gizmo.on_update(self._on_gizmo_update)
            self._panel = ScenePanel(
                self._server, gizmo_text=self._gizmo_text(), can_send=on_target_mm is not None
            )
            self._panel.send_button.on_click(self._on_send_click)
        self._set_initial_camera(None)

    def _set_initial_camera(self, cameras: Sequence[CameraPose] | None) -> None:
        """New clients look at the workspace from behind the cameras (or from −y)."""
        lo, hi = self._geom.workspace_bounds()
        look_at = 0.5 * (lo + hi)
        look_at[2] = 0.5 * (hi[2] + 0.0)  # between the base and the top of the workspace
        towards = (
            np.mean([c.position for c in cameras], axis=0) - look_at
            if cameras
            else np.array([0.0, -1500.0, 300.0])
        )
        # from the cameras' side, 40° around the robot and above it, close enough for
        # the robot to fill the view with the frustums at its side
        a = math.radians(40.0)
        horiz = np.array(
            [
                math.cos(a) * towards[0] - math.sin(a) * towards[1],
                math.sin(a) * towards[0] + math.cos(a) * towards[1],
            ]
        )
        horiz *= 1100.0 / max(float(np.linalg.norm(horiz)), 1e-9)
        eye = look_at + np.array([horiz[0], horiz[1], 450.0])
        initial = self._server.initial_camera
        initial.position = to_scene(eye)
        initial.look_at = to_scene(look_at)
        initial.up = (0.0, 0.0, 1.0)
        initial.fov = math.radians(45.0)

    # ---- public API ------------------------------------------------------------------

    @property
    def port(self) -> int:
        """The port viser actually bound (it silently moves to the next free one)."""
        return self._server.get_port()

    @property
    def server(self) -> viser.ViserServer:
        """The underlying viser server (for embedding; do not draw on it directly)."""
        return self._server

    def set_cameras(self, cameras: Sequence[CameraPose]) -> None:
        """Replace the camera frustums (`/cameras/<name>`) and aim new clients' view.

        Args:
            cameras: one pose per camera, in the order of ``Snapshot.cameras``.
        """
        with self._lock, self._server.atomic():
            for frustum in self._frustums:
                frustum.remove()
            self._frustums = []
            self._last_image_t.clear()
            for k, cam in enumerate(cameras):
                self._frustums.append(
                    self._server.scene.add_camera_frustum(
                        f"/cameras/{cam.name}",
                        fov=cam.fov_y_rad,
                        aspect=cam.aspect,
                        scale=0.08,
                        thickness=0.002,
                        color=CAMERA_COLORS[k % len(CAMERA_COLORS)],
                        format="jpeg",
                        jpeg_quality=70,
                        wxyz=frustum_wxyz(cam),
                        position=to_m(cam.position),
                    )
                )
            self._set_initial_camera(cameras)

    def set_preplan(self, X_mm: FloatArray | None) -> None:
        """Show the pre-plan samples as a point cloud (`/preplan/samples`).

        Args:
            X_mm: sample positions, shape (N, 3), mm, base frame; None (or N = 0) clears.
        """
        with self._lock, self._server.atomic():
            if self._preplan is not None:
                self._preplan.remove()
                self._preplan = None
            if X_mm is None:
                return
            X = np.asarray(X_mm, dtype=np.float64).reshape(-1, 3)
            X = X[np.all(np.isfinite(X), axis=1)]
            if len(X) == 0:
                return
            self._preplan = self._server.scene.add_point_cloud(
                "/preplan/samples",
                to_m(X),
                (80, 120, 255),
                point_size=0.006,
                point_shape="circle",
                precision="float32",
            )

    def draw(self, snap: Snapshot) -> None:
        """Draw one snapshot. Cheap unless frustum images are due (~4 Hz)."""
        now = time.monotonic()
        with self._lock, self._server.atomic():
            if self._closed:
                return
            self._robot.draw_robot(snap.theta)
            self._robot.draw_markers(snap)
            self._panel.record_errors(snap)
            self._panel.draw_progress(snap)
            if now - self._last_gui_t >= _GUI_PERIOD_S:
                self._last_gui_t = now
                self._panel.draw_state(snap)
                self._panel.draw_plot(snap)
            for k, (view, frustum) in enumerate(zip(snap.cameras, self._frustums, strict=False)):
                if now - self._last_image_t.get(k, -math.inf) >= _IMAGE_PERIOD_S:
                    self._last_image_t[k] = now
                    frustum.image = _frustum_image(view)

    def close(self) -> None:
        """Stop the server and free its port (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._server.stop()

    # ---- the gizmo and the button ----------------------------------------------------

    @property
    def gizmo_position_mm(self) -> FloatArray:
        """Where the target gizmo is, shape (3,), mm, base frame."""
        return np.asarray(self._gizmo.position, dtype=np.float64) / M_PER_MM

    @gizmo_position_mm.setter
    def gizmo_position_mm(self, p_mm: ArrayLike) -> None:
        self._gizmo.position = to_scene(p_mm)
        self._panel.gizmo_md.content = self._gizmo_text()

    @property
    def target_status(self) -> str:
        """The panel's message about the last "Propose gizmo as target" (markdown)."""
        return self._panel.target_md.content

    def send_gizmo_target(self) -> bool:
        """What the button does: pass the gizmo position to ``on_target_mm``.

        Returns:
            True if the callback accepted it. Any exception it raises is shown in the
            panel and swallowed (the runtime validates targets; the view never crashes).
        """
        p_mm = self.gizmo_position_mm
        text = ", ".join(f"{v:.1f}" for v in p_mm)
        if self._on_target_mm is None:
            self._panel.target_md.content = "No target sink is connected."
            return False
        try:
            self._on_target_mm(p_mm.copy())
        except Exception as exc:
            self._panel.target_md.content = f"**Target rejected** ({text}) mm: {exc}"
            return False
        self._panel.target_md.content = (
            f"Target proposed: ({text}) mm — apply it in the console (needs control)"
        )
        return True

    def _on_send_click(self, _event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        self.send_gizmo_target()

    def _on_gizmo_update(self, _event: viser.TransformControlsEvent) -> None:
        # Only a label: robots should not chase a dragged gizmo.
        self._panel.gizmo_md.content = self._gizmo_text()

    def _gizmo_text(self) -> str:
        p = self.gizmo_position_mm
        return f"gizmo: ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm"

    # ---- drawing ---------------------------------------------------------------------
