"""Trials: run a protocol, list, read, export and delete the records."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Path, Request, status
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse

from csm_console.app.access import require_control
from csm_console.app.deps import RecorderDep, RuntimeDep
from csm_console.app.recorder import Recorder
from csm_console.app.replay_servers import ReplayServers
from csm_console.app.schemas import ActionResult, Trial, TrialCreated, TrialRequest
from csm_console.app.store import StoreUnavailableError
from csm_console.app.store_exports import table_csv, table_parquet

router = APIRouter(prefix="/api/trials", tags=["trials"])
operator = [Depends(require_control)]  # the operator role and the control lease
# SQLite integers are 64-bit: a larger id is a 422, not an overflow
TrialId = Annotated[int, Path(ge=1, le=2**53, description="a trial's id")]


@router.post(
    "", status_code=status.HTTP_202_ACCEPTED, response_model=TrialCreated, dependencies=operator
)
def start_trial(body: TrialRequest, runtime: RuntimeDep) -> TrialCreated:
    """Run a protocol trial (static, conveyor, freehand, or the current target). 409 if
    it could not be stored: the disk's free space below ``storage_refuse_free_mb``, or
    the trial store not committing a write (checked here, before the 202)."""
    runtime.trials.check_storage()
    return TrialCreated(id=runtime.call(lambda: runtime.trials.start(body)))


@router.post("/cancel", dependencies=operator)
def cancel_trial(runtime: RuntimeDep) -> ActionResult:
    runtime.call(runtime.trials.cancel)
    return ActionResult(detail="trial cancelled (kept, marked cancelled)")


@router.get("", response_model=list[Trial])
def list_trials(runtime: RuntimeDep, recorder: RecorderDep) -> list[dict[str, Any]]:
    return [{**t, **_recording(recorder, t["id"])} for t in runtime.store.list_trials()]


def _recording(recorder: Recorder | None, trial_id: int) -> dict[str, Any]:
    """A trial's ``recording`` (it reads: download and replay offered) and
    ``recording_state`` (csm_console.app.mcap_files.inspect; None without a recording)."""
    state = recorder.trial_state(trial_id) if recorder is not None else None
    return {"recording": state not in (None, "unreadable"), "recording_state": state}


PARQUET = "application/vnd.apache.parquet"


@router.get(
    ".csv",
    response_class=Response,
    responses={200: {"content": {"text/csv": {}}, "description": "one row per trial"}},
)
def trials_csv(runtime: RuntimeDep) -> Response:
    """Every trial as one CSV row: protocol, controller, every config field, rig id,
    seed, metrics, start time (columns in docs/api.md)."""
    return Response(
        table_csv(runtime.store.trial_table()),
        media_type="text/csv",
        headers={"Content-Disposition": 'attachment; filename="trials.csv"'},
    )


@router.get(
    ".parquet",
    response_class=Response,
    responses={200: {"content": {PARQUET: {}}, "description": "one row per trial"}},
)
def trials_parquet(runtime: RuntimeDep) -> Response:
    """The table of ``GET /api/trials.csv`` as Parquet (typed columns, nulls)."""
    return Response(
        table_parquet(runtime.store.trial_table()),
        media_type=PARQUET,
        headers={"Content-Disposition": 'attachment; filename="trials.parquet"'},
    )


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


@router.get("/{trial_id}.json", response_class=JSONResponse)
def trial_sidecar(trial_id: TrialId, runtime: RuntimeDep) -> JSONResponse:
    """The CSV's sidecar: the trial's controller, configuration, protocol, seed, rig,
    metrics and what each CSV column means."""
    meta = runtime.store.sidecar(trial_id, runtime.n_cameras)
    if meta is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no trial {trial_id}")
    return JSONResponse(
        meta, headers={"Content-Disposition": f'attachment; filename="trial-{trial_id}.json"'}
    )


MCAP = "application/x-mcap"


@router.get(
    "/{trial_id}.mcap",
    response_class=FileResponse,
    responses={200: {"content": {MCAP: {}}, "description": "the trial's MCAP recording"}},
)
def trial_mcap(trial_id: TrialId, runtime: RuntimeDep, recorder: RecorderDep) -> FileResponse:
    """The trial's recording (camera frames, detections, joints, errors; docs/api.md),
    once the trial has ended; 404 if it was not recorded or was deleted by the size cap."""
    _trial_or_404(runtime, trial_id)
    path = recorder.trial_file(trial_id) if recorder is not None else None
    if path is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"trial {trial_id} has no recording")
    return FileResponse(path, media_type=MCAP, filename=path.name)


@router.post("/{trial_id}/replay", dependencies=operator)
def replay_trial(
    trial_id: TrialId, request: Request, runtime: RuntimeDep, recorder: RecorderDep
) -> dict[str, str]:
    """Serve the trial's recording read-only in a ``csm-console replay`` process (one at
    a time); its URL. The replay opens no rig: nothing there can move a robot."""
    _trial_or_404(runtime, trial_id)
    path = recorder.trial_file(trial_id) if recorder is not None else None
    if path is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"trial {trial_id} has no recording")
    servers: ReplayServers = request.app.state.replays
    try:
        port = servers.open(path)
    except ValueError as exc:  # the file does not play (csm_console.tools.replay.Recording.load)
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, str(exc)) from None
    except TimeoutError as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from None
    host = request.url.hostname or "127.0.0.1"
    host = f"[{host}]" if ":" in host else host
    return {"url": f"{request.url.scheme}://{host}:{port}/"}


@router.get("/{trial_id}", response_model=Trial)
def get_trial(trial_id: TrialId, runtime: RuntimeDep, recorder: RecorderDep) -> dict[str, Any]:
    trial = _trial_or_404(runtime, trial_id)
    return {**trial, **_recording(recorder, trial_id), "series": runtime.store.series(trial_id)}


@router.delete("/{trial_id}", dependencies=operator)
def delete_trial(trial_id: TrialId, runtime: RuntimeDep, recorder: RecorderDep) -> ActionResult:
    """Delete a trial that is not running: its record, samples and recording. 503 if the
    store could not delete it (its error; within 3 s)."""
    try:
        found = runtime.store.delete(trial_id)
    except StoreUnavailableError as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from None
    except RuntimeError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    if not found:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no trial {trial_id}")
    if recorder is None:
        return ActionResult(detail=f"trial {trial_id} deleted")
    try:
        recorded = recorder.delete_trial(trial_id)
    except OSError as exc:
        return ActionResult(detail=f"trial {trial_id} deleted, but not its recording: {exc}")
    return ActionResult(
        detail=f"trial {trial_id} deleted{' with its recording' if recorded else ''}"
    )
