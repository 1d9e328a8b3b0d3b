"""The console's runtime: the rig, the control cycle and the operator actions.

:class:`Runtime` sits on the loop host (:mod:`csm_console.app.runtime.host`): the loop
(``csm_console.controller.control.loop.run_loop`` under a real clock, or a virtual one with
:meth:`Runtime.run_virtual`) calls :meth:`Runtime.step` once per period; operator actions
are queued into the loop thread and run at the start of the next cycle; after each cycle
an immutable :class:`Snapshot` is published. The pure parts live beside it: the
supervisor, the allowed-action rules, the target checks, the trials on the shared trial
model and the pre-plan store.

Why this module is longer than about 600 lines: every operator action (pre-plan,
targets and clicks, tracking, stops, trials, configuration) must mutate the state the
cycle reads on the loop thread, so the actions and the cycle share one class; what is
pure has been moved out, and the clicks wait for the N-camera rewrite.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal, TypeVar

import numpy as np
from numpy.typing import NDArray

from csm_console.app.rigs import STAND_MM, RigSetup, WakeClock, build_rig
from csm_console.app.runtime.actions import ACTIONS, ActionState, idle_refusal, refusals
from csm_console.app.runtime.fitter import PreplanFitError, PreplanFitter
from csm_console.app.runtime.host import ConflictError, LoopHost
from csm_console.app.runtime.noise import filter_status, noise_status
from csm_console.app.runtime.preplans import PreplanStore
from csm_console.app.runtime.supervisor import Supervisor
from csm_console.app.runtime.targets import TargetStatus, check_in_images, check_workspace
from csm_console.app.runtime.trials import (
    TrialEnd,
    TrialLife,
    TrialRun,
    console_config,
    control_spec,
    trial_metrics,
)
from csm_console.app.schemas import (
    CameraInfo,
    ControlConfig,
    ControlInfo,
    LoopStatus,
    NoiseStatus,
    PreplanStatus,
    RigInfo,
    Status,
    StopReasonInfo,
    StorageInfo,
    TargetFilterStatus,
    TargetInfo,
    TrialInfo,
    TrialRequest,
    ViserInfo,
)
from csm_console.app.settings import Settings
from csm_console.app.snapshot import CameraView, PreplanProgress, Snapshot, StopReason
from csm_console.app.storage import DiskMonitor
from csm_console.app.store import SampleRow, StoreUnavailableError, TrialStore
from csm_console.controller.control.clocks import VirtualClock
from csm_console.controller.control.controllers import (
    CSMController,
)
from csm_console.controller.control.cycle import CyclePlan, CycleResult, LoopState
from csm_console.controller.control.joint_move import JointMove, JointMoveConfig
from csm_console.controller.control.kinematic import KinematicController
from csm_console.controller.control.loop import run_loop
from csm_console.controller.control.preplan import (
    PreplanRunner,
    PreplanSamples,
    preplan_grid,
    serpentine,
)
from csm_console.controller.control.rig import CameraHealth, Observation
from csm_console.controller.math.camera_space import (
    epipolar_line,
    fundamental_matrix,
    project,
    project_views,
    triangulate,
)
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    as_point,
    forward_kinematics,
    inverse_kinematics,
)
from csm_console.controller.math.validation import InputError
from csm_console.controller.sim.rig import RigConfig
from csm_console.controller.sim.scenes import Scene, StaticScene
from csm_console.controller.study.experiments import static_targets
from csm_console.controller.study.trials import (
    TrialMonitor,
    make_controller,
    scene_for,
    vms_error,
)
from csm_console.controller.vision.detector import DetectorConfig, FrameDetections, MarkerDetector

__all__ = [
    "ConflictError",
    "Runtime",
    "TargetStatus",
    "preplan_rate",
]

log = logging.getLogger(__name__)


def preplan_rate(kind: str, speedup_sim: float) -> float:
    """How many times faster than real time a pre-plan runs: ``speedup_sim`` on the
    simulated rig (its world's time is the loop's), 1 on an emulator or hardware."""
    return speedup_sim if kind == "sim" else 1.0


FloatArray = NDArray[np.float64]
T = TypeVar("T")

HISTORY = 5000  # cycles kept for diagnostics


class _DetectOnly:
    """The loop's controller before a pre-plan exists: detect the markers, never move."""

    def __init__(self, n_cameras: int, detector: DetectorConfig) -> None:
        self.detectors = [MarkerDetector(detector) for _ in range(n_cameras)]
        self._hints: list[tuple[FloatArray | None, FloatArray | None]] = [(None, None)] * n_cameras

    def step(self, obs: Observation) -> CycleResult:
        t_start, cpu_start = time.perf_counter(), time.thread_time()
        dets = tuple(
            det.detect(frame, disc, ring)
            for det, frame, (disc, ring) in zip(
                self.detectors, obs.frames, self._hints, strict=True
            )
        )
        self._hints = [(d.disc.uv, d.ring.uv) for d in dets]
        return CycleResult(
            t=obs.t,
            state=LoopState.IDLE,
            q_dot=np.zeros(3),
            theta=np.asarray(obs.encoders, dtype=np.float64),
            detections=dets,
            compute_s=time.perf_counter() - t_start,
            cpu_s=time.thread_time() - cpu_start,
            message="no pre-plan yet: run one (or load a saved one) before tracking",
        )


class _VirtualWakeClock(VirtualClock):
    """A virtual clock that also stamps the loop's wake-ups (as ``WakeClock`` does)."""

    def __init__(self, t0: float) -> None:
        super().__init__(t0)
        self.woke_at = time.perf_counter()
        self.woke_wall = time.time()

    def sleep_until(self, t: float) -> None:
        super().sleep_until(t)
        self.woke_at = time.perf_counter()
        self.woke_wall = time.time()


def _split(x: FloatArray | None, c: int) -> FloatArray | None:
    return None if x is None else x[2 * c : 2 * c + 2]


def _floats(x: FloatArray | None) -> list[float] | None:
    return None if x is None else [float(v) for v in x]


class Runtime(LoopHost):
    """The rig, the controller and the loop thread of one console process.

    Args:
        settings: console settings (rig profile, data folder, controller defaults).
    """

    def __init__(self, settings: Settings, setup: RigSetup | None = None) -> None:
        self.settings = settings
        self.setup = setup or build_rig(settings)
        self.rig = self.setup.rig
        self.world = self.setup.world
        self.geom: DeltaGeometry = self.setup.geom
        self.period_s = self.setup.period_s
        self.rig_id = self.setup.rig_id
        self.camera_ids = self.setup.camera_ids
        self.n_cameras = len(self.camera_ids)
        self.data_dir = Path(settings.data_dir)
        self.preplan_dir = self.data_dir / "preplans"
        self.preplans = PreplanStore(self.preplan_dir, self.rig_id, self.camera_ids)
        self.store = TrialStore(self.data_dir / "trials.sqlite3")
        # the data directory's free space and growth (a trial needs room: see check_storage)
        self.disk = DiskMonitor(
            self.data_dir,
            settings.storage_warn_free_mb,
            settings.storage_refuse_free_mb,
            settings.recordings_max_mb,
        )

        rig_control = self.setup.control  # the rig file's choice wins over the settings'
        self.control = ControlConfig(
            controller=rig_control.controller or settings.controller,
            gain=rig_control.gain or settings.gain,
            kalman=settings.kalman if rig_control.kalman is None else rig_control.kalman,
        )
        self.samples: PreplanSamples | None = None
        self.preplan_name: str | None = None
        self.controller: CSMController | KinematicController | None = None
        self._detect_only = _DetectOnly(self.n_cameras, self.setup.detector)
        self._preplan: PreplanRunner | None = None
        self._fitter = PreplanFitter()  # a finished pre-plan's fit, in a worker process
        self.target = TargetStatus()
        self.proposed_mm: FloatArray | None = None  # from the 3D view, not applied
        self.tracking = False
        # the stop latch, the stop ramp, the stale-frame rule and faults
        self.supervisor = Supervisor(
            self.n_cameras,
            self.period_s,
            self.geom,
            self.setup.safety,
            settings.stop_decel_rad_s2,
        )
        self._p_nom = np.full(3, np.nan)  # nominal FK of this cycle's encoders, mm
        self._trials = TrialLife()

        LoopHost.__init__(self)
        self._clock: WakeClock | _VirtualWakeClock = self.setup.clock
        # recent cycles, for diagnostics: controller compute time, and the loop thread's
        # whole busy time per cycle (render, detect, control, publish)
        self.cycle_ms: list[float] = []
        self.loop_ms: list[float] = []
        if settings.autoload_preplan:
            self._autoload()

    @property
    def _trial(self) -> TrialRun | None:
        return self._trials.running

    # the supervisor's state, as the runtime's actions and readers name it
    @property
    def stopped(self) -> bool:
        return self.supervisor.stopped

    @property
    def stop_reason(self) -> StopReason | None:
        return self.supervisor.stop_reason

    @property
    def fault(self) -> str | None:
        return self.supervisor.fault

    @fault.setter
    def fault(self, message: str | None) -> None:
        self.supervisor.fault = message

    @property
    def _ramp(self) -> bool:
        return self.supervisor.ramping

    @_ramp.setter
    def _ramp(self, on: bool) -> None:
        self.supervisor.ramping = on

    def _show_target(self, visible: bool) -> None:
        if self.world is not None:
            self.world.target_visible = visible

    def _set_scene(self, scene: Scene, t0: float) -> None:
        if self.world is not None:
            self.world.set_scene(scene, t0)

    # --- lifecycle --------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("the runtime is already running")
        self._thread = threading.Thread(target=self._run, name="control-loop", daemon=True)
        self._thread.start()
        self.disk.start()

    def close(self) -> None:
        """Stop the loop (the robot is commanded to rest) and flush the trial records."""
        self._closing.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._trial is not None:
            self._finish_trial("incomplete", "the console was shut down during the trial")
        self._fitter.close()
        self.store.close()
        self.disk.close()
        self.setup.close()

    def _run(self) -> None:
        try:
            run_loop(
                self.rig,
                self,
                self._clock,
                self.period_s,
                self.setup.exposure_s,
                should_stop=lambda t, last: self._closing.is_set(),
                on_cycle=self._on_cycle,
            )
        except Exception:  # the loop must not die silently: stop the robot, say why
            log.exception("control loop crashed")
            self.fault = "the control loop crashed; restart the console (see its log)"
            self.rig.command(np.zeros(3), self.rig.t)
        finally:
            self.rig.command(np.zeros(3), self.rig.t)
            self._fail_pending_commands()

    def run_virtual(self, until: Callable[[], bool], max_s: float = 600.0) -> int:
        """Run the loop on the calling thread under a virtual clock (time jumps: as fast
        as the CPU allows), from the rig's time until ``until()`` holds after a cycle or
        ``max_s`` s of rig time passed; the bench's driver of time, for tests and
        scripts. Only on a simulated rig, and not while the loop thread runs; actions are
        called directly (this thread is then the one writer). Returns the cycles run."""
        if self._thread is not None:
            raise RuntimeError("the loop thread runs: run_virtual drives the loop itself")
        if self.world is None or self.setup.kind != "sim":
            raise RuntimeError("a virtual clock needs the simulated rig")
        clock = _VirtualWakeClock(self.rig.t)
        t_end = self.rig.t + max_s
        real, self._clock = self._clock, clock
        try:
            return run_loop(
                self.rig,
                self,
                clock,
                self.period_s,
                self.setup.exposure_s,
                should_stop=lambda t, last: t >= t_end or (last is not None and until()),
                on_cycle=self._on_cycle,
            )
        finally:
            self._clock = real

    # --- operator actions: queued, run on the loop thread --------------------------------------
    def _halt_on_bug(self, exc: Exception) -> None:
        """An operator action raised something other than a refusal: whatever it left
        half done must not move the robot. Latch a fault; the cycle that follows ends
        any motion, trial or pre-plan the way every fault does (ramp to rest, then the
        drives are disabled). Reset clears it."""
        self.fault = f"internal error ({type(exc).__name__}: {exc}); see the console's log"

    def _enable(self) -> None:
        try:
            self.setup.enable()
        except (ConnectionError, TimeoutError, RuntimeError) as exc:
            raise ConflictError(f"the robot's drives did not enable: {exc}") from None

    def _disable(self) -> None:
        try:
            self.setup.disable()
        except (ConnectionError, TimeoutError, RuntimeError) as exc:
            log.warning("disabling the drives after a stop failed: %s", exc)

    def _action_state(self) -> ActionState:
        """What the rules of csm_console.app.runtime.actions read (on any thread: a consistent
        enough read of single attributes; the loop thread re-checks every action)."""
        return ActionState(
            fault=self.fault,
            stopped=self.stopped,
            ramping=self._ramp,
            preplan_running=self._preplan is not None,
            trial_id=None if self._trial is None else self._trial.id,
            tracking=self.tracking,
            modelled=self.controller is not None,
            has_target=self.target.mode != "none",
            saved_preplans=len(self.saved_preplans()),
            storage_refusal=self._storage_refusal(),
        )

    def _require_idle(self, action: str) -> None:
        why = idle_refusal(self._action_state(), action)
        if why is not None:
            raise ConflictError(why)

    def start_preplan(self, spacing_xy_mm: float | None, spacing_z_mm: float | None) -> int:
        """Start the pre-plan grid. Returns the number of poses."""
        self._require_idle("start the pre-plan")
        grid = preplan_grid(
            self.geom,
            spacing_xy_mm or self.settings.preplan_spacing_xy_mm,
            spacing_z_mm or self.settings.preplan_spacing_z_mm,
        )
        if len(grid) < 8:
            raise InputError(f"that spacing gives {len(grid)} poses; the fit needs at least 8")
        self._enable()
        self._preplan = PreplanRunner(
            self.geom,
            serpentine(grid),
            MarkerDetector(self.setup.detector),
            n_cameras=self.n_cameras,
            period_s=self.period_s,
            max_joint_speed=self.setup.safety.max_joint_speed,
        )
        # the target stays on its stand, still and in view (the world is idle): the
        # pre-plan's held frames identify its noise (csm_console.controller.math.noise)
        self._pace(preplan_rate(self.setup.kind, self.settings.preplan_speedup_sim))
        return len(grid)

    def _pace(self, rate: float) -> None:
        """The loop's real clock at ``rate`` times real time (a virtual one is as fast
        as it can be already)."""
        if isinstance(self._clock, WakeClock) and self._clock.rate != rate:
            self._clock.pace(rate)

    def cancel_preplan(self) -> None:
        if self._preplan is None:
            raise ConflictError("no pre-plan is running")
        self._end_preplan()

    def _preplan_progress(self) -> PreplanProgress:
        """The pre-plan's progress now. The loop thread replaces ``_preplan`` whole and
        ends a pre-plan before it sets the fault of a failed fit, so ``status()`` reads
        this live, as it reads the fault: never a fault beside a pre-plan still running
        (which the last snapshot, a cycle old, could show)."""
        pre = self._preplan
        if pre is None:
            # none runs: the loaded pre-plan's samples, done (0/0 only without one)
            n = 0 if self.samples is None else len(self.samples.X)
            return PreplanProgress(False, n, n)
        return PreplanProgress(
            True, pre.index, len(pre.poses), pre.skipped, fitting=self._fitter.pending
        )

    def _end_preplan(self) -> None:
        """The pre-plan ends (done, cancelled, stopped or faulted): a pending fit of its
        samples is dropped, the target goes back, and the robot comes to rest."""
        self._preplan = None
        self._fitter.discard()
        self._show_target(True)
        self._ramp = True
        self._pace(1.0)

    def saved_preplans(self) -> list[str]:
        """Saved pre-plan files of this rig, newest first."""
        return self.preplans.names()

    def load_preplan(self, name: str | None) -> str:
        self._require_idle("load a pre-plan")
        if name is None:
            names = self.preplans.names()
            if not names:
                raise ConflictError("no saved pre-plan for this rig: run one first")
            name = names[0]
        self._use_samples(self.preplans.load(name), name)
        return name

    def _autoload(self) -> None:
        names = self.preplans.names()
        if not names:
            return
        try:
            self._use_samples(self.preplans.load(names[0]), names[0])
        except InputError as exc:
            log.warning("saved pre-plan %s not loaded: %s", names[0], exc)

    def _use_samples(self, samples: PreplanSamples, name: str) -> None:
        self.samples = samples
        self.preplan_name = name
        self.target = TargetStatus()
        self.controller = self._build_controller()

    def _build_controller(self) -> CSMController | KinematicController:
        """The controller of the console's choice, built by the trial model's
        ``make_controller`` within the rig's drive limits."""
        assert self.samples is not None
        return make_controller(
            control_spec(self.control),
            self.geom,
            self.samples,
            self.period_s,
            self.setup.safety.drive,
            config=console_config(self.control),
            detector=self.setup.detector,
        )

    def _loop_status(self, samples: PreplanSamples) -> dict[str, Any]:
        """The pre-plan's identified loop and the gains the controller derived."""
        loop = samples.loop
        ctrl = self.controller if isinstance(self.controller, CSMController) else None
        gains = ctrl.gains if ctrl is not None and ctrl.config.planner else None
        joints = [
            {
                "delay_ms": 1e3 * j.delay_s,
                "delay_sigma_ms": 1e3 * j.delay_sigma_s,
                "tau_ms": 1e3 * j.tau_s,
                "tau_sigma_ms": 1e3 * j.tau_sigma_s,
                "max_speed_rad_s": j.max_speed,
                "max_speed_sigma_rad_s": j.max_speed_sigma,
                "speed_limited": j.speed_limited,
                "max_accel_rad_s2": j.max_accel,
                "max_accel_sigma_rad_s2": j.max_accel_sigma,
                "accel_limited": j.accel_limited,
            }
            for j in (loop.joints if loop is not None else ())
        ]
        return {
            "identified": loop is not None,
            "note": samples.loop_note,
            "joints": joints,
            "camera_latency_ms": None if loop is None else 1e3 * loop.camera_latency_s,
            "camera_latency_sigma_ms": None if loop is None else 1e3 * loop.camera_latency_sigma_s,
            "gain_k": None if ctrl is None else ctrl.k,
            "gain_k_i": None if ctrl is None else ctrl.k_i,
            "feedforward_lead_ms": None if ctrl is None else 1e3 * ctrl.gains.lead_s,
            # which loop the controller models: the pre-plan's, or the nominal one assumed
            "controller_loop": None
            if ctrl is None
            else "identified"
            if ctrl.loop.identified
            else "nominal",
            # the limits its intercept planner plans within (from that loop and the drives'
            # rating: docs/loop-identification.md §4); None without a planner
            "planner_max_speed_rad_s": None if gains is None else gains.max_speed,
            "planner_max_accel_rad_s2": None if gains is None else gains.max_accel,
        }

    def set_config(self, control: ControlConfig) -> ControlConfig:
        self._require_idle("change the controller")
        self.control = control
        if self.samples is not None:
            self.controller = self._build_controller()
            self._apply_target()
        return control

    # targets
    def _view_parameters(self) -> tuple[FloatArray, ...]:
        if self.controller is None:
            raise ConflictError("no pre-plan yet: the cameras are not modelled; run one first")
        return tuple(est.global_P for est in self.controller.estimators)

    def _check_workspace(self, X: FloatArray, what: str) -> None:
        check_workspace(X, self.geom, what)

    def click(self, camera: int, u: float, v: float) -> TargetStatus:
        """A click in one camera; the second click, in any other camera, sets the target.

        The first click gives its epipolar line in every other camera. The second is
        moved onto its camera's line, the two are triangulated, and the point's s* in the
        cameras not clicked is its projection there.
        """
        if not 0 <= camera < self.n_cameras:
            raise InputError(f"camera must be 0…{self.n_cameras - 1}; got {camera}")
        w, h = self.setup.image_size
        if not (0 <= u <= w - 1 and 0 <= v <= h - 1):
            raise InputError(f"({u}, {v}) is outside camera {camera}'s {w}×{h} image")
        Ps = self._view_parameters()
        pending = self.target.pending
        if pending is None or pending["camera"] == camera:
            lines = [
                {
                    "camera": other,
                    "line": [
                        float(x)
                        for x in epipolar_line(fundamental_matrix(Ps[camera], Ps[other]), (u, v))
                    ],
                }
                for other in range(self.n_cameras)
                if other != camera
            ]
            self.target = replace(
                self.target, pending={"camera": camera, "u": u, "v": v, "epipolar": lines}
            )
            return self.target
        first_camera = pending["camera"]
        first = np.array([pending["u"], pending["v"]])
        a, b, c = next(e["line"] for e in pending["epipolar"] if e["camera"] == camera)
        # the second click, moved onto the first one's epipolar line (the nearest point)
        d = a * u + b * v + c
        second = np.array([u - a * d, v - b * d])
        try:
            X = triangulate([Ps[first_camera], Ps[camera]], np.stack([first, second]))
        except ValueError as exc:  # two clicks whose rays give no point
            raise InputError(f"the two clicks give no 3D point: {exc}") from None
        self._check_workspace(X, "the clicked point")
        uv = np.stack([project(P, X) for P in Ps])  # shape (N, 2), px
        seen = np.all((uv >= 0) & (uv <= [w - 1, h - 1]), axis=1)
        seen[[first_camera, camera]] = True  # the clicks themselves are in their images
        if not np.all(seen):
            missed = ", ".join(str(c) for c in np.flatnonzero(~seen))
            raise InputError(
                f"the clicked point is outside camera {missed}'s image: choose one all cameras see"
            )
        uv[first_camera], uv[camera] = first, second
        self.target = TargetStatus(
            mode="pixels", source="clicks", s_star=uv.reshape(-1), point_mm=X
        )
        self._apply_target()
        return self.target

    def set_target_point(self, X_mm: FloatArray) -> TargetStatus:
        X = np.asarray(X_mm, dtype=np.float64)
        self._check_workspace(X, "the target")
        s_star = np.concatenate([project(P, X) for P in self._view_parameters()])
        check_in_images(s_star.reshape(-1, 2), self.setup.image_size, "the target")
        self.target = TargetStatus(mode="pixels", source="point", s_star=s_star, point_mm=X)
        self._apply_target()
        return self.target

    def propose_target(self, X_mm: FloatArray) -> FloatArray:
        """The 3D view's gizmo proposes a target: checked and shown, not applied — viser
        has no roles, so the operator holding the control lease applies it from the
        console (``POST /api/target {"point_mm": …}``)."""
        X = np.asarray(X_mm, dtype=np.float64)
        if X.shape != (3,) or not np.all(np.isfinite(X)):
            raise InputError("the proposed target must be 3 finite coordinates, mm")
        self._check_workspace(X, "the proposed target")
        self.proposed_mm = X.copy()
        return self.proposed_mm

    def track_ring(self) -> TargetStatus:
        self._view_parameters()
        self.target = TargetStatus(mode="marker")
        self._apply_target()
        return self.target

    def clear_target(self) -> TargetStatus:
        if self.tracking or self._trial is not None:
            raise ConflictError("stop tracking before clearing the target")
        self.target = TargetStatus()
        return self.target

    def _apply_target(self) -> None:
        if self.controller is None:
            return
        if self.target.mode == "pixels" and self.target.s_star is not None:
            self.controller.set_target_pixels(self.target.s_star)
        elif self.target.mode == "marker":
            self.controller.track_marker()

    # tracking and stops
    def start_tracking(self) -> None:
        self._require_idle("start tracking")
        if self.controller is None:
            raise ConflictError("no pre-plan yet: run or load one first")
        if self.target.mode == "none":
            raise ConflictError("no target: click it in two cameras or track the ring")
        self._enable()  # the operator's start is the explicit enable
        self.controller.start()
        self.tracking = True
        self._ramp = False

    def stop_tracking(self) -> None:
        """Bring the robot to rest (not latched). A trial's motion is the trial: it ends
        too, kept and marked cancelled (a trial left running would go on recording, and
        be scored, with the robot at rest — or, during its move to the start pose, the
        move would carry on)."""
        if not self.tracking:
            raise ConflictError("not tracking")
        if self._trial is not None:
            self._finish_trial("cancelled", "tracking stopped by the operator")
        self._end_motion()

    def stop(self, reason: StopReason | None = None) -> None:
        """Category-1 stop: decelerate to rest, then disable; latched until reset.

        Args:
            reason: why (default: the operator's STOP, now). A stop while the latch is
                already set keeps the first reason: that is what has to be dealt with.
        """
        now = datetime.now(UTC).isoformat(timespec="seconds")
        self.supervisor.latch_stop(reason or StopReason("operator", now))
        why = self.stop_reason.describe() if self.stop_reason else "stopped"
        if self._preplan is not None:
            self._end_preplan()
        if self._trial is not None:
            self._finish_trial("cancelled", why)
        self._end_motion()

    @property
    def _moving(self) -> bool:
        """The robot is commanded to move: tracking, a trial or a pre-plan runs."""
        return self.tracking or self._trial is not None or self._preplan is not None

    def halt_if_moving(self, reason: StopReason) -> bool:
        """The category-1 stop of :meth:`stop` for ``reason``, if the robot is commanded
        to move; True if it stopped it."""
        if not self._moving:
            return False
        self.stop(reason)
        return True

    def reset(self) -> None:
        """Clear the stop latch and any fault; does not move and does not start."""
        if self._ramp:
            raise ConflictError("the robot is still decelerating; wait for it to stop")
        try:
            self.setup.reset_drives()  # reboots a faulted drive (the operator's decision)
        except (ConnectionError, TimeoutError, RuntimeError) as exc:
            raise ConflictError(f"the robot's drives did not reset: {exc}") from None
        self.supervisor.clear()
        if isinstance(self.controller, CSMController):
            self.controller.reset()
            self._apply_target()

    def _end_motion(self) -> None:
        if self.controller is not None:
            self.controller.stop()
        self.tracking = False
        self._ramp = True

    # trials
    def _storage_refusal(self) -> str | None:
        """Why a trial could not be stored now (the disk's free space below the refusal
        threshold, or the trial store's last write failed), or None; from the last
        measurements, without touching the disk (any thread)."""
        why = self.disk.refusal()
        if why is None and (error := self.store.health().error) is not None:
            why = f"the trial store's last write failed ({error})"
        return why

    def check_storage(self) -> None:
        """Before a trial is accepted (on a request's thread: this waits on the disk):
        the free space measured now, and a write committed by the trial store.

        Raises:
            ConflictError: a trial could not be stored; why.
        """
        self.disk.sample()
        why = self.disk.refusal()
        if why is None:
            try:
                self.store.check()
            except StoreUnavailableError as exc:
                why = str(exc)
        if why is not None:
            raise ConflictError(f"cannot start a trial: {why}")

    def _storage_failure(self, run: TrialRun) -> str | None:
        """Why the running trial can no longer be stored whole (its data could not be
        written, or the disk fell below the refusal threshold), or None."""
        lost = self.store.failure(run.id)
        if lost is not None:
            return f"storage: trial {run.id}'s data could not be written ({lost})"
        why = self.disk.refusal()
        return None if why is None else f"storage: {why}"

    def start_trial(self, params: TrialRequest) -> int:
        """Start a trial of a protocol (csm_console.controller.study.trials): first a planned joint
        move to the start pose (the rig's home, where the bench's trials start), then the
        protocol's scene and controller, ended and scored by the trial model's rules. A
        "current" trial runs on the current target from where the robot is."""
        self._require_idle("start a trial")
        if (why := self._storage_refusal()) is not None:
            raise ConflictError(f"cannot start a trial: {why}")
        if self.controller is None or self.samples is None:
            raise ConflictError("no pre-plan yet: run or load one first")
        seed = params.seed if params.seed is not None else int(time.time() * 1e3) % 2**31
        scene: Scene | None = None
        mover: JointMove | None = None
        if params.protocol == "current":
            if self.target.mode == "none":
                raise ConflictError("no target: set one before a 'current' trial")
            spec = control_spec(self.control, "static", seed)
            duration = params.duration_s or 10.0
        else:
            target = params.target_mm
            if params.protocol == "static" and target is None:
                target = as_point(static_targets(self.geom, 1, seed)[0])
            if target is not None:
                self._check_workspace(np.asarray(target), "the static target")
            if params.protocol == "conveyor" and params.speed_mm_s is None:
                raise InputError("a conveyor trial needs speed_mm_s")
            if params.protocol == "freehand" and params.path is None:
                raise InputError("a freehand trial needs a path")
            spec = control_spec(
                self.control,
                params.protocol,
                seed,
                target=target if params.protocol == "static" else None,
                speed=params.speed_mm_s,
                path=params.path,
            )
            scene, duration = scene_for(spec, params.duration_s)
            mover = JointMove(
                inverse_kinematics(self._start_pose(), self.geom),
                self.period_s,
                JointMoveConfig(
                    max_speed=0.5 * self.setup.safety.max_joint_speed,
                    max_accel=0.5 * self.setup.safety.max_joint_accel,
                ),
            )
        self._enable()  # first: if the drives refuse, no trial was begun
        trial_params = params.model_dump(exclude_none=True)
        trial_params["seed"] = seed
        trial_id = self.store.create_trial(
            params.protocol,
            trial_params,
            self._trial_config(),
            self.rig_id,
            self._rig_record(),
        )
        monitor = TrialMonitor(params.protocol, duration)
        run = TrialRun(trial_id, params, spec, scene, duration, monitor, mover=mover)
        self._trials = replace(self._trials, running=run)
        if mover is None:
            self._begin_trial(run, self.rig.t)
        self.tracking = True
        self._ramp = False
        return trial_id

    def _trial_config(self) -> dict[str, Any]:
        """The controller settings a trial is stored with, and the gain that runs: the
        settings' ``gain`` is unused where improved takes its gains from its loop model,
        so ``gain_run`` (k of eq (26), 1/s; the trial's controller is built as the
        console's is, from the same pre-plan) and ``gain_source`` ("loop model" or
        "configured") say what ran; both None for the kinematic controller."""
        ctrl = self.controller
        csm = isinstance(ctrl, CSMController)
        own = csm and self.control.controller == "improved" and self.control.auto_gain
        return {
            **self.control.model_dump(),
            "gain_run": ctrl.k if isinstance(ctrl, CSMController) else None,
            "gain_source": None if not csm else "loop model" if own else "configured",
        }

    def _start_pose(self) -> FloatArray:
        """The protocols' start pose: the rig's home, shape (3,), mm, base frame."""
        if self.setup.home_mm is not None:
            return np.asarray(self.setup.home_mm, dtype=np.float64)
        return RigConfig(nominal=self.geom).home()

    def _begin_trial(self, run: TrialRun, t0: float) -> None:
        """The trial proper starts with the cycle at rig time ``t0``, s: the protocol's
        scene, a fresh controller of the console's choice (as the bench builds one per
        trial), servoing."""
        run.mover = None
        run.t0 = t0
        if run.scene is not None:
            self._set_scene(run.scene, t0)
            self.controller = self._build_controller()
            self.target = TargetStatus(mode="marker")
        self._apply_target()
        assert self.controller is not None
        self.controller.start()

    def _rig_record(self) -> dict[str, Any]:
        """The rig a trial runs on, as stored with it (the CSV's sidecar)."""
        setup, settings = self.setup, self.settings
        return {
            "id": self.rig_id,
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

    def cancel_trial(self) -> None:
        if self._trial is None:
            raise ConflictError("no trial is running")
        self._finish_trial("cancelled", "cancelled by the operator")
        self._end_motion()

    def _finish_trial(self, status: str, message: str = "") -> None:
        run = self._trial
        if run is None:
            return
        # one step from running to ended, as every reader sees it
        self._trials = TrialLife(running=None, last=TrialEnd(run.id, status, message))
        t = run.monitor.t
        metrics = trial_metrics(run, self.setup.safety.max_joint_accel) if t else {}
        self.store.finish(run.id, status, metrics, t[-1] if t else 0.0, message)
        if run.scene is not None and run.mover is None:  # the target goes back on its stand
            self._set_scene(StaticScene(position=STAND_MM), self.rig.t)

    # --- the cycle (called by run_loop on the loop thread) -------------------------------------
    def step(self, obs: Observation) -> CycleResult:
        """One cycle: operator actions, the active controller, then the supervisor."""
        self._run_commands()
        obs = self._fresh(obs)
        if self.fault is None and (drive_fault := self.setup.drive_fault()) is not None:
            self.fault = f"drive fault: {drive_fault}"
        try:
            if not np.all(np.isfinite(obs.encoders)):
                raise ConnectionError(
                    "no encoder reading from the robot (is its link down? see the rig status)"
                )
            down = [c for c, ok in enumerate(self._camera_health()) if not ok]
            if down:
                cams = " and ".join(f"{self.camera_ids[c]} ({c})" for c in down)
                raise ConnectionError(f"camera {cams} is down: check its cable and power")
            run = self._trial
            stepper: object = self._detect_only  # told what the drives were sent, below
            if self._preplan is not None:
                stepper = self._preplan
                result = self._preplan.step(obs)
            elif run is not None and run.mover is not None:
                result = run.mover.step(obs)
                if run.mover.failed:
                    raise RuntimeError("the move to the trial's start pose did not arrive")
                if run.mover.done:  # the trial proper starts with the next cycle
                    self._begin_trial(run, obs.t + self.period_s)
                    run.begins_next_cycle = True
            elif self.controller is not None:
                stepper = self.controller
                result = self.controller.step(obs)
            else:
                result = self._detect_only.step(obs)
        except Exception as exc:  # a fault or a bug must not leave the robot moving
            stepper = self._detect_only
            if not isinstance(exc, ConnectionError):
                log.exception("controller step failed")
            self.fault = f"{type(exc).__name__}: {exc}"
            result = CycleResult(
                t=obs.t,
                state=LoopState.FAULT,
                q_dot=np.zeros(3),
                theta=np.asarray(obs.encoders, dtype=np.float64),
                detections=(),
                compute_s=0.0,
                message=self.fault,
            )
        if result.state is LoopState.FAULT and self.fault is None:
            self.fault = result.message or "fault"
        if self.fault and self._moving:
            if self._trial is not None:
                self._finish_trial("failed", self.fault)
            if self._preplan is not None:
                self._end_preplan()
            self._end_motion()
        theta = np.asarray(obs.encoders, dtype=np.float64)
        # the nominal end-effector, once per cycle: the safety filter and the snapshot
        finite = bool(np.all(np.isfinite(theta)))
        self._p_nom = forward_kinematics(theta, self.geom) if finite else np.full(3, np.nan)
        q_dot = self._supervise(result.q_dot, theta)
        # the pre-plan's identification fits, and the controller's Smith predictor
        # predicts from, the commands the drives were sent: the safety filter's
        if isinstance(stepper, PreplanRunner | CSMController):
            stepper.sent(q_dot)
        self._end_unstorable_trial()
        return replace(result, q_dot=q_dot)

    def _end_unstorable_trial(self) -> None:
        """A trial that can no longer be stored whole ends now, failed, with why (its
        row, ``last_trial``, the page's banner); the robot comes to rest."""
        run = self._trial
        if run is None or (why := self._storage_failure(run)) is None:
            return
        log.error("trial %d ended: %s", run.id, why)
        self._finish_trial("failed", why)
        self._end_motion()

    def _camera_health(self) -> tuple[bool, ...]:
        if isinstance(self.rig, CameraHealth):
            return tuple(self.rig.camera_health())
        return (True,) * self.n_cameras

    def _fresh(self, obs: Observation) -> Observation:
        """Only fresh frames reach the controller (``Supervisor.fresh``); the original
        frames stay in the snapshot for display."""
        return self.supervisor.fresh(obs)

    def _supervise(self, q_dot: FloatArray, theta: FloatArray) -> FloatArray:
        """The command that is sent (``Supervisor.command``): the controller's within the
        safety limits, or a ramp to rest at the stop deceleration (category 1) after a
        stop, the end of tracking, a lost target or a fault; at rest after a stop or a
        fault the drives are disabled (off the loop thread: the drive's acknowledgement
        takes a round trip)."""
        q_dot, disable = self.supervisor.command(q_dot, theta, self._p_nom)
        if disable:
            threading.Thread(target=self._disable, name="disable", daemon=True).start()
        return q_dot

    def _state(self, result: CycleResult) -> tuple[str, str]:
        if self._fitter.pending and not self.fault:
            return "preplan", "pre-plan moves done: fitting the view parameters and the loop"
        if self._ramp:
            if self.stopped and self.stop_reason is not None:
                return "stopping", f"{self.stop_reason.describe()}: decelerating to rest"
            return "stopping", "decelerating to rest"
        if self.fault:
            return "fault", f"{self.fault} — press Reset when it is safe"
        if self.stopped:
            why = self.stop_reason.describe() if self.stop_reason else "stopped"
            return "stopped", f"{why} — press Reset to enable"
        run = self._trial
        if run is not None and run.mover is not None:
            return "homing", f"trial {run.id}: moving to the start pose"
        state, message = str(result.state), result.message
        active = self.tracking or self._trial is not None
        if self.supervisor.stale:
            down = ", ".join(
                f"camera {c} (no fresh frame for {result.t - self.supervisor.fresh_at[c]:.2f} s)"
                for c in self.supervisor.stale
            )
            message = f"{down}; {message}"
        hidden = [
            c
            for c, d in enumerate(result.detections)
            if (self.target.mode == "marker" and d.ring.uv is None) or d.disc.uv is None
        ]
        cams = " and ".join(str(c) for c in hidden)
        if active and state in ("approaching", "holding", "tracking") and hidden:
            state = "lost"
            message = f"a marker is hidden in camera {cams}: coasting on the prediction"
        elif active and state == "lost":
            where = f" (hidden in camera {cams})" if hidden else ""
            message = f"{message}{where}: decelerating to rest until it is seen again"
        if self.supervisor.limited and active:
            message = f"{message} (limited: {', '.join(self.supervisor.limited)})"
        if self._preplan is not None and isinstance(self._clock, WakeClock):
            if (rate := self._clock.rate) > 1.0:
                message = f"{message} — at {rate:g}× real time: the simulated rig"
        return state, message

    def _on_cycle(self, obs: Observation, result: CycleResult) -> None:
        captured_at = self._clock.woke_wall  # the frames were captured right after waking
        if self._preplan is not None and self._preplan.done:
            self._preplan_finished()
        s = result.s
        if (
            s is None
            and result.detections
            and all(d.disc.uv is not None for d in result.detections)
        ):
            s = np.concatenate([d.disc.uv for d in result.detections if d.disc.uv is not None])
        s_star = result.s_star if self.target.mode != "none" else None
        e = None
        if s_star is not None and s is not None:
            e = result.e if result.e is not None else s_star - s
        err_true = self._true_error(obs.t + 0.5 * self.setup.exposure_s)
        target_mm, err_vms = self._measure(result.Ps, s, s_star)
        if self.target.mode == "marker":  # both markers triangulated, as the bench does
            err_vms = vms_error(result)
        state, message = self._state(result)
        run = self._trial  # the cycle that ends a trial still belongs to it (its recording)
        self._record(result, state, s, e, err_true, err_vms, captured_at)
        dets: tuple[FrameDetections | None, ...] = result.detections or (None,) * self.n_cameras
        # a plan shapes the command only while the robot servos (not when the console
        # stops it: a drive fault, STOP, or its latch)
        plan = result.plan if state not in ("fault", "stopping", "stopped") else None
        plan_uv = self._plan_pixels(plan, result.Ps)
        cameras = tuple(
            CameraView(
                frame=obs.frames[c],
                frame_t=obs.frame_times[c],
                detections=dets[c],
                s=_split(s, c),
                s_star=_split(s_star, c),
                e=_split(e, c),
                fresh=c not in self.supervisor.stale,
                plan_uv=_split(plan_uv, c),
            )
            for c in range(self.n_cameras)
        )
        snap = Snapshot(
            seq=self._next_seq(),
            t=obs.t,
            captured_at=captured_at,
            state=state,
            message=message,
            theta=result.theta,
            q_dot=result.q_dot,
            p_mm=self._p_nom,
            cameras=cameras,
            target_mm=target_mm,
            err_true_mm=err_true,
            err_vms_mm=None if math.isnan(err_vms) else err_vms,
            cycle_ms=1e3 * result.compute_s,
            preplan=self._preplan_progress(),
            trial=None if run is None else run.progress(),
            stopped=self.stopped,
            fault=self.fault,
            stop_reason=self.stop_reason,
            plan=plan,
            dq_rad_s=self.supervisor.step_rad_s,
            dq_clip_rad_s=self.supervisor.step_limit_rad_s,
            accel_limited=self.supervisor.accel_limited,
        )
        self.cycle_ms.append(snap.cycle_ms)
        self.loop_ms.append(1e3 * (time.perf_counter() - self._clock.woke_at))
        del self.cycle_ms[:-HISTORY], self.loop_ms[:-HISTORY]
        self._publish(snap)

    @staticmethod
    def _plan_pixels(
        plan: CyclePlan | None, Ps: tuple[FloatArray, ...] | None
    ) -> FloatArray | None:
        """The intercept plan's meeting point in every camera (its projection through the
        view parameters ``Ps``, [u¹ v¹ u² v² …] px, as s), or None without a plan."""
        if plan is None or Ps is None:
            return None
        try:
            return project_views(Ps, plan.meeting_mm)
        except ValueError:  # on a camera's principal plane: nowhere to draw it
            return None

    @staticmethod
    def _measure(
        Ps: tuple[FloatArray, ...] | None, s: FloatArray | None, s_star: FloatArray | None
    ) -> tuple[FloatArray | None, float]:
        """The target and the vision measuring system's 3D error (docs/math.md §6), both from one
        triangulation through the view parameters: (target, mm, or None; error, mm, NaN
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

    def _true_error(self, t: float) -> float | None:
        """Ground truth (simulator only): the end-effector's distance from the ring, or
        from the 3D point asked for. None for clicked targets: the point the operator
        meant is known only through the cameras' model."""
        target = self.target
        if self.world is None or self._preplan is not None or target.mode == "none":
            return None
        if target.mode == "pixels":
            if target.source != "point" or target.point_mm is None:
                return None
            ee = self.world.truth_at(t).end_effector
            return float(np.linalg.norm(ee - target.point_mm))
        if not self.world.target_visible:
            return None
        return self.world.truth_at(t).error_mm

    def _record(
        self,
        result: CycleResult,
        state: str,
        s: FloatArray | None,
        e: FloatArray | None,
        err_true: float | None,
        err_vms: float,
        captured_at: float,
    ) -> None:
        run = self._trial
        if run is None or run.mover is not None:
            return  # no trial, or still moving to its start pose
        if run.begins_next_cycle:  # the cycle in which the move to the start pose ended
            run.begins_next_cycle = False
            return
        t = result.t - run.t0
        self.store.append(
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
        run.record_command(result.q_dot, self.supervisor.accel_limited)
        run.k += 1
        if run.monitor.done(t + self.period_s):
            # the motion ends first: no reader sees the trial over while still tracking
            self._end_motion()
            self._finish_trial("complete")

    def _preplan_finished(self) -> None:
        """The pre-plan's moves are done. Its samples are fitted in the worker process
        (the first such cycle submits the fit) while the robot rests and the loop goes on
        cycling; the cycle that finds the fit ended takes the samples on, or faults."""
        runner = self._preplan
        assert runner is not None
        if runner.cancelled:
            self._end_preplan()
            return
        if not self._fitter.pending:
            self._fitter.submit(runner.log(), self.rig_id, self.camera_ids)
            return
        try:
            samples = self._fitter.result()
        except PreplanFitError as exc:
            self._end_preplan()
            self.fault = f"pre-plan failed: {exc}"
            return
        if samples is None:
            return  # still fitting
        self._end_preplan()
        self._use_samples(samples, self.preplans.save(samples))

    # --- readers (any thread) ------------------------------------------------------------------
    def status(
        self,
        *,
        role: Literal["operator", "monitor"] = "operator",
        control: ControlInfo | None = None,
        viser: ViserInfo | None = None,
    ) -> Status:
        """The slow-changing state, as ``GET /api/status`` sends it (the route gives the
        caller's role, the control lease and the 3D view's address)."""
        snap = self._snapshot
        w, h = self.setup.image_size
        # the fault before the pre-plan: a failed fit ends the pre-plan, then faults
        fault = self.fault
        pre = self._preplan_progress()  # live, as the fault is: see _preplan_progress
        samples = self.samples
        target = self.target
        trials = self._trials  # live, not the last snapshot's: see TrialLife
        run = trials.running.progress() if trials.running is not None else None
        refused = refusals(self._action_state())
        # the filter the cycle steps: read live (a float and an array, replaced whole)
        target_filter = filter_status(self.controller, self.tracking, samples)
        return Status(
            role=role,
            control=control
            or ControlInfo(holder=None, you=False, since=None, timeout_s=0.0, events=[]),
            viser=viser,
            state=snap.state if snap else "starting",
            message=snap.message if snap else "the control loop is starting",
            stopped=self.stopped,
            stop_reason=None
            if self.stop_reason is None
            else StopReasonInfo.model_validate(self.stop_reason.to_json()),
            fault=fault,
            rig=RigInfo(
                kind=self.setup.kind,
                hardware=self.setup.status(),
                id=self.rig_id,
                period_s=self.period_s,
                cameras=[CameraInfo(id=cid, width=w, height=h) for cid in self.camera_ids],
            ),
            preplan=PreplanStatus(
                loaded=samples is not None,
                running=pre.running,
                progress=pre.progress if pre.running else (1.0 if samples else 0.0),
                index=pre.index,
                total=pre.total,
                skipped=pre.skipped,
                fitting=pre.fitting,
                n_samples=0 if samples is None else len(samples.X),
                created=None if samples is None else samples.created,
                name=self.preplan_name,
                saved=self.saved_preplans(),
                loop=None
                if samples is None
                else LoopStatus.model_validate(self._loop_status(samples)),
                noise=None
                if samples is None
                else NoiseStatus.model_validate(noise_status(samples)),
            ),
            target=TargetInfo.model_validate(
                {
                    **target.to_json(),
                    "proposed_mm": None
                    if self.proposed_mm is None
                    else self.proposed_mm.round(1).tolist(),
                }
            ),
            tracking={"active": self.tracking},
            target_filter=None if target_filter is None else TargetFilterStatus(**target_filter),
            config=self.control,
            trial=None if run is None else TrialInfo.model_validate(run.to_json()),
            last_trial=None if trials.last is None else vars(trials.last).copy(),
            allowed=[a for a in ACTIONS if a not in refused],
            refused=refused,
            storage=self._storage_status(),
        )

    def _storage_status(self) -> StorageInfo:
        health = self.store.health()
        return StorageInfo.model_validate(
            {
                **self.disk.status(),
                "store_ok": health.ok,
                "store_error": health.error,
                "store_last_error": health.last_error,
                "store_last_error_at": health.last_error_at,
                "store_failed_writes": health.failed_writes,
            }
        )
