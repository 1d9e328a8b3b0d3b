"""Trials: run a protocol, list, read, export and delete the records."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Path, status
from fastapi.responses import StreamingResponse

from app.access import require_control
from app.deps import RuntimeDep
from app.schemas import ActionResult, Trial, TrialCreated, TrialRequest

router = APIRouter(prefix="/api/trials", tags=["trials"])
operator = [Depends(require_control)]  # the operator role and the control lease
# SQLite integers are 64-bit: a larger id is a 422, not an overflow
TrialId = Annotated[int, Path(ge=1, le=2**53, description="a trial's id")]


@router.post(
    "", status_code=status.HTTP_202_ACCEPTED, response_model=TrialCreated, dependencies=operator
)
def start_trial(body: TrialRequest, runtime: RuntimeDep) -> TrialCreated:
    """Run a protocol trial (static, conveyor, freehand, or the current target)."""
    return TrialCreated(id=runtime.call(lambda: runtime.start_trial(body)))


@router.post("/cancel", dependencies=operator)
def cancel_trial(runtime: RuntimeDep) -> ActionResult:
    runtime.call(runtime.cancel_trial)
    return ActionResult(detail="trial cancelled (kept, marked cancelled)")


@router.get("", response_model=list[Trial])
def list_trials(runtime: RuntimeDep) -> list[dict[str, Any]]:
    return runtime.store.list_trials()


def _trial_or_404(runtime: RuntimeDep, trial_id: int) -> dict[str, Any]:
    trial = runtime.store.get_trial(trial_id)
    if trial is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no trial {trial_id}")
    return trial


@router.get("/{trial_id}.csv", response_class=StreamingResponse)
def trial_csv(trial_id: TrialId, runtime: RuntimeDep) -> StreamingResponse:
    """Every recorded cycle of the trial as CSV."""
    _trial_or_404(runtime, trial_id)
    lines: Iterator[str] = runtime.store.csv(trial_id, runtime.n_cameras)
    return StreamingResponse(
        lines,
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="trial-{trial_id}.csv"'},
    )


@router.get("/{trial_id}", response_model=Trial)
def get_trial(trial_id: TrialId, runtime: RuntimeDep) -> dict[str, Any]:
    trial = _trial_or_404(runtime, trial_id)
    return {**trial, "series": runtime.store.series(trial_id)}


@router.delete("/{trial_id}", dependencies=operator)
def delete_trial(trial_id: TrialId, runtime: RuntimeDep) -> ActionResult:
    try:
        found = runtime.store.delete(trial_id)
    except RuntimeError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    if not found:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no trial {trial_id}")
    return ActionResult(detail=f"trial {trial_id} deleted")
