"""Status, diagnostics and the paper's published results."""

from __future__ import annotations

import json
from importlib import resources
from typing import Any

import numpy as np
from fastapi import APIRouter, Request

from app.access import client_role
from app.deps import PublisherDep, RuntimeDep
from app.schemas import Status

router = APIRouter(prefix="/api", tags=["status"])


@router.get("/status", response_model=Status)
def get_status(request: Request, runtime: RuntimeDep) -> dict[str, Any]:
    """State, rig, pre-plan, target, tracking, faults and the caller's role."""
    viser = request.app.state.viser_url
    return {
        **runtime.status(),
        "role": client_role(request),
        "viser": {"url": viser} if viser else None,
    }


@router.get("/diagnostics")
def get_diagnostics(runtime: RuntimeDep, publisher: PublisherDep) -> dict[str, Any]:
    """Control-loop cycle times and per-stream send counts and latencies."""
    cycles = np.asarray(runtime.cycle_ms[-2000:])
    return {
        "cycle_ms": {
            "n": int(cycles.size),
            "median": float(np.median(cycles)) if cycles.size else None,
            "p99": float(np.percentile(cycles, 99)) if cycles.size else None,
        },
        "streams": publisher.stats.summary(),
    }


@router.get("/paper-results")
def get_paper_results() -> dict[str, Any]:
    """The paper's published tables (Loredo et al. 2022, Tables 1–3)."""
    text = resources.files("controller.data").joinpath("paper_results.json").read_text()
    data: dict[str, Any] = json.loads(text)
    return data
