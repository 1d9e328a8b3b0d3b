"""The runtime's pre-plan part: the pre-plan grid run on the robot, its fit in a worker
process, the saved pre-plans of the rig, and the samples the controller is built from.

A pre-plan moves the robot through a grid of poses while the ring stands still in view
(its held frames identify its noise, ``csm_console.controller.math.noise``); when the
moves are done, the loop goes on cycling with the robot at rest while the worker fits
the view parameters and the loop; the cycle that finds the fit done takes the samples
on (and saves them), or faults.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

from csm_console.app.rigs import WakeClock
from csm_console.app.runtime.fitter import PreplanFitError, PreplanFitter
from csm_console.app.runtime.host import ConflictError
from csm_console.app.runtime.preplans import PreplanStore
from csm_console.app.snapshot import PreplanProgress
from csm_console.controller.control.controllers import CSMController
from csm_console.controller.control.preplan import (
    PreplanRunner,
    PreplanSamples,
    preplan_grid,
    serpentine,
)
from csm_console.controller.math.validation import InputError
from csm_console.controller.vision.adaptive import make_detector

if TYPE_CHECKING:  # the part is composed by the runtime, which it does not import
    from csm_console.app.runtime.core import Runtime

__all__ = ["PreplanPart", "preplan_rate"]

log = logging.getLogger(__name__)


def preplan_rate(kind: str, speedup_sim: float) -> float:
    """How many times faster than real time a pre-plan runs: ``speedup_sim`` on the
    simulated rig (its world's time is the loop's), 1 on an emulator or hardware."""
    return speedup_sim if kind == "sim" else 1.0


class PreplanPart:
    """The running pre-plan (:attr:`runner`), its fit (:attr:`fitter`), the saved
    pre-plans (:attr:`store`) and the samples in use (:attr:`samples`, :attr:`name`)."""

    def __init__(self, rt: Runtime, store: PreplanStore) -> None:
        self._rt = rt
        self.store = store
        self.runner: PreplanRunner | None = None
        self.fitter = PreplanFitter()  # a finished pre-plan's fit, in a worker process
        self.samples: PreplanSamples | None = None
        self.name: str | None = None

    @property
    def running(self) -> bool:
        return self.runner is not None

    def start(self, spacing_xy_mm: float | None, spacing_z_mm: float | None) -> int:
        """Start the pre-plan grid (spacings in mm; None: the settings'). Returns the
        number of poses."""
        rt = self._rt
        rt.require_idle("start the pre-plan")
        grid = preplan_grid(
            rt.geom,
            spacing_xy_mm or rt.settings.preplan_spacing_xy_mm,
            spacing_z_mm or rt.settings.preplan_spacing_z_mm,
        )
        if len(grid) < 8:
            raise InputError(f"that spacing gives {len(grid)} poses; the fit needs at least 8")
        rt.motion.enable()
        self.runner = PreplanRunner(
            rt.geom,
            serpentine(grid),
            make_detector(rt.setup.detector),
            n_cameras=rt.n_cameras,
            period_s=rt.period_s,
            max_joint_speed=rt.setup.safety.max_joint_speed,
        )
        # the target stays on its stand, still and in view (the world is idle): the
        # pre-plan's held frames identify its noise
        self._pace(preplan_rate(rt.setup.kind, rt.settings.preplan_speedup_sim))
        return len(grid)

    def _pace(self, rate: float) -> None:
        """The loop's real clock at ``rate`` times real time (a virtual one is as fast
        as it can be already)."""
        clock = self._rt.clock
        if isinstance(clock, WakeClock) and clock.rate != rate:
            clock.pace(rate)

    def cancel(self) -> None:
        if self.runner is None:
            raise ConflictError("no pre-plan is running")
        self.end()

    def progress(self) -> PreplanProgress:
        """The pre-plan's progress now. The loop thread replaces ``runner`` whole and
        ends a pre-plan before it sets the fault of a failed fit, so ``status()`` reads
        this live, as it reads the fault: never a fault beside a pre-plan still running
        (which the last snapshot, a cycle old, could show)."""
        pre = self.runner
        if pre is None:
            # none runs: the loaded pre-plan's samples, done (0/0 only without one)
            n = 0 if self.samples is None else len(self.samples.X)
            return PreplanProgress(False, n, n)
        return PreplanProgress(
            True, pre.index, len(pre.poses), pre.skipped, fitting=self.fitter.pending
        )

    def end(self) -> None:
        """The pre-plan ends (done, cancelled, stopped or faulted): a pending fit of its
        samples is dropped, the target goes back, and the robot comes to rest."""
        self.runner = None
        self.fitter.discard()
        self._rt.show_target(True)
        self._rt.motion.ramping = True
        self._pace(1.0)

    def saved(self) -> list[str]:
        """Saved pre-plan files of this rig, newest first."""
        return self.store.names()

    def load(self, name: str | None) -> str:
        """Use a saved pre-plan (None: the newest of this rig). Returns its name."""
        self._rt.require_idle("load a pre-plan")
        if name is None:
            names = self.store.names()
            if not names:
                raise ConflictError("no saved pre-plan for this rig: run one first")
            name = names[0]
        self.use(self.store.load(name), name)
        return name

    def autoload(self) -> None:
        """At start-up: the newest saved pre-plan of this rig, if it loads."""
        names = self.store.names()
        if not names:
            return
        try:
            self.use(self.store.load(names[0]), names[0])
        except InputError as exc:
            log.warning("saved pre-plan %s not loaded: %s", names[0], exc)

    def use(self, samples: PreplanSamples, name: str) -> None:
        """The controller is built anew from ``samples``; the target is cleared."""
        self.samples = samples
        self.name = name
        self._rt.targets.reset()
        self._rt.controller = self._rt.build_controller()

    def finished(self) -> None:
        """The cycle after the pre-plan's moves are done. Its samples are fitted in the
        worker process (the first such cycle submits the fit) while the robot rests and
        the loop goes on cycling; the cycle that finds the fit ended takes the samples
        on, or faults."""
        rt = self._rt
        runner = self.runner
        assert runner is not None
        if runner.cancelled:
            self.end()
            return
        if not self.fitter.pending:
            self.fitter.submit(runner.log(), rt.rig_id, rt.camera_ids)
            return
        try:
            samples = self.fitter.result()
        except PreplanFitError as exc:
            self.end()
            rt.motion.fault = f"pre-plan failed: {exc}"
            return
        if samples is None:
            return  # still fitting
        self.end()
        self.use(samples, self.store.save(samples))

    def loop_status(self, samples: PreplanSamples) -> dict[str, Any]:
        """The pre-plan's identified loop and the gains the controller derived."""
        loop = samples.loop
        controller = self._rt.controller
        ctrl = controller if isinstance(controller, CSMController) else None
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
