"""The control lease: acquire (or take over), heartbeat, release (app/access.py)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Request, status

from app.access import ControlLease, LeaseHeader, LeaseHeldError, require_operator
from app.schemas import ActionResult, LeaseGranted, LeaseRequest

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
def release(lease: LeaseDep, lease_token: LeaseHeader = None) -> ActionResult:
    """Give the lease up (the robot is not stopped: stop it first if it moves)."""
    holder = lease.release(lease_token)
    if holder is None:
        raise _lost(lease, lease_token)
    return ActionResult(detail=f"control released by {holder!r}")
