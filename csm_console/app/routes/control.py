"""Target, tracking, stop/reset and the controller settings."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import numpy as np
from fastapi import APIRouter, Depends, Request

from csm_console.app.access import LeaseHeader, require_control, require_operator
from csm_console.app.control_schemas import ControlConfig, ControllerInfo, controller_infos
from csm_console.app.deps import RuntimeDep
from csm_console.app.schemas import (
    ActionResult,
    ClickTarget,
    MarkerTarget,
    TargetInfo,
    TargetRequest,
)
from csm_console.app.snapshot import StopReason

router = APIRouter(prefix="/api", tags=["control"])
operator = [Depends(require_control)]  # the operator role and the control lease


@router.post("/target", response_model=TargetInfo, dependencies=operator)
def set_target(body: TargetRequest, runtime: RuntimeDep) -> dict[str, Any]:
    """A click in one camera, then in another (the first gives its epipolar line in every
    other camera), the ring marker, or a 3D point."""
    if isinstance(body, ClickTarget):
        target = runtime.call(lambda: runtime.targets.click(body.camera, body.u, body.v))
    elif isinstance(body, MarkerTarget):
        target = runtime.call(runtime.targets.track_ring)
    else:
        point = np.asarray(body.point_mm, dtype=np.float64)
        target = runtime.call(lambda: runtime.targets.set_point(point))
    return target.to_json()


@router.delete("/target", response_model=TargetInfo, dependencies=operator)
def clear_target(runtime: RuntimeDep) -> dict[str, Any]:
    return runtime.call(runtime.targets.clear).to_json()


@router.post("/tracking/start", dependencies=operator)
def start_tracking(runtime: RuntimeDep) -> ActionResult:
    runtime.call(runtime.motion.start_tracking)
    return ActionResult(detail="tracking")


@router.post("/tracking/stop", dependencies=operator)
def stop_tracking(runtime: RuntimeDep) -> ActionResult:
    runtime.call(runtime.motion.stop_tracking)
    return ActionResult(detail="tracking stopped: decelerating to rest")


@router.post("/stop", dependencies=[Depends(require_operator)])
def stop(request: Request, runtime: RuntimeDep, lease_token: LeaseHeader = None) -> ActionResult:
    """Category-1 stop (decelerate, then disable), latched until reset. Not a certified
    emergency stop. Any operator may stop, with or without the control lease; monitors
    are read-only: they cannot stop."""
    control = request.app.state.lease.status(lease_token)
    at = datetime.now(UTC).isoformat(timespec="seconds")
    reason = StopReason("operator", at, holder=control["holder"] if control["you"] else None)
    runtime.call(lambda: runtime.motion.stop(reason))
    return ActionResult(detail="stopping: decelerating, then disabled until reset")


@router.post("/reset", dependencies=operator)
def reset(runtime: RuntimeDep) -> ActionResult:
    """Clear the stop latch and faults; does not move and does not start."""
    runtime.call(runtime.motion.reset)
    return ActionResult(detail="reset: enabled, not moving; start tracking again to move")


@router.get("/controllers", response_model=list[ControllerInfo])
def list_controllers() -> list[ControllerInfo]:
    """The registered controllers, their options and their switches: what the page's
    controller settings offer (``PUT /api/config`` takes them)."""
    return controller_infos()


@router.get("/config", response_model=ControlConfig)
def get_config(runtime: RuntimeDep) -> ControlConfig:
    return runtime.control


@router.put("/config", response_model=ControlConfig, dependencies=operator)
def put_config(body: ControlConfig, runtime: RuntimeDep) -> ControlConfig:
    """Replace the controller settings (refused while the robot is busy)."""
    return runtime.call(lambda: runtime.set_config(body))
