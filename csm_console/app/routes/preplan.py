"""Pre-plan: run the grid, cancel it, load a saved one, read the samples."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, status

from csm_console.app.access import require_control
from csm_console.app.deps import RuntimeDep
from csm_console.app.schemas import ActionResult, PreplanLoad, PreplanStart

router = APIRouter(prefix="/api/preplan", tags=["preplan"])
operator = [Depends(require_control)]  # the operator role and the control lease


@router.post("", status_code=status.HTTP_202_ACCEPTED, dependencies=operator)
def start_preplan(runtime: RuntimeDep, body: PreplanStart | None = None) -> ActionResult:
    """Start the pre-plan grid; progress in status and telemetry."""
    body = body or PreplanStart()
    n = runtime.call(lambda: runtime.preplan.start(body.spacing_xy_mm, body.spacing_z_mm))
    return ActionResult(detail=f"pre-plan started: {n} poses", data={"poses": n})


@router.post("/cancel", dependencies=operator)
def cancel_preplan(runtime: RuntimeDep) -> ActionResult:
    runtime.call(runtime.preplan.cancel)
    return ActionResult(detail="pre-plan cancelled")


@router.post("/load", dependencies=operator)
def load_preplan(runtime: RuntimeDep, body: PreplanLoad | None = None) -> ActionResult:
    """Load a saved pre-plan of this rig (default: the newest)."""
    name = (body or PreplanLoad()).name
    loaded = runtime.call(lambda: runtime.preplan.load(name))
    return ActionResult(detail=f"loaded {loaded}", data={"name": loaded})


@router.get("/samples")
def get_samples(runtime: RuntimeDep) -> dict[str, Any]:
    """The loaded samples (nominal FK of the encoders ↔ the disc in every camera)."""
    samples = runtime.samples
    if samples is None:
        return {"X_mm": [], "uv": [], "created": None, "rig_id": runtime.rig_id}
    return {
        "X_mm": samples.X.round(3).tolist(),
        "uv": samples.uv.round(3).tolist(),
        "created": samples.created,
        "rig_id": samples.rig_id,
    }
