"""Request and response models of the REST API (docs/api.md).

Every request model forbids unknown fields and rejects NaN and Inf (pydantic accepts
them by default); every number is bounded.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from app.settings import ControllerName

__all__ = [
    "ActionResult",
    "ClickTarget",
    "ControlConfig",
    "MarkerTarget",
    "PointTarget",
    "PreplanLoad",
    "PreplanStart",
    "Status",
    "TargetInfo",
    "TargetRequest",
    "Trial",
    "TrialCreated",
    "TrialRequest",
]

FREEHAND_PATHS = Literal[
    "circle", "square", "figure_eight", "lemniscate", "zig_zag", "decreasing_spiral"
]
Pixel = Annotated[float, Field(ge=-1e4, le=1e4, allow_inf_nan=False)]
Millimetre = Annotated[float, Field(ge=-5000, le=5000, allow_inf_nan=False)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class PreplanStart(Strict):
    spacing_xy_mm: float | None = Field(None, ge=10, le=250, description="grid spacing in x, y")
    spacing_z_mm: float | None = Field(None, ge=10, le=225, description="grid spacing in z")


class PreplanLoad(Strict):
    name: str | None = Field(
        None, max_length=200, description="a saved pre-plan's file name (default: newest)"
    )


class ClickTarget(Strict):
    """A click in one camera image, px."""

    camera: int = Field(ge=0, le=7)
    u: Pixel
    v: Pixel


class MarkerTarget(Strict):
    marker: Literal["ring"]


class PointTarget(Strict):
    point_mm: tuple[Millimetre, Millimetre, Millimetre]


TargetRequest = ClickTarget | MarkerTarget | PointTarget


class ControlConfig(Strict):
    """The controller variant and its switches (``GET/PUT /api/config``)."""

    controller: ControllerName = "improved"
    gain: float = Field(5.0, gt=0, le=20, description="k of eq (26)")
    kalman: bool = Field(True, description="Kalman feed-forward of the target velocity")
    exact_jacobian: bool = Field(True, description="improved: SPEC §3 J_csm (false: eq 21)")
    stop_rule: bool = Field(False, description="improved: stop commanding within 1 px")
    ca_filter: bool = Field(True, description="improved: constant-acceleration target filter")
    feedforward_lead_s: float = Field(0.07, ge=0, le=0.5, description="improved: s̈* lead")


class TrialRequest(Strict):
    protocol: Literal["static", "conveyor", "freehand", "current"]
    target_mm: tuple[Millimetre, Millimetre, Millimetre] | None = None
    speed_mm_s: float | None = Field(None, gt=0, le=200)
    path: FREEHAND_PATHS | None = None
    duration_s: float | None = Field(None, gt=0, le=120)


class TrialCreated(BaseModel):
    id: int


class ActionResult(BaseModel):
    ok: bool = True
    detail: str = ""
    data: dict[str, Any] | None = None


# --- responses -----------------------------------------------------------------------------
class CameraInfo(BaseModel):
    id: str
    width: int
    height: int


class RigInfo(BaseModel):
    kind: Literal["sim", "emulator", "hardware"]
    id: str
    period_s: float
    cameras: list[CameraInfo]
    hardware: dict[str, Any] = Field(
        default_factory=dict, description="serial link and camera counters (not on sim)"
    )


class PreplanStatus(BaseModel):
    loaded: bool
    running: bool
    progress: float
    index: int
    total: int
    skipped: int
    n_samples: int
    created: str | None
    name: str | None
    saved: list[str]


class EpipolarLine(BaseModel):
    camera: int
    line: tuple[float, float, float] = Field(description="a·u + b·v + c = 0, a² + b² = 1")


class PendingClick(BaseModel):
    camera: int
    u: float
    v: float
    epipolar: EpipolarLine


class TargetInfo(BaseModel):
    mode: Literal["none", "marker", "pixels"]
    s_star: list[tuple[float, float]] | None = Field(None, description="per camera, px")
    point_mm: tuple[float, float, float] | None = None
    pending: PendingClick | None = None


class TrialInfo(BaseModel):
    id: int
    protocol: str
    elapsed_s: float
    duration_s: float


class ViserInfo(BaseModel):
    url: str


class Status(BaseModel):
    role: Literal["operator", "monitor"]
    state: str
    message: str
    stopped: bool
    fault: str | None
    rig: RigInfo
    viser: ViserInfo | None
    preplan: PreplanStatus
    target: TargetInfo
    tracking: dict[str, bool]
    config: ControlConfig
    trial: TrialInfo | None
    last_trial: dict[str, Any] | None


class Trial(BaseModel):
    id: int
    created: str
    protocol: str
    params: dict[str, Any]
    config: dict[str, Any]
    rig_id: str
    status: str
    message: str
    metrics: dict[str, float | None]
    duration_s: float | None
    n_samples: int
    series: dict[str, list[float | None]] | None = None
