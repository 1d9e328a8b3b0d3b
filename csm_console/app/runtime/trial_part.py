"""The runtime's trial part: a console trial from its request to its stored score, and
the storage it needs.

A trial of a protocol (csm_console.controller.study.trials, the bench's trial model)
starts with a planned joint move to the start pose, then runs the protocol's scene and a
fresh controller of the console's choice; each of its cycles is stored as it runs, and
the trial model's rules end and score it. A trial that can no longer be stored whole
(a failed write, a full disk) ends at once, failed, with why.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from csm_console.app.rigs import STAND_MM
from csm_console.app.runtime.host import ConflictError
from csm_console.app.runtime.trials import (
    TrialEnd,
    TrialLife,
    TrialRun,
    control_spec,
    derives_gains,
    trial_metrics,
)
from csm_console.app.schemas import StorageInfo, TrialRequest
from csm_console.app.store import SampleRow, StoreUnavailableError
from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.controllers import CSMController
from csm_console.controller.control.cycle import CycleResult
from csm_console.controller.control.joint_move import JointMove, JointMoveConfig
from csm_console.controller.math.kinematics import as_point, inverse_kinematics
from csm_console.controller.math.validation import InputError
from csm_console.controller.sim.rig import RigConfig
from csm_console.controller.sim.scenes import Scene, StaticScene
from csm_console.controller.study.experiments import static_targets
from csm_console.controller.study.trials import TrialMonitor, scene_for

if TYPE_CHECKING:  # the part is composed by the runtime, which it does not import
    from csm_console.app.runtime.core import Runtime

__all__ = ["TrialPart"]

log = logging.getLogger(__name__)


class TrialPart:
    """The trial life cycle (:attr:`life`: the running trial and how the last one ended)
    and the trial store and disk it is kept on."""

    def __init__(self, rt: Runtime) -> None:
        self._rt = rt
        self.life = TrialLife()

    @property
    def running(self) -> TrialRun | None:
        return self.life.running

    # storage
    def storage_refusal(self) -> str | None:
        """Why a trial could not be stored now (the disk's free space below the refusal
        threshold, or the trial store's last write failed), or None; from the last
        measurements, without touching the disk (any thread)."""
        rt = self._rt
        why = rt.disk.refusal()
        if why is None and (error := rt.store.health().error) is not None:
            why = f"the trial store's last write failed ({error})"
        return why

    def check_storage(self) -> None:
        """Before a trial is accepted (on a request's thread: this waits on the disk):
        the free space measured now, and a write committed by the trial store.

        Raises:
            ConflictError: a trial could not be stored; why.
        """
        rt = self._rt
        rt.disk.sample()
        why = rt.disk.refusal()
        if why is None:
            try:
                rt.store.check()
            except StoreUnavailableError as exc:
                why = str(exc)
        if why is not None:
            raise ConflictError(f"cannot start a trial: {why}")

    def _storage_failure(self, run: TrialRun) -> str | None:
        """Why the running trial can no longer be stored whole (its data could not be
        written, or the disk fell below the refusal threshold), or None."""
        rt = self._rt
        lost = rt.store.failure(run.id)
        if lost is not None:
            return f"storage: trial {run.id}'s data could not be written ({lost})"
        why = rt.disk.refusal()
        return None if why is None else f"storage: {why}"

    def end_if_unstorable(self) -> None:
        """A trial that can no longer be stored whole ends now, failed, with why (its
        row, ``last_trial``, the page's banner); the robot comes to rest."""
        run = self.running
        if run is None or (why := self._storage_failure(run)) is None:
            return
        log.error("trial %d ended: %s", run.id, why)
        self.finish("failed", why)
        self._rt.motion.end_motion()

    def storage_status(self) -> StorageInfo:
        rt = self._rt
        health = rt.store.health()
        return StorageInfo.model_validate(
            {
                **rt.disk.status(),
                "store_ok": health.ok,
                "store_error": health.error,
                "store_last_error": health.last_error,
                "store_last_error_at": health.last_error_at,
                "store_failed_writes": health.failed_writes,
            }
        )

    # the life cycle
    def start(self, params: TrialRequest) -> int:
        """Start a trial of a protocol (csm_console.controller.study.trials): first a
        planned joint move to the start pose (the rig's home, where the bench's trials
        start), then the protocol's scene and controller, ended and scored by the trial
        model's rules. A "current" trial runs on the current target from where the robot
        is. Returns the trial's id."""
        rt = self._rt
        rt.require_idle("start a trial")
        if (why := self.storage_refusal()) is not None:
            raise ConflictError(f"cannot start a trial: {why}")
        if rt.controller is None or rt.preplan.samples is None:
            raise ConflictError("no pre-plan yet: run or load one first")
        seed = params.seed if params.seed is not None else int(time.time() * 1e3) % 2**31
        scene: Scene | None = None
        mover: JointMove | None = None
        if params.protocol == "current":
            if rt.targets.target.mode == "none":
                raise ConflictError("no target: set one before a 'current' trial")
            spec = control_spec(rt.control, "static", seed)
            duration = params.duration_s or 10.0
        else:
            target = params.target_mm
            if params.protocol == "static" and target is None:
                target = as_point(static_targets(rt.geom, 1, seed)[0])
            if target is not None:
                rt.targets.check_workspace(np.asarray(target), "the static target")
            if params.protocol == "conveyor" and params.speed_mm_s is None:
                raise InputError("a conveyor trial needs speed_mm_s")
            if params.protocol == "freehand" and params.path is None:
                raise InputError("a freehand trial needs a path")
            spec = control_spec(
                rt.control,
                params.protocol,
                seed,
                target=target if params.protocol == "static" else None,
                speed=params.speed_mm_s,
                path=params.path,
            )
            scene, duration = scene_for(spec, params.duration_s)
            mover = JointMove(
                inverse_kinematics(self.start_pose(), rt.geom),
                rt.period_s,
                JointMoveConfig(
                    max_speed=0.5 * rt.setup.safety.max_joint_speed,
                    max_accel=0.5 * rt.setup.safety.max_joint_accel,
                ),
            )
        rt.motion.enable()  # first: if the drives refuse, no trial was begun
        trial_params = params.model_dump(exclude_none=True)
        trial_params["seed"] = seed
        trial_id = rt.store.create_trial(
            params.protocol,
            trial_params,
            self._config(),
            rt.rig_id,
            self._rig_record(),
        )
        monitor = TrialMonitor(params.protocol, duration)
        run = TrialRun(trial_id, params, spec, scene, duration, monitor, mover=mover)
        self.life = replace(self.life, running=run)
        if mover is None:
            self.begin(run, rt.rig.t)
        rt.motion.servo()
        return trial_id

    def _config(self) -> dict[str, Any]:
        """The controller settings a trial is stored with, and the gain that runs: the
        settings' ``gain`` is unused where improved takes its gains from its loop model,
        so ``gain_run`` (k of eq (26), 1/s; the trial's controller is built as the
        console's is, from the same pre-plan) and ``gain_source`` ("loop model" or
        "configured") say what ran; both None for the kinematic controller."""
        rt = self._rt
        ctrl = rt.controller
        csm = isinstance(ctrl, CSMController)
        own = csm and derives_gains(rt.control)
        return {
            **rt.control.model_dump(),
            "gain_run": ctrl.k if isinstance(ctrl, CSMController) else None,
            "gain_source": None if not csm else "loop model" if own else "configured",
        }

    def start_pose(self) -> FloatArray:
        """The protocols' start pose: the rig's home, shape (3,), mm, base frame."""
        rt = self._rt
        if rt.setup.home_mm is not None:
            return np.asarray(rt.setup.home_mm, dtype=np.float64)
        return RigConfig(nominal=rt.geom).home()

    def begin(self, run: TrialRun, t0: float) -> None:
        """The trial proper starts with the cycle at rig time ``t0``, s: the protocol's
        scene, a fresh controller of the console's choice (as the bench builds one per
        trial), servoing."""
        rt = self._rt
        run.mover = None
        run.t0 = t0
        if run.scene is not None:
            rt.set_scene(run.scene, t0)
            rt.controller = rt.build_controller()
            rt.targets.follow_ring()
        rt.targets.apply()
        assert rt.controller is not None
        rt.controller.start()

    def _rig_record(self) -> dict[str, Any]:
        """The rig a trial runs on, as stored with it (the CSV's sidecar)."""
        rt = self._rt
        setup, settings = rt.setup, rt.settings
        return {
            "id": rt.rig_id,
            "kind": setup.kind,
            "profile": settings.profile if setup.kind == "sim" else None,
            "robot_seed": settings.robot_seed if setup.kind == "sim" else None,
            "rig_file": str(settings.rig_file) if settings.rig_file else None,
            "period_s": setup.period_s,
            "exposure_s": setup.exposure_s,
            "camera_ids": list(setup.camera_ids),
            "image_size_px": list(setup.image_size),
            "max_joint_speed_rad_s": setup.safety.max_joint_speed,
            "max_joint_accel_rad_s2": setup.safety.max_joint_accel,
        }

    def cancel(self) -> None:
        if self.running is None:
            raise ConflictError("no trial is running")
        self.finish("cancelled", "cancelled by the operator")
        self._rt.motion.end_motion()

    def finish(self, status: str, message: str = "") -> None:
        """The running trial (if any) ends with ``status`` (complete, cancelled, failed or
        incomplete) and why; its score is stored, and the target goes back on its
        stand."""
        rt = self._rt
        run = self.running
        if run is None:
            return
        # one step from running to ended, as every reader sees it
        self.life = TrialLife(running=None, last=TrialEnd(run.id, status, message))
        t = run.monitor.t
        metrics = trial_metrics(run, rt.setup.safety.max_joint_accel) if t else {}
        rt.store.finish(run.id, status, metrics, t[-1] if t else 0.0, message)
        if run.scene is not None and run.mover is None:  # the target goes back on its stand
            rt.set_scene(StaticScene(position=STAND_MM), rt.rig.t)

    def record(
        self,
        result: CycleResult,
        state: str,
        s: FloatArray | None,
        e: FloatArray | None,
        err_true: float | None,
        err_vms: float,
        captured_at: float,
    ) -> None:
        """One cycle of the running trial, stored and scored (not while it moves to its
        start pose); the trial ends when its monitor says so."""
        rt = self._rt
        run = self.running
        if run is None or run.mover is not None:
            return  # no trial, or still moving to its start pose
        if run.begins_next_cycle:  # the cycle in which the move to the start pose ended
            run.begins_next_cycle = False
            return
        t = result.t - run.t0
        rt.store.append(
            run.id,
            SampleRow(
                k=run.k,
                t=t,
                state=state,
                s=_floats(s),
                s_star=_floats(result.s_star),
                e=_floats(e),
                q=[float(v) for v in result.theta],
                q_dot=[float(v) for v in result.q_dot],
                err_true_mm=err_true,
                err_vms_mm=err_vms,
                captured_at=captured_at,
            ),
        )
        e_max = float(np.max(np.abs(e))) if e is not None else math.nan
        run.monitor.record(t, math.nan if err_true is None else err_true, err_vms, e_max)
        run.record_command(result.q_dot, rt.motion.supervisor.accel_limited)
        run.k += 1
        if run.monitor.done(t + rt.period_s):
            # the motion ends first: no reader sees the trial over while still tracking
            rt.motion.end_motion()
            self.finish("complete")


def _floats(x: FloatArray | None) -> list[float] | None:
    return None if x is None else [float(v) for v in x]
