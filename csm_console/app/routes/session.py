"""The control lease: acquire (or take over), heartbeat, release (csm_console/app/access.py)."""

from __future__ import annotations

import logging
from datetime import UTC, datetime
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Request, status

from csm_console.app.access import ControlLease, LeaseHeader, LeaseHeldError, require_operator
from csm_console.app.deps import RuntimeDep
from csm_console.app.runtime import ConflictError
from csm_console.app.schemas import ActionResult, LeaseGranted, LeaseRequest
from csm_console.app.snapshot import StopReason

log = logging.getLogger(__name__)

router = APIRouter(
    prefix="/api/session", tags=["session"], dependencies=[Depends(require_operator)]
)


def get_lease(request: Request) -> ControlLease:
    lease: ControlLease = request.app.state.lease
    return lease


LeaseDep = Annotated[ControlLease, Depends(get_lease)]


def _lost(lease: ControlLease, token: str | None) -> HTTPException:
    return HTTPException(
        status.HTTP_409_CONFLICT, lease.refusal(token), headers={"X-CSM-Control": "lost"}
    )


@router.post("/lease", response_model=LeaseGranted)
def acquire(body: LeaseRequest, lease: LeaseDep) -> LeaseGranted:
    """Acquire the control lease; 409 naming the holder while another operator's lease
    is live, unless ``takeover`` (the old lease is revoked and the takeover logged)."""
    try:
        grant = lease.acquire(body.name, takeover=body.takeover)
    except LeaseHeldError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    return LeaseGranted(lease=grant.lease, holder=grant.holder, timeout_s=grant.timeout_s)


@router.post("/heartbeat", response_model=LeaseGranted)
def heartbeat(lease: LeaseDep, lease_token: LeaseHeader = None) -> LeaseGranted:
    """Extend the lease by ``timeout_s``; 409 once it is lost (taken over or expired)."""
    grant = lease.heartbeat(lease_token)
    if grant is None:
        raise _lost(lease, lease_token)
    return LeaseGranted(lease=grant.lease, holder=grant.holder, timeout_s=grant.timeout_s)


@router.delete("/lease")
def release(lease: LeaseDep, runtime: RuntimeDep, lease_token: LeaseHeader = None) -> ActionResult:
    """Give the lease up. If the robot is moving (tracking, a trial, a pre-plan) it is
    halted, latched, as when a lease expires: nobody would be left in control of it (a
    page gives its lease up when it closes)."""
    holder = lease.release(lease_token)
    if holder is None:
        raise _lost(lease, lease_token)
    at = datetime.now(UTC).isoformat(timespec="seconds")
    reason = StopReason("lease_released", at, holder=holder)
    try:
        halted = runtime.call(lambda: runtime.motion.halt_if_moving(reason))
    except (ConflictError, TimeoutError) as exc:  # no loop running: nothing moves it
        log.error("checking for motion after the lease was given up failed: %s", exc)
        halted = False
    if halted:
        log.warning("control lease of %r given up while the robot moved: halted it", holder)
        return ActionResult(detail=f"control released by {holder!r}; the robot was halted")
    return ActionResult(detail=f"control released by {holder!r}")
