"""Recording free tracking to MCAP (trials are always recorded), and the recorder's state."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, status

from csm_console.app.access import require_control
from csm_console.app.deps import RecorderDep
from csm_console.app.schemas import RecordRequest

router = APIRouter(prefix="/api/recording", tags=["recording"])


@router.get("")
def get_recording(recorder: RecorderDep) -> dict[str, object]:
    """Whether free tracking is recorded, the file being written, drops and MB/min."""
    if recorder is None:
        return {"enabled": False, "free": False}
    return recorder.state()


@router.post("", dependencies=[Depends(require_control)])
def set_recording(body: RecordRequest, recorder: RecorderDep) -> dict[str, object]:
    """The Record button: start or stop recording free tracking (the operator in
    control decides what is recorded)."""
    if recorder is None:
        raise HTTPException(status.HTTP_409_CONFLICT, "recording is off (record_trials)")
    recorder.free = body.on
    return recorder.state()
