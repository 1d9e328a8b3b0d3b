"""The runtime's slow-changing state as ``GET /api/status`` sends it, read from its
parts (on any thread: single attributes, each replaced whole by the loop thread)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from csm_console.app.runtime.actions import ACTIONS, refusals
from csm_console.app.runtime.noise import filter_status, noise_status
from csm_console.app.schemas import (
    CameraInfo,
    ControlInfo,
    JogStatus,
    LoopStatus,
    NoiseStatus,
    PreplanStatus,
    RigInfo,
    Status,
    StopReasonInfo,
    TargetFilterStatus,
    TargetInfo,
    TrialInfo,
    ViserInfo,
)

if TYPE_CHECKING:  # built from the runtime, which it does not import
    from csm_console.app.runtime.core import Runtime

__all__ = ["build_status"]


def build_status(
    rt: Runtime,
    *,
    role: Literal["operator", "monitor"] = "operator",
    control: ControlInfo | None = None,
    viser: ViserInfo | None = None,
) -> Status:
    """The status of ``rt`` (the route gives the caller's role, the control lease and
    the 3D view's address)."""
    snap = rt.snapshot
    w, h = rt.setup.image_size
    motion, preplan = rt.motion, rt.preplan
    # the fault before the pre-plan: a failed fit ends the pre-plan, then faults
    fault = motion.fault
    pre = preplan.progress()  # live, as the fault is: see PreplanPart.progress
    samples = preplan.samples
    target = rt.targets.target
    proposed = rt.targets.proposed_mm
    trials = rt.trials.life  # live, not the last snapshot's: see TrialLife
    run = trials.running.progress() if trials.running is not None else None
    refused = refusals(rt.action_state())
    # the filter the cycle steps: read live (a float and an array, replaced whole)
    target_filter = filter_status(rt.controller, motion.tracking, samples)
    return Status(
        role=role,
        control=control
        or ControlInfo(holder=None, you=False, since=None, timeout_s=0.0, events=[]),
        viser=viser,
        state=snap.state if snap else "starting",
        message=snap.message if snap else "the control loop is starting",
        stopped=motion.stopped,
        stop_reason=None
        if motion.stop_reason is None
        else StopReasonInfo.model_validate(motion.stop_reason.to_json()),
        fault=fault,
        rig=RigInfo(
            kind=rt.setup.kind,
            hardware=rt.setup.status(),
            id=rt.rig_id,
            period_s=rt.period_s,
            cameras=[CameraInfo(id=cid, width=w, height=h) for cid in rt.camera_ids],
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
            name=preplan.name,
            saved=preplan.saved(),
            loop=None
            if samples is None
            else LoopStatus.model_validate(preplan.loop_status(samples)),
            noise=None if samples is None else NoiseStatus.model_validate(noise_status(samples)),
        ),
        target=TargetInfo.model_validate(
            {
                **target.to_json(),
                "proposed_mm": None if proposed is None else proposed.round(1).tolist(),
            }
        ),
        tracking={"active": motion.tracking},
        target_filter=None if target_filter is None else TargetFilterStatus(**target_filter),
        config=rt.control,
        trial=None if run is None else TrialInfo.model_validate(run.to_json()),
        last_trial=None if trials.last is None else vars(trials.last).copy(),
        allowed=[a for a in ACTIONS if a not in refused],
        refused=refused,
        storage=rt.trials.storage_status(),
        jog=JogStatus.model_validate(rt.jog.status()),
    )
