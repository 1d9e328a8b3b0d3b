"""The console's runtime: the rig, the control cycle and the operator actions.

:class:`Runtime` sits on the loop host (:mod:`csm_console.app.runtime.host`): the loop
(``csm_console.controller.control.loop.run_loop`` under a real clock, or a virtual one
with :meth:`Runtime.run_virtual`) calls :meth:`Runtime.step` once per period; operator
actions are queued into the loop thread and run at the start of the next cycle; after
each cycle an immutable :class:`Snapshot` is published.

The runtime is composed of parts that share it as their host, each in its own module
(as viser's server is composed of its scene and GUI APIs):

- :attr:`Runtime.preplan` (:mod:`~csm_console.app.runtime.preplan_part`): the pre-plan,
  its fit and the saved pre-plans;
- :attr:`Runtime.targets` (:mod:`~csm_console.app.runtime.target_part`): the target and
  the clicks' geometry;
- :attr:`Runtime.trials` (:mod:`~csm_console.app.runtime.trial_part`): console trials and
  their storage;
- :attr:`Runtime.motion` (:mod:`~csm_console.app.runtime.motion_part`): tracking, stops,
  faults and the sent command;
- :attr:`Runtime.cycle` (:mod:`~csm_console.app.runtime.cycle_part`): each cycle's state,
  measurements and snapshot;
- :attr:`Runtime.jog` (:mod:`~csm_console.app.runtime.jog_part`): the pendant's jog, the
  drives' switch and homing.

What is left here is what joins them: the rig and its lifecycle, the active controller
and its configuration, the rules of the allowed actions, and the cycle itself.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Literal

import numpy as np

from csm_console.app.control_schemas import ControlConfig
from csm_console.app.rigs import RigSetup, WakeClock, build_rig
from csm_console.app.runtime.actions import ActionState, idle_refusal
from csm_console.app.runtime.cycle_part import CyclePart
from csm_console.app.runtime.host import ConflictError, LoopHost
from csm_console.app.runtime.jog_part import JogPart
from csm_console.app.runtime.motion_part import MotionPart
from csm_console.app.runtime.preplan_part import PreplanPart
from csm_console.app.runtime.preplans import PreplanStore
from csm_console.app.runtime.status_view import build_status
from csm_console.app.runtime.supervisor import Supervisor
from csm_console.app.runtime.target_part import TargetPart
from csm_console.app.runtime.targets import TargetStatus
from csm_console.app.runtime.trial_part import TrialPart
from csm_console.app.runtime.trials import console_config, control_spec
from csm_console.app.schemas import ControlInfo, Status, ViserInfo
from csm_console.app.settings import Settings
from csm_console.app.storage import DiskMonitor
from csm_console.app.store import TrialStore
from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.clocks import VirtualClock
from csm_console.controller.control.controllers import CSMController
from csm_console.controller.control.cycle import CycleResult, LoopState
from csm_console.controller.control.loop import run_loop
from csm_console.controller.control.preplan import PreplanRunner, PreplanSamples
from csm_console.controller.control.registry import Controller
from csm_console.controller.control.rig import CameraHealth, Homing, Observation
from csm_console.controller.math.kinematics import DeltaGeometry, forward_kinematics
from csm_console.controller.sim.scenes import Scene
from csm_console.controller.study.trials import make_controller
from csm_console.controller.vision.adaptive import make_detector
from csm_console.controller.vision.detector import DetectorConfig

__all__ = ["ConflictError", "Runtime", "TargetStatus"]

log = logging.getLogger(__name__)


class _DetectOnly:
    """The loop's controller before a pre-plan exists: detect the markers, never move."""

    def __init__(self, n_cameras: int, detector: DetectorConfig) -> None:
        self.detectors = [make_detector(detector) for _ in range(n_cameras)]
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


class Runtime(LoopHost):
    """The rig, the controller and the loop thread of one console process.

    Args:
        settings: console settings (rig profile, data folder, controller defaults).
        setup: the rig (None: built from ``settings``).
    """

    def __init__(self, settings: Settings, setup: RigSetup | None = None) -> None:
        LoopHost.__init__(self)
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
        self.controller: Controller | None = None
        self._detect_only = _DetectOnly(self.n_cameras, self.setup.detector)
        self.clock: WakeClock | _VirtualWakeClock = self.setup.clock
        self.p_nom = np.full(3, np.nan)  # nominal FK of this cycle's encoders, mm
        # the parts
        store = PreplanStore(self.data_dir / "preplans", self.rig_id, self.camera_ids)
        self.preplan = PreplanPart(self, store)
        self.targets = TargetPart(self)
        self.trials = TrialPart(self)
        self.motion = MotionPart(
            self,
            Supervisor(
                self.n_cameras,
                self.period_s,
                self.geom,
                self.setup.safety,
                settings.stop_decel_rad_s2,
            ),
        )
        self.cycle = CyclePart(self)
        self.jog = JogPart(self)
        if settings.autoload_preplan:
            self.preplan.autoload()

    @property
    def samples(self) -> PreplanSamples | None:
        """The pre-plan's samples the controller is built from (None: none yet)."""
        return self.preplan.samples

    def show_target(self, visible: bool) -> None:
        if self.world is not None:
            self.world.target_visible = visible

    def set_scene(self, scene: Scene, t0: float) -> None:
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
        if self.trials.running is not None:
            self.trials.finish("incomplete", "the console was shut down during the trial")
        self.preplan.fitter.close()
        self.store.close()
        self.disk.close()
        self.setup.close()

    def _run(self) -> None:
        try:
            run_loop(
                self.rig,
                self,
                self.clock,
                self.period_s,
                self.setup.exposure_s,
                should_stop=lambda t, last: self._closing.is_set(),
                on_cycle=self.cycle.on_cycle,
            )
        except Exception:  # the loop must not die silently: stop the robot, say why
            log.exception("control loop crashed")
            self.motion.fault = "the control loop crashed; restart the console (see its log)"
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
        real, self.clock = self.clock, clock
        try:
            return run_loop(
                self.rig,
                self,
                clock,
                self.period_s,
                self.setup.exposure_s,
                should_stop=lambda t, last: t >= t_end or (last is not None and until()),
                on_cycle=self.cycle.on_cycle,
            )
        finally:
            self.clock = real

    # --- the rules of the operator actions (queued, run on the loop thread) ------------------
    def _halt_on_bug(self, exc: Exception) -> None:
        """An operator action raised something other than a refusal: whatever it left
        half done must not move the robot. Latch a fault; the cycle that follows ends
        any motion, trial or pre-plan the way every fault does (ramp to rest, then the
        drives are disabled). Reset clears it."""
        self.motion.fault = f"internal error ({type(exc).__name__}: {exc}); see the console's log"

    def action_state(self) -> ActionState:
        """What the rules of csm_console.app.runtime.actions read (on any thread: a
        consistent enough read of single attributes; the loop thread re-checks every
        action)."""
        motion, trial = self.motion, self.trials.running
        return ActionState(
            fault=motion.fault,
            stopped=motion.stopped,
            ramping=motion.ramping,
            preplan_running=self.preplan.running,
            trial_id=None if trial is None else trial.id,
            tracking=motion.tracking,
            modelled=self.controller is not None,
            has_target=self.targets.target.mode != "none",
            saved_preplans=len(self.preplan.saved()),
            storage_refusal=self.trials.storage_refusal(),
            jogging=self.jog.active,
            homing=self.jog.homing(),
            can_home=isinstance(self.rig, Homing),
            drives_enabled=self.jog.drives_enabled,
        )

    def require_idle(self, action: str) -> None:
        """Refuse ``action`` (it names it) unless the robot is idle and may move."""
        why = idle_refusal(self.action_state(), action)
        if why is not None:
            raise ConflictError(why)

    # --- the active controller ----------------------------------------------------------------
    def build_controller(self) -> Controller:
        """The controller of the console's choice, built by the trial model's
        ``make_controller`` within the rig's drive limits."""
        samples = self.preplan.samples
        assert samples is not None
        return make_controller(
            control_spec(self.control),
            self.geom,
            samples,
            self.period_s,
            self.setup.safety.drive,
            config=console_config(self.control),
            detector=self.setup.detector,
        )

    def set_config(self, control: ControlConfig) -> ControlConfig:
        self.require_idle("change the controller")
        self.control = control
        if self.preplan.samples is not None:
            self.controller = self.build_controller()
            self.targets.apply()
        return control

    # --- the cycle (called by run_loop on the loop thread) -------------------------------------
    def step(self, obs: Observation) -> CycleResult:
        """One cycle: operator actions, the active controller, then the supervisor."""
        self._run_commands()
        motion = self.motion
        obs = motion.supervisor.fresh(obs)  # only fresh frames reach the controller
        if motion.fault is None and (drive_fault := self.setup.drive_fault()) is not None:
            motion.fault = f"drive fault: {drive_fault}"
        try:
            stepper, result = self._step_active(obs)
        except Exception as exc:  # a fault or a bug must not leave the robot moving
            stepper = self._detect_only
            if not isinstance(exc, ConnectionError):
                log.exception("controller step failed")
            motion.fault = f"{type(exc).__name__}: {exc}"
            result = CycleResult(
                t=obs.t,
                state=LoopState.FAULT,
                q_dot=np.zeros(3),
                theta=np.asarray(obs.encoders, dtype=np.float64),
                detections=(),
                compute_s=0.0,
                message=motion.fault,
            )
        if result.state is LoopState.FAULT and motion.fault is None:
            motion.fault = result.message or "fault"
        motion.halt_on_fault()
        theta = np.asarray(obs.encoders, dtype=np.float64)
        # the nominal end-effector, once per cycle: the safety filter and the snapshot
        finite = bool(np.all(np.isfinite(theta)))
        self.p_nom = forward_kinematics(theta, self.geom) if finite else np.full(3, np.nan)
        wanted = result.q_dot
        if (jog := self.jog.command(theta, self.p_nom)) is not None:
            wanted = jog  # a held jog: the controller is idle (the jog's rules refuse it else)
        elif self.jog.homing():
            wanted = np.zeros(3)  # the device moves the joints to their endstops
        q_dot = motion.command(wanted, theta, self.p_nom)
        # the pre-plan's identification fits, and the controller's Smith predictor
        # predicts from, the commands the drives were sent: the safety filter's
        if isinstance(stepper, PreplanRunner | CSMController):
            stepper.sent(q_dot)
        self.trials.end_if_unstorable()
        return replace(result, q_dot=q_dot)

    def _step_active(self, obs: Observation) -> tuple[object, CycleResult]:
        """The cycle of whatever is active (the pre-plan, a trial's move to its start
        pose, the controller, or detection alone) and who stepped it.

        Raises:
            ConnectionError: the robot's encoders or a camera are not read.
            RuntimeError: the move to a trial's start pose failed.
        """
        if not np.all(np.isfinite(obs.encoders)):
            raise ConnectionError(
                "no encoder reading from the robot (is its link down? see the rig status)"
            )
        down = [c for c, ok in enumerate(self._camera_health()) if not ok]
        if down:
            cams = " and ".join(f"{self.camera_ids[c]} ({c})" for c in down)
            raise ConnectionError(f"camera {cams} is down: check its cable and power")
        run = self.trials.running
        runner = self.preplan.runner
        if runner is not None:
            return runner, runner.step(obs)
        if run is not None and run.mover is not None:
            result = run.mover.step(obs)
            if run.mover.failed:
                raise RuntimeError("the move to the trial's start pose did not arrive")
            if run.mover.done:  # the trial proper starts with the next cycle
                self.trials.begin(run, obs.t + self.period_s)
                run.begins_next_cycle = True
            return self._detect_only, result  # told what the drives were sent: none
        if self.controller is not None:
            return self.controller, self.controller.step(obs)
        return self._detect_only, self._detect_only.step(obs)

    def _camera_health(self) -> tuple[bool, ...]:
        if isinstance(self.rig, CameraHealth):
            return tuple(self.rig.camera_health())
        return (True,) * self.n_cameras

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
        return build_status(self, role=role, control=control, viser=viser)
