"""The 3D view's parts (:class:`csm_console.app.scene.SceneView` composes them): the
robot's scene and the GUI panel, each drawing its share of a snapshot, and the
conversion from the console's millimetres to the scene's metres.

Both parts only draw; they are called under the view's lock, inside its atomic update.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import viser
import viser.uplot
from numpy.typing import ArrayLike, NDArray

from csm_console.app.snapshot import Snapshot
from csm_console.controller.arrays import FloatArray
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    arm_joint_positions,
    forward_kinematics,
    parallelogram_segments,
)

__all__ = ["CAMERA_COLORS", "M_PER_MM", "RobotScene", "ScenePanel", "to_m", "to_scene"]


M_PER_MM = 1e-3
CAMERA_COLORS = ((214, 39, 40), (31, 119, 180), (44, 160, 44), (148, 103, 189))
_PLOT_WINDOW_S = 10.0
_TRAIL_LENGTH = 200
_TRAIL_MIN_STEP_MM = 0.5  # positions closer than this to the last one are not appended
_TRAIL_JUMP_MM = 50.0  # a step longer than this (one draw, ≤ 20 Hz) clears the trail
_ARM_COLORS = ((220, 60, 60), (60, 170, 60), (60, 90, 220))


def to_m(x_mm: ArrayLike) -> NDArray[np.float32]:
    """mm → scene metres, float32 (what viser sends)."""
    return (np.asarray(x_mm, dtype=np.float64) * M_PER_MM).astype(np.float32)


def to_scene(x_mm: ArrayLike) -> tuple[float, float, float]:
    """A position (or a size) in mm → scene metres, as the plain tuple viser takes."""
    x = np.asarray(x_mm, dtype=np.float64).reshape(3) * M_PER_MM
    return float(x[0]), float(x[1]), float(x[2])


def _nice_ceiling(x: float) -> float:
    """The smallest of 1, 2, 5 × 10^k that is ≥ x (and ≥ 1)."""
    if x <= 1.0:
        return 1.0
    decade = 10.0 ** math.floor(math.log10(x))
    return next(m * decade for m in (1.0, 2.0, 5.0, 10.0) if m * decade >= x)


def _hex(rgb: tuple[int, int, int]) -> str:
    """(r, g, b) 0–255 → "#rrggbb" (uPlot wants CSS colours, viser's scene RGB tuples)."""
    return "#{:02x}{:02x}{:02x}".format(*rgb)


class RobotScene:
    """The scene's fixed parts (floor grid, workspace box, the robot's base) and what a
    snapshot moves: the robot posed from its encoders through the nominal geometry, the
    target, the intercept plan's meeting point and the end effector with its trail."""

    def __init__(self, scene: viser.SceneApi, geom: DeltaGeometry) -> None:
        self._geom = geom
        alpha = np.asarray(geom.alpha)
        self._tangents = np.stack([-np.sin(alpha), np.cos(alpha), np.zeros(3)], axis=-1)
        self._rod_gap_mm = 0.6 * geom.r
        self._last_theta: FloatArray | None = None
        self.trail: deque[FloatArray] = deque(maxlen=_TRAIL_LENGTH)
        B, _, _ = arm_joint_positions(np.zeros(3), np.zeros(3), geom)
        lo, hi = geom.workspace_bounds()
        center = 0.5 * (lo + hi)
        scene.add_grid(
            "/floor",
            width=1.5,
            height=1.5,
            cell_size=0.05,
            section_size=0.25,
            position=to_scene([center[0], center[1], lo[2] - 50.0]),
        )
        scene.add_box(
            "/workspace",
            color=(150, 150, 150),
            dimensions=to_scene(geom.workspace_size),
            wireframe=True,
            position=to_scene(center),
        )
        tri = np.array([[0, 1, 2]], dtype=np.uint32)
        scene.add_mesh_simple(
            "/robot/base", to_m(B), tri, color=(120, 120, 130), side="double", opacity=0.8
        )
        # The platform only translates: a fixed triangle moved by its position.
        self._platform = scene.add_mesh_simple(
            "/robot/platform",
            to_m(B * (geom.r / geom.R)),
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
        self.target = scene.add_icosphere(
            "/target", radius=0.009, color=(230, 30, 30), visible=False
        )
        self._end_effector = scene.add_icosphere(
            "/end_effector", radius=0.007, color=(30, 200, 30), visible=False
        )
        # where the intercept plan means to meet the target (the cameras' violet diamond)
        self.plan = scene.add_icosphere(
            "/intercept_plan", radius=0.005, color=(192, 132, 252), visible=False
        )
        self.trail_handle = scene.add_line_segments(
            "/trail",
            np.zeros((1, 2, 3), np.float32),
            (40, 160, 40),
            thickness=2.0,
            thickness_units="screen",
            visible=False,
        )

    def draw_robot(self, theta: FloatArray) -> None:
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
            self._upper[i].points = to_m(np.stack([B[i], E[i]])[None])
            self._lower[i].points = to_m(
                parallelogram_segments(E[i], P[i], self._tangents[i], self._rod_gap_mm)
            )
        self._platform.position = to_scene(p)

    def draw_markers(self, snap: Snapshot) -> None:
        target = snap.target_mm
        if target is not None and np.all(np.isfinite(target)):
            self.target.position = to_scene(target)
            self.target.visible = True
        else:
            self.target.visible = False
        meeting = None if snap.plan is None else snap.plan.meeting_mm
        if meeting is not None and np.all(np.isfinite(meeting)):
            self.plan.position = to_scene(meeting)
            self.plan.visible = True
        else:
            self.plan.visible = False
        p = np.asarray(snap.p_mm, dtype=np.float64)
        if not np.all(np.isfinite(p)):
            self._end_effector.visible = False
            return
        self._end_effector.position = to_scene(p)
        self._end_effector.visible = True
        if self.trail:
            step = float(np.linalg.norm(p - self.trail[-1]))
            if step > _TRAIL_JUMP_MM:
                self.trail.clear()
            elif step < _TRAIL_MIN_STEP_MM:
                return
        self.trail.append(p.copy())
        if len(self.trail) >= 2:
            pts = np.asarray(self.trail)
            self.trail_handle.points = to_m(np.stack([pts[:-1], pts[1:]], axis=1))
            self.trail_handle.visible = True
        else:
            self.trail_handle.visible = False


class ScenePanel:
    """The GUI panel, top to bottom: the state, the pre-plan's progress, the target
    gizmo's folder (its position, the "Propose gizmo as target" button and the answer
    to it) and the image errors' plot over the last ``_PLOT_WINDOW_S``."""

    def __init__(self, server: viser.ViserServer, *, gizmo_text: str, can_send: bool) -> None:
        self._server = server
        self._errors: deque[tuple[float, tuple[float, ...]]] = deque()
        self._plot: viser.GuiUplotHandle | None = None
        self._plot_cameras = 0
        self._plot_ymax = 1.0
        gui = server.gui
        self._state_md = gui.add_markdown("**state** —")
        self._progress = gui.add_progress_bar(0.0)
        self._progress_md = gui.add_markdown("pre-plan: —")
        with gui.add_folder("Target gizmo"):
            self.gizmo_md = gui.add_markdown(gizmo_text)
            self.send_button = gui.add_button("Propose gizmo as target", disabled=not can_send)
            self.target_md = gui.add_markdown("")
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
                    "stroke": _hex(CAMERA_COLORS[k % len(CAMERA_COLORS)]),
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

    def record_errors(self, snap: Snapshot) -> None:
        norms = tuple(
            math.nan if v.e is None else float(np.hypot(v.e[0], v.e[1])) for v in snap.cameras
        )
        if self._errors and snap.t < self._errors[-1][0]:
            self._errors.clear()  # the runtime restarted its clock
        self._errors.append((snap.t, norms))
        while self._errors and self._errors[0][0] < snap.t - _PLOT_WINDOW_S:
            self._errors.popleft()

    def draw_plot(self, snap: Snapshot) -> None:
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

    def draw_progress(self, snap: Snapshot) -> None:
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

    def draw_state(self, snap: Snapshot) -> None:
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
