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
(``_M_PER_MM``) so viser's default grid, camera near/far planes and line thicknesses
make sense; conversion happens only at this module's boundary.

Nothing runs at import time; the server starts in :class:`SceneView`'s constructor and
binds to 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence

import cv2
import numpy as np
import viser
import viser.transforms as vtf
import viser.uplot
from numpy.typing import ArrayLike, NDArray

from csm_console.app.snapshot import CameraView, Snapshot
from csm_console.controller.math.camera_space import CameraPose
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    arm_joint_positions,
    forward_kinematics,
    parallelogram_segments,
)

__all__ = ["SceneView", "frustum_wxyz"]

FloatArray = NDArray[np.float64]

_M_PER_MM = 1e-3
_IMAGE_PERIOD_S = 0.25  # frustum images at ~4 Hz: assigning .image re-encodes a JPEG
_GUI_PERIOD_S = 0.2  # error plot and state text at ~5 Hz
_IMAGE_SIZE = (320, 240)  # frustum image (width, height), px, downscaled from the camera's
_PLOT_WINDOW_S = 10.0
_TRAIL_LENGTH = 200
_TRAIL_MIN_STEP_MM = 0.5  # positions closer than this to the last one are not appended
_TRAIL_JUMP_MM = 50.0  # a step longer than this (one draw, ≤ 20 Hz) clears the trail
_ARM_COLORS = ((220, 60, 60), (60, 170, 60), (60, 90, 220))
_CAMERA_COLORS = ((214, 39, 40), (31, 119, 180), (44, 160, 44), (148, 103, 189))


def frustum_wxyz(pose: CameraPose) -> FloatArray:
    """The camera-to-base rotation of ``pose`` as a quaternion (w, x, y, z), shape (4,).

    viser's frustum looks along +z of its own frame with x right and y down (the
    OpenCV convention), so this is the frustum node's orientation.
    """
    return np.asarray(vtf.SO3.from_matrix(pose.R_base_to_cam.T).wxyz, dtype=np.float64)


# --------------------------------------------------------------------------------------
# The view
# --------------------------------------------------------------------------------------


def _m(x_mm: ArrayLike) -> NDArray[np.float32]:
    """mm → scene metres, float32 (what viser sends)."""
    return (np.asarray(x_mm, dtype=np.float64) * _M_PER_MM).astype(np.float32)


def _nice_ceiling(x: float) -> float:
    """The smallest of 1, 2, 5 × 10^k that is ≥ x (and ≥ 1)."""
    if x <= 1.0:
        return 1.0
    decade = 10.0 ** math.floor(math.log10(x))
    return next(m * decade for m in (1.0, 2.0, 5.0, 10.0) if m * decade >= x)


def _hex(rgb: tuple[int, int, int]) -> str:
    """(r, g, b) 0–255 → "#rrggbb" (uPlot wants CSS colours, viser's scene RGB tuples)."""
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def _pos(x_mm: ArrayLike) -> tuple[float, float, float]:
    """A position (or a size) in mm → scene metres, as the plain tuple viser takes."""
    x = np.asarray(x_mm, dtype=np.float64).reshape(3) * _M_PER_MM
    return float(x[0]), float(x[1]), float(x[2])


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
        alpha = np.asarray(geom.alpha)
        self._tangents = np.stack([-np.sin(alpha), np.cos(alpha), np.zeros(3)], axis=-1)
        self._rod_gap_mm = 0.6 * geom.r
        self._last_theta: FloatArray | None = None
        self._trail: deque[FloatArray] = deque(maxlen=_TRAIL_LENGTH)
        self._errors: deque[tuple[float, tuple[float, ...]]] = deque()
        self._last_image_t: dict[int, float] = {}
        self._last_gui_t = -math.inf
        self._frustums: list[viser.CameraFrustumHandle] = []
        self._preplan: viser.PointCloudHandle | None = None
        self._plot: viser.GuiUplotHandle | None = None
        self._plot_cameras = 0
        self._plot_ymax = 1.0
        self._closed = False
        # dark like the console; the panel collapsible so the robot gets the space
        self._server.gui.configure_theme(control_width="small", dark_mode=True, show_logo=False)
        self._server.gui.main_panel.dock_right()
        with self._server.atomic():
            self._build_static()
            self._build_gui()
        self._set_initial_camera(None)

    # ---- construction ----------------------------------------------------------------

    def _build_static(self) -> None:
        geom, scene = self._geom, self._server.scene
        B, _, _ = arm_joint_positions(np.zeros(3), np.zeros(3), geom)
        lo, hi = geom.workspace_bounds()
        center = 0.5 * (lo + hi)
        scene.add_grid(
            "/floor",
            width=1.5,
            height=1.5,
            cell_size=0.05,
            section_size=0.25,
            position=_pos([center[0], center[1], lo[2] - 50.0]),
        )
        scene.add_box(
            "/workspace",
            color=(150, 150, 150),
            dimensions=_pos(geom.workspace_size),
            wireframe=True,
            position=_pos(center),
        )
        tri = np.array([[0, 1, 2]], dtype=np.uint32)
        scene.add_mesh_simple(
            "/robot/base", _m(B), tri, color=(120, 120, 130), side="double", opacity=0.8
        )
        # The platform only translates: a fixed triangle moved by its position.
        self._platform = scene.add_mesh_simple(
            "/robot/platform",
            _m(B * (geom.r / geom.R)),
            tri,
            color=(230, 160, 40),
            side="double",
        )
        self._upper: list[viser.LineSegmentsHandle] = []
        self._lower: list[viser.LineSegmentsHandle] = []
        for i in range(3):
            self._upper.append(
                scene.add_line_segments(
                    f"/robot/arm{i}/upper",
                    np.zeros((1, 2, 3), np.float32),
                    _ARM_COLORS[i],
                    thickness=0.012,
                )
            )
            self._lower.append(
                scene.add_line_segments(
                    f"/robot/arm{i}/lower",
                    np.zeros((4, 2, 3), np.float32),
                    _ARM_COLORS[i],
                    thickness=0.005,
                )
            )
        self._target = scene.add_icosphere(
            "/target", radius=0.009, color=(230, 30, 30), visible=False
        )
        self._end_effector = scene.add_icosphere(
            "/end_effector", radius=0.007, color=(30, 200, 30), visible=False
        )
        # where the intercept plan means to meet the target (the cameras' violet diamond)
        self._plan = scene.add_icosphere(
            "/intercept_plan", radius=0.005, color=(192, 132, 252), visible=False
        )
        self._trail_handle = scene.add_line_segments(
            "/trail",
            np.zeros((1, 2, 3), np.float32),
            (40, 160, 40),
            thickness=2.0,
            thickness_units="screen",
            visible=False,
        )
        self._gizmo = scene.add_transform_controls(
            "/target_gizmo",
            scale=0.12,
            disable_rotations=True,
            position=_pos(center),
        )
        self._gizmo.on_update(self._on_gizmo_update)

    def _build_gui(self) -> None:
        gui = self._server.gui
        self._state_md = gui.add_markdown("**state** —")
        self._progress = gui.add_progress_bar(0.0)
        self._progress_md = gui.add_markdown("pre-plan: —")
        with gui.add_folder("Target gizmo"):
            self._gizmo_md = gui.add_markdown(self._gizmo_text())
            self._send_button = gui.add_button(
                "Propose gizmo as target", disabled=self._on_target_mm is None
            )
            self._send_button.on_click(self._on_send_click)
            self._target_md = gui.add_markdown("")
        self._plot_folder = gui.add_folder("Image error |e| (px)")

    def _ensure_plot(self, n_cameras: int) -> viser.GuiUplotHandle:
        """The error plot, (re)built for ``n_cameras`` series."""
        if self._plot is not None and self._plot_cameras == n_cameras:
            return self._plot
        if self._plot is not None:
            self._plot.remove()
        series: list[viser.uplot.Series] = [{"label": "t (s)"}]
        for k in range(n_cameras):
            series.append(
                {
                    "label": f"cam{k}",
                    "stroke": _hex(_CAMERA_COLORS[k % len(_CAMERA_COLORS)]),
                    "width": 2,
                }
            )
        with self._plot_folder:
            self._plot = self._server.gui.add_uplot(
                data=tuple(np.zeros(0) for _ in range(n_cameras + 1)),
                series=tuple(series),
                scales=self._plot_scales(1.0),
                aspect=1.6,
            )
        self._plot_cameras = n_cameras
        self._plot_ymax = 1.0
        return self._plot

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
        initial.position = _pos(eye)
        initial.look_at = _pos(look_at)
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
                        color=_CAMERA_COLORS[k % len(_CAMERA_COLORS)],
                        format="jpeg",
                        jpeg_quality=70,
                        wxyz=frustum_wxyz(cam),
                        position=_m(cam.position),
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
                _m(X),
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
            self._draw_robot(snap.theta)
            self._draw_markers(snap)
            self._record_errors(snap)
            self._draw_progress(snap)
            if now - self._last_gui_t >= _GUI_PERIOD_S:
                self._last_gui_t = now
                self._draw_state(snap)
                self._draw_plot(snap)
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
        return np.asarray(self._gizmo.position, dtype=np.float64) / _M_PER_MM

    @gizmo_position_mm.setter
    def gizmo_position_mm(self, p_mm: ArrayLike) -> None:
        self._gizmo.position = _pos(p_mm)
        self._gizmo_md.content = self._gizmo_text()

    @property
    def target_status(self) -> str:
        """The panel's message about the last "Propose gizmo as target" (markdown)."""
        return self._target_md.content

    def send_gizmo_target(self) -> bool:
        """What the button does: pass the gizmo position to ``on_target_mm``.

        Returns:
            True if the callback accepted it. Any exception it raises is shown in the
            panel and swallowed (the runtime validates targets; the view never crashes).
        """
        p_mm = self.gizmo_position_mm
        text = ", ".join(f"{v:.1f}" for v in p_mm)
        if self._on_target_mm is None:
            self._target_md.content = "No target sink is connected."
            return False
        try:
            self._on_target_mm(p_mm.copy())
        except Exception as exc:
            self._target_md.content = f"**Target rejected** ({text}) mm: {exc}"
            return False
        self._target_md.content = (
            f"Target proposed: ({text}) mm — apply it in the console (needs control)"
        )
        return True

    def _on_send_click(self, _event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
        self.send_gizmo_target()

    def _on_gizmo_update(self, _event: viser.TransformControlsEvent) -> None:
        # Only a label: robots should not chase a dragged gizmo.
        self._gizmo_md.content = self._gizmo_text()

    def _gizmo_text(self) -> str:
        p = self.gizmo_position_mm
        return f"gizmo: ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm"

    # ---- drawing ---------------------------------------------------------------------

    def _draw_robot(self, theta: FloatArray) -> None:
        th = np.asarray(theta, dtype=np.float64)
        if self._last_theta is not None and np.array_equal(th, self._last_theta):
            return
        try:
            p = forward_kinematics(th, self._geom)
        except ValueError:  # unreachable/singular/non-finite encoders: keep the last pose
            return
        self._last_theta = th.copy()
        B, E, P = arm_joint_positions(th, p, self._geom)
        for i in range(3):
            self._upper[i].points = _m(np.stack([B[i], E[i]])[None])
            self._lower[i].points = _m(
                parallelogram_segments(E[i], P[i], self._tangents[i], self._rod_gap_mm)
            )
        self._platform.position = _pos(p)

    def _draw_markers(self, snap: Snapshot) -> None:
        target = snap.target_mm
        if target is not None and np.all(np.isfinite(target)):
            self._target.position = _pos(target)
            self._target.visible = True
        else:
            self._target.visible = False
        meeting = None if snap.plan is None else snap.plan.meeting_mm
        if meeting is not None and np.all(np.isfinite(meeting)):
            self._plan.position = _pos(meeting)
            self._plan.visible = True
        else:
            self._plan.visible = False
        p = np.asarray(snap.p_mm, dtype=np.float64)
        if not np.all(np.isfinite(p)):
            self._end_effector.visible = False
            return
        self._end_effector.position = _pos(p)
        self._end_effector.visible = True
        if self._trail:
            step = float(np.linalg.norm(p - self._trail[-1]))
            if step > _TRAIL_JUMP_MM:
                self._trail.clear()
            elif step < _TRAIL_MIN_STEP_MM:
                return
        self._trail.append(p.copy())
        if len(self._trail) >= 2:
            pts = np.asarray(self._trail)
            self._trail_handle.points = _m(np.stack([pts[:-1], pts[1:]], axis=1))
            self._trail_handle.visible = True
        else:
            self._trail_handle.visible = False

    def _record_errors(self, snap: Snapshot) -> None:
        norms = tuple(
            math.nan if v.e is None else float(np.hypot(v.e[0], v.e[1])) for v in snap.cameras
        )
        if self._errors and snap.t < self._errors[-1][0]:
            self._errors.clear()  # the runtime restarted its clock
        self._errors.append((snap.t, norms))
        while self._errors and self._errors[0][0] < snap.t - _PLOT_WINDOW_S:
            self._errors.popleft()

    def _draw_plot(self, snap: Snapshot) -> None:
        n = len(snap.cameras)
        if n == 0:
            return
        plot = self._ensure_plot(n)
        rows = [(t, e) for t, e in self._errors if len(e) == n]
        t = np.array([r[0] for r in rows]) - snap.t
        # A missing e (marker lost) is NaN: viser sends Float64Arrays, which cannot hold
        # uPlot's null. NaN would poison uPlot's auto-ranging, so the y range is fixed
        # here and only changes (rebuilding the chart) when it needs a new 1-2-5 step.
        e = np.array([r[1] for r in rows], dtype=np.float64).reshape(len(rows), n)
        finite = e[np.isfinite(e)]
        ymax = _nice_ceiling(1.1 * float(finite.max())) if finite.size else 1.0
        if ymax != self._plot_ymax:
            self._plot_ymax = ymax
            plot.scales = self._plot_scales(ymax)
        plot.data = (t, *(e[:, k] for k in range(n)))

    @staticmethod
    def _plot_scales(ymax: float) -> dict[str, viser.uplot.Scale]:
        return {
            "x": {"time": False, "range": (-_PLOT_WINDOW_S, 0.0)},
            "y": {"auto": False, "range": (0.0, ymax)},
        }

    def _draw_progress(self, snap: Snapshot) -> None:
        pre = snap.preplan
        # (mypy sees viser's value property as read-only through the handle's MRO)
        self._progress.value = round(100.0 * pre.progress, 1)  # type: ignore[misc]
        self._progress.animated = pre.running
        text = (
            f"pre-plan: {pre.index}/{pre.total}"
            + (f", {pre.skipped} skipped" if pre.skipped else "")
            + (" (running)" if pre.running else "")
        )
        if text != self._progress_md.content:
            self._progress_md.content = text

    def _draw_state(self, snap: Snapshot) -> None:
        lines = [f"**{snap.state}** — {snap.message}" if snap.message else f"**{snap.state}**"]
        if snap.fault:
            lines.append(f"fault: {snap.fault}")
        if snap.stopped:
            lines.append("stop latched (reset to clear)")
        p = snap.p_mm
        lines.append(f"p = ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm")
        errs = [
            f"{name} {v:.2f} mm"
            for name, v in (("true", snap.err_true_mm), ("vms", snap.err_vms_mm))
            if v is not None
        ]
        if errs:
            lines.append("3D error: " + ", ".join(errs))
        if snap.trial is not None:
            tr = snap.trial
            lines.append(f"trial {tr.id} ({tr.protocol}): {tr.elapsed_s:.0f}/{tr.duration_s:.0f} s")
        lines.append(f"cycle {snap.cycle_ms:.1f} ms")
        text = "  \n".join(lines)
        if text != self._state_md.content:
            self._state_md.content = text
