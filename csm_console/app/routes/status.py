"""Status, diagnostics and the paper's published results."""

from __future__ import annotations

import json
from importlib import resources
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Query, Request

from csm_console.app.access import ControlLease, LeaseHeader, client_role
from csm_console.app.deps import PublisherDep, RecorderDep, RuntimeDep
from csm_console.app.schemas import ControlInfo, Status, ViserInfo

router = APIRouter(prefix="/api", tags=["status"])


@router.get("/status", response_model=Status)
def get_status(request: Request, runtime: RuntimeDep, lease_token: LeaseHeader = None) -> Status:
    """State, rig, pre-plan, target, tracking, faults, the actions allowed now, the
    caller's role and who holds the control lease (``you``: the caller's ``X-CSM-Lease``
    is the live lease)."""
    viser = request.app.state.viser_url
    lease: ControlLease = request.app.state.lease
    status = runtime.status(
        role=client_role(request),
        control=ControlInfo.model_validate(lease.status(lease_token)),
        viser=ViserInfo(url=viser) if viser else None,
    )
    return status.model_copy(update={"recording": _recording(request)})


def _stats(values: list[float]) -> dict[str, float | int | None]:
    arr = np.asarray(values)
    if not arr.size:
        return {"n": 0, "median": None, "p99": None, "max": None}
    return {
        "n": int(arr.size),
        "median": float(np.median(arr)),
        "p99": float(np.percentile(arr, 99)),
        "max": float(arr.max()),
    }


def _recording(request: Request) -> dict[str, object]:
    recorder = getattr(request.app.state, "recorder", None)
    if recorder is None:
        return {"enabled": False, "free": False}
    state: dict[str, object] = recorder.state()
    return state


@router.get("/diagnostics")
def get_diagnostics(
    runtime: RuntimeDep,
    publisher: PublisherDep,
    recorder: RecorderDep,
    last: Annotated[int, Query(ge=1, le=5000, description="cycles to summarise")] = 1000,
) -> dict[str, Any]:
    """Control-loop timing over the last cycles (controller compute, and the loop
    thread's whole busy time: render, detect, control, publish), ms; per-stream send
    counts and capture-to-send latencies."""
    return {
        "cycle_ms": _stats(runtime.cycle.cycle_ms[-last:]),
        "loop_busy_ms": _stats(runtime.cycle.loop_ms[-last:]),
        "streams": publisher.stats.summary(),
        "recorder": None if recorder is None else recorder.state(),
    }


@router.get("/paper-results")
def get_paper_results() -> dict[str, Any]:
    """The paper's published tables (Loredo et al. 2022, Tables 1–3)."""
    text = (
        resources.files("csm_console.controller.study.data")
        .joinpath("paper_results.json")
        .read_text()
    )
    data: dict[str, Any] = json.loads(text)
    return data
