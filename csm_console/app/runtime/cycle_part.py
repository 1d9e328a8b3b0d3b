"""The runtime's cycle part: what each cycle publishes.

After every cycle it decides the state the operator sees and says why (fitting,
stopping, a fault, a hidden marker, a stale camera, a limited command), measures the
target and the vision system's error through the view parameters, records the
running trial's cycle, and publishes an immutable :class:`Snapshot` on the loop host.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np

from csm_console.app.rigs import WakeClock
from csm_console.app.snapshot import CameraView, Snapshot
from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.cycle import CyclePlan, CycleResult
from csm_console.controller.control.rig import Observation
from csm_console.controller.math.camera_space import project_views, triangulate
from csm_console.controller.study.trials import vms_error
from csm_console.controller.vision.detector import FrameDetections

if TYPE_CHECKING:  # the part is composed by the runtime, which it does not import
    from csm_console.app.runtime.core import Runtime

__all__ = ["HISTORY", "CyclePart", "measure", "plan_pixels"]

HISTORY = 5000  # cycles kept for diagnostics


class CyclePart:
    """The snapshot of each cycle, and the recent cycles' times for diagnostics:
    :attr:`cycle_ms`, the controller's compute time, and :attr:`loop_ms`, the loop
    thread's whole busy time per cycle (render, detect, control, publish)."""

    def __init__(self, rt: Runtime) -> None:
        self._rt = rt
        self.cycle_ms: list[float] = []
        self.loop_ms: list[float] = []

    def state(self, result: CycleResult) -> tuple[str, str]:
        """The state the operator sees after ``result``, and its message."""
        rt = self._rt
        motion, supervisor = rt.motion, rt.motion.supervisor
        if rt.preplan.fitter.pending and not motion.fault:
            return "preplan", "pre-plan moves done: fitting the view parameters and the loop"
        if motion.ramping:
            if motion.stopped and motion.stop_reason is not None:
                return "stopping", f"{motion.stop_reason.describe()}: decelerating to rest"
            return "stopping", "decelerating to rest"
        if motion.fault:
            return "fault", f"{motion.fault} — press Reset when it is safe"
        if motion.stopped:
            why = motion.stop_reason.describe() if motion.stop_reason else "stopped"
            return "stopped", f"{why} — press Reset to enable"
        run = rt.trials.running
        if run is not None and run.mover is not None:
            return "homing", f"trial {run.id}: moving to the start pose"
        if (jogging := rt.jog.describe()) is not None:
            limited = f" (limited: {', '.join(supervisor.limited)})" if supervisor.limited else ""
            return "jogging", f"{jogging}{limited}"
        if rt.jog.homing():
            return "homing", "homing the joints to their endstops"
        state, message = str(result.state), result.message
        active = motion.tracking or run is not None
        if supervisor.stale:
            down = ", ".join(
                f"camera {c} (no fresh frame for {result.t - supervisor.fresh_at[c]:.2f} s)"
                for c in supervisor.stale
            )
            message = f"{down}; {message}"
        mode = rt.targets.target.mode
        hidden = [
            c
            for c, d in enumerate(result.detections)
            if (mode == "marker" and d.ring.uv is None) or d.disc.uv is None
        ]
        cams = " and ".join(str(c) for c in hidden)
        if active and state in ("approaching", "holding", "tracking") and hidden:
            state = "lost"
            message = f"a marker is hidden in camera {cams}: coasting on the prediction"
        elif active and state == "lost":
            where = f" (hidden in camera {cams})" if hidden else ""
            message = f"{message}{where}: decelerating to rest until it is seen again"
        if supervisor.limited and active:
            message = f"{message} (limited: {', '.join(supervisor.limited)})"
        if rt.preplan.running and isinstance(rt.clock, WakeClock):
            if (rate := rt.clock.rate) > 1.0:
                message = f"{message} — at {rate:g}× real time: the simulated rig"
        return state, message

    def on_cycle(self, obs: Observation, result: CycleResult) -> None:
        """After each cycle (``run_loop``'s ``on_cycle``, on the loop thread)."""
        rt = self._rt
        captured_at = rt.clock.woke_wall  # the frames were captured right after waking
        runner = rt.preplan.runner
        if runner is not None and runner.done:
            rt.preplan.finished()
        mode = rt.targets.target.mode
        s = result.s
        if (
            s is None
            and result.detections
            and all(d.disc.uv is not None for d in result.detections)
        ):
            s = np.concatenate([d.disc.uv for d in result.detections if d.disc.uv is not None])
        s_star = result.s_star if mode != "none" else None
        e = None
        if s_star is not None and s is not None:
            e = result.e if result.e is not None else s_star - s
        err_true = self.true_error(obs.t + 0.5 * rt.setup.exposure_s)
        target_mm, err_vms = measure(result.Ps, s, s_star)
        if mode == "marker":  # both markers triangulated, as the bench does
            err_vms = vms_error(result)
        state, message = self.state(result)
        run = rt.trials.running  # the cycle that ends a trial still belongs to it
        rt.trials.record(result, state, s, e, err_true, err_vms, captured_at)
        n = rt.n_cameras
        dets: tuple[FrameDetections | None, ...] = result.detections or (None,) * n
        # a plan shapes the command only while the robot servos (not when the console
        # stops it: a drive fault, STOP, or its latch)
        plan = result.plan if state not in ("fault", "stopping", "stopped") else None
        plan_uv = plan_pixels(plan, result.Ps)
        stale = rt.motion.supervisor.stale
        cameras = tuple(
            CameraView(
                frame=obs.frames[c],
                frame_t=obs.frame_times[c],
                detections=dets[c],
                s=_split(s, c),
                s_star=_split(s_star, c),
                e=_split(e, c),
                fresh=c not in stale,
                plan_uv=_split(plan_uv, c),
            )
            for c in range(n)
        )
        motion, supervisor = rt.motion, rt.motion.supervisor
        snap = Snapshot(
            seq=rt.next_seq(),
            t=obs.t,
            captured_at=captured_at,
            state=state,
            message=message,
            theta=result.theta,
            q_dot=result.q_dot,
            p_mm=rt.p_nom,
            cameras=cameras,
            target_mm=target_mm,
            err_true_mm=err_true,
            err_vms_mm=None if math.isnan(err_vms) else err_vms,
            cycle_ms=1e3 * result.compute_s,
            preplan=rt.preplan.progress(),
            trial=None if run is None else run.progress(),
            stopped=motion.stopped,
            fault=motion.fault,
            stop_reason=motion.stop_reason,
            plan=plan,
            dq_rad_s=supervisor.step_rad_s,
            dq_clip_rad_s=supervisor.step_limit_rad_s,
            accel_limited=supervisor.accel_limited,
        )
        self.cycle_ms.append(snap.cycle_ms)
        self.loop_ms.append(1e3 * (time.perf_counter() - rt.clock.woke_at))
        del self.cycle_ms[:-HISTORY], self.loop_ms[:-HISTORY]
        rt.publish(snap)

    def true_error(self, t: float) -> float | None:
        """Ground truth (simulator only): the end-effector's distance from the ring, or
        from the 3D point asked for, mm, at rig time ``t``, s. None for clicked targets:
        the point the operator meant is known only through the cameras' model."""
        rt = self._rt
        target, world = rt.targets.target, rt.world
        if world is None or rt.preplan.running or target.mode == "none":
            return None
        if target.mode == "pixels":
            if target.source != "point" or target.point_mm is None:
                return None
            ee = world.truth_at(t).end_effector
            return float(np.linalg.norm(ee - target.point_mm))
        if not world.target_visible:
            return None
        return world.truth_at(t).error_mm


def plan_pixels(plan: CyclePlan | None, Ps: tuple[FloatArray, ...] | None) -> FloatArray | None:
    """The intercept plan's meeting point in every camera (its projection through the
    view parameters ``Ps``, [u¹ v¹ u² v² …] px, as s), or None without a plan."""
    if plan is None or Ps is None:
        return None
    try:
        return project_views(Ps, plan.meeting_mm)
    except ValueError:  # on a camera's principal plane: nowhere to draw it
        return None


def measure(
    Ps: tuple[FloatArray, ...] | None, s: FloatArray | None, s_star: FloatArray | None
) -> tuple[FloatArray | None, float]:
    """The target and the vision measuring system's 3D error (docs/math.md §6), both from
    one triangulation through the view parameters: (target, mm, or None; error, mm, NaN
    when either point is unknown)."""
    if Ps is None or s_star is None:
        return None, math.nan
    uv = s_star.reshape(-1, 1, 2)
    if s is not None:
        uv = np.concatenate([uv, s.reshape(-1, 1, 2)], axis=1)
    try:
        pts = triangulate(Ps, uv)
    except ValueError:
        return None, math.nan
    err = float(np.linalg.norm(pts[1] - pts[0])) if s is not None else math.nan
    return pts[0], err


def _split(x: FloatArray | None, c: int) -> FloatArray | None:
    """Camera ``c``'s two coordinates of a stacked [u¹ v¹ u² v² …] vector."""
    return None if x is None else x[2 * c : 2 * c + 2]
