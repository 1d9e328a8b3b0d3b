"""The pendant's bring-up: jog, the drives' switch and homing (lease-gated; every
command goes through the supervisor: csm_console.app.runtime.jog_part)."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from csm_console.app.access import require_control, require_operator
from csm_console.app.deps import RuntimeDep
from csm_console.app.schemas import ActionResult, DrivesRequest, JogRequest

router = APIRouter(prefix="/api", tags=["jog"])
operator = [Depends(require_control)]  # the operator role and the control lease


@router.post("/jog", dependencies=operator)
def jog(body: JogRequest, runtime: RuntimeDep) -> ActionResult:
    """Start or refresh a jog: the page sends it every 100 ms while its button is held;
    without a refresh for 0.25 s the jog ends and the robot ramps to rest. 409 while
    tracking, a trial, a pre-plan or homing runs, with the drives off, after a stop or a
    fault, or at the soft limit that way."""
    held = runtime.call(lambda: runtime.jog.jog(body.axis, body.direction, body.speed))
    return ActionResult(
        detail=f"jogging {held.axis} {'+' if held.direction > 0 else '-'}",
        data={
            "axis": held.axis,
            "direction": held.direction,
            "speed": held.speed,
            "unit": held.unit,
            "refresh_s": held.expires_at - runtime.rig.t,
        },
    )


@router.post("/jog/stop", dependencies=[Depends(require_operator)])
def jog_stop(runtime: RuntimeDep) -> ActionResult:
    """End the held jog (the robot ramps to rest; not latched). Like STOP, any operator
    may end a jog, with or without the lease, and it is never rate limited."""
    held = runtime.call(runtime.jog.release)
    return ActionResult(detail="jog released: ramping to rest" if held else "no jog was held")


@router.post("/drives", dependencies=operator)
def drives(body: DrivesRequest, runtime: RuntimeDep) -> ActionResult:
    """Enable or disable the drives. Disabling while the robot moves is a STOP (latched):
    it ramps to rest, then the drives are disabled."""
    return ActionResult(detail=runtime.call(lambda: runtime.jog.set_drives(body.enabled)))


@router.post("/home", dependencies=operator)
def home(runtime: RuntimeDep) -> ActionResult:
    """Home the joints to their endstops, on a rig whose drives home themselves (the
    serial firmware's HOME); 409 on the others, and when the drives refuse (off, moving,
    a firmware without the HOME capability), with the reason."""
    return ActionResult(detail=runtime.call(runtime.jog.home))
