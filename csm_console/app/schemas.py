"""Request and response models of the REST API (docs/api.md).

Every request model is strict (docs/security.md): unknown fields, NaN and Inf refused
(pydantic accepts them by default), no coercion (``"camera": "0"``, ``"gain": "4"``,
``"kalman": "yes"`` and ``"camera": true`` are 422s, as a JSON number where a whole
number is meant, ``2.0``, is), every number bounded on both sides and every name
printable (no control or format characters such as U+202E).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    Discriminator,
    Field,
    Tag,
)
from pydantic import Strict as StrictType

from csm_console.app import devices
from csm_console.app.control_schemas import ControlConfig, Strict

__all__ = [
    "ActionResult",
    "ClickTarget",
    "ControlInfo",
    "DrivesRequest",
    "JogRequest",
    "JogStatus",
    "LeaseGranted",
    "LeaseRequest",
    "MarkerTarget",
    "PointTarget",
    "PreplanLoad",
    "PreplanStart",
    "RecordRequest",
    "ReplayControl",
    "Status",
    "StorageInfo",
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
# strict inside a lax tuple: JSON has no tuples, so a point's array is taken as one
# (Strict(False)), and each coordinate must be a JSON number
Millimetre = Annotated[float, StrictType(), Field(ge=-5000, le=5000, allow_inf_nan=False)]
Point_mm = Annotated[tuple[Millimetre, Millimetre, Millimetre], StrictType(False)]


def printable(text: str) -> str:
    """``text`` unless it holds a character that is not printable (``str.isprintable``:
    control and format characters such as U+202E, line and paragraph separators) or is
    blank.

    Raises:
        ValueError: it does (pydantic makes it a 422).
    """
    if not text.strip():
        raise ValueError("must not be blank")
    bad = next((c for c in text if not c.isprintable()), None)
    if bad is not None:
        raise ValueError(f"must be printable: U+{ord(bad):04X} is not")
    return text


PrintableName = Annotated[str, AfterValidator(printable)]


class PreplanStart(Strict):
    spacing_xy_mm: float | None = Field(None, ge=10, le=250, description="grid spacing in x, y")
    spacing_z_mm: float | None = Field(None, ge=10, le=225, description="grid spacing in z")


class PreplanLoad(Strict):
    name: str | None = Field(
        None,
        max_length=200,
        pattern=r"^[\w.-]+\.json$",
        description="a saved pre-plan's file name (default: newest)",
    )


def _unit_direction(value: int) -> int:
    if value == 0:
        raise ValueError("must be +1 or -1")
    return value


class JogRequest(Strict):
    """Start or refresh a jog (``POST /api/jog``): the page sends it every 100 ms while the
    button is held; without a refresh for 0.25 s the jog ends."""

    axis: Literal["joint0", "joint1", "joint2", "x", "y", "z"] = Field(
        description="a joint, or an axis of the nominal model's base frame"
    )
    # a whole JSON number (strict int: not true, not 1.0), and not 0
    direction: Annotated[int, AfterValidator(_unit_direction)] = Field(
        description="+1 or -1", ge=-1, le=1
    )
    speed: float | None = Field(
        None,
        gt=0,
        le=1000,
        description="rad/s for a joint, mm/s for x / y / z (null: the default); capped at "
        "the jog's ceiling (GET /api/status: jog.max_joint_speed_rad_s, max_speed_mm_s)",
    )


class DrivesRequest(Strict):
    enabled: bool = Field(description="true: enable the drives; false: disable them")


class LeaseRequest(Strict):
    """``POST /api/session/lease``."""

    name: PrintableName = Field(
        min_length=1,
        max_length=40,
        description="who asks, for the log and the other consoles (e.g. 'browser 3f2a'); "
        "printable characters only",
    )
    takeover: bool = Field(False, description="revoke another operator's live lease")


class ClickTarget(Strict):
    """A click in one camera image, px."""

    camera: int = Field(ge=0, le=7)
    u: Pixel
    v: Pixel


class MarkerTarget(Strict):
    marker: Literal["ring"]


class PointTarget(Strict):
    point_mm: Point_mm


def _target_kind(body: Any) -> str | None:
    """Which target a request names, by its key (a 422 then lists that kind's errors
    only, not every kind's)."""
    if isinstance(body, dict):
        return next((k for k in ("camera", "marker", "point_mm") if k in body), None)
    return None


TargetRequest = Annotated[
    Annotated[ClickTarget, Tag("camera")]
    | Annotated[MarkerTarget, Tag("marker")]
    | Annotated[PointTarget, Tag("point_mm")],
    Discriminator(
        _target_kind,
        custom_error_type="target_kind",
        custom_error_message="a target is a click (camera, u, v), a marker or a point_mm",
    ),
]


class TrialRequest(Strict):
    protocol: Literal["static", "conveyor", "freehand", "current"]
    target_mm: Point_mm | None = None
    speed_mm_s: float | None = Field(None, ge=1, le=200, description="conveyor, mm/s")
    path: FREEHAND_PATHS | None = None
    duration_s: float | None = Field(None, ge=0.1, le=120, description="s")
    seed: int | None = Field(
        None, ge=0, lt=2**31, description="the trial seed (the bench's); default: drawn"
    )


class RecordRequest(Strict):
    """``POST /api/recording``."""

    on: bool = Field(description="record the cycles outside trials (free tracking) too")


class ReplayControl(Strict):
    """``POST /api/replay`` of a replay server (``csm-console replay``)."""

    index: int | None = Field(None, ge=0, lt=2**53, description="go to this cycle")
    playing: bool | None = None
    speed: float | None = Field(
        None, ge=1 / 16, le=16, allow_inf_nan=False, description="× real time"
    )


class LeaseGranted(BaseModel):
    lease: str = Field(description="the token to send in X-CSM-Lease")
    holder: str
    timeout_s: float = Field(description="heartbeat at least this often (best: every 1 s)")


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


# the rig's device counters: each registered driver's status model
# (csm_console.app.devices.hardware_status_type); to the type checker, a dict
if TYPE_CHECKING:
    HardwareStatus = dict[str, Any]
else:
    HardwareStatus = devices.hardware_status_type()


class RigInfo(BaseModel):
    kind: Literal["sim", "emulator", "hardware"]
    id: str
    period_s: float
    cameras: list[CameraInfo]
    hardware: HardwareStatus = Field(
        default_factory=dict,
        description="the robot driver's counters under its kind, the emulator's and the "
        "cameras' (not on sim)",
    )


class JointLoopStatus(BaseModel):
    """One joint's identified servo (each value with its 1-σ)."""

    delay_ms: float
    delay_sigma_ms: float
    tau_ms: float
    tau_sigma_ms: float
    max_speed_rad_s: float
    max_speed_sigma_rad_s: float
    speed_limited: bool
    max_accel_rad_s2: float
    max_accel_sigma_rad_s2: float
    accel_limited: bool


class LoopStatus(BaseModel):
    """The loop identified by the loaded pre-plan, and the gains the controller took."""

    identified: bool
    note: str = Field(description="why the loop is not identified ('' when it is)")
    joints: list[JointLoopStatus]
    camera_latency_ms: float | None
    camera_latency_sigma_ms: float | None
    gain_k: float | None = Field(description="the controller's proportional gain, 1/s")
    gain_k_i: float | None = Field(description="its integral gain, 1/s²")
    feedforward_lead_ms: float | None
    controller_loop: Literal["identified", "nominal"] | None = Field(
        description="the loop the controller models: the one identified here, or the nominal"
        " one it assumes (the paper's method, or improved with `identify` off)"
    )
    planner_max_speed_rad_s: float | None = Field(
        description="the joint-speed limit the intercept planner plans within, rad/s (the"
        " lowest the joints reached, at most the rated one); None without a planner"
    )
    planner_max_accel_rad_s2: float | None = Field(
        description="its joint-acceleration limit, rad/s²: a margin under the identified one"
        " (the drives' rated one where the steps did not reach theirs), at most the rated one"
    )


class MarkerNoiseStatus(BaseModel):
    """One camera's identified noise of one marker
    (``csm_console.controller.math.noise.MarkerNoise``)."""

    sigma_px: float = Field(description="the centroid's noise, 1σ per image axis, px")
    area_px: float = Field(description="the marker's median apparent area over the poses, px²")
    size_exponent: float | None = Field(
        description="β of σ ∝ area^β over the poses (null: too few poses or sizes to fit it)"
    )
    poses: int = Field(description="how many held poses it comes from")


class CameraNoiseStatus(BaseModel):
    camera: int
    id: str
    disc: MarkerNoiseStatus = Field(description="the end-effector disc")
    ring: MarkerNoiseStatus | None = Field(
        description="the target ring; null: it was not in view (and still) during the holds"
    )


class NoiseStatus(BaseModel):
    """The markers' noise the pre-plan identified from the frames it held still."""

    identified: bool
    note: str = Field(description="why it is not identified ('' when it is)")
    frames: int | None = Field(description="frames held still per pose")
    cameras: list[CameraNoiseStatus]


class TargetFilterStatus(BaseModel):
    """The CSM controller's target filter: its measurement and process noise."""

    noise_source: Literal["identified", "configured"] = Field(
        description="identified: the ring's noise the pre-plan identified; configured: the"
        " controller configuration's (no identified ring noise in every camera, or the"
        " controller does not take it: the paper's method)"
    )
    noise_note: str = Field(
        description="why the noise is the configured one ('' when identified), e.g. 'the"
        " pre-plan saw the ring still in no held frame of camera 0, 1'"
    )
    measurement_noise_px: list[float] = Field(
        description="1σ per image coordinate [u¹ v¹ u² v² …], px"
    )
    process_noise: float = Field(
        description="the smooth motion's process noise now (moved online by the consistency"
        " test of the innovations where adapt is on), in process_noise_unit"
    )
    process_noise_configured: float = Field(description="the configured one it starts from")
    process_noise_unit: str = Field(description="px²/s⁴ (cv), px²/s⁶ (ca), px²/s⁸ (cj)")
    model: Literal["cv", "ca", "cj"]
    adapt: bool = Field(description="the process noise is adapted online")
    tracking: bool = Field(description="the controller servos now (the filter is in use)")


class PreplanStatus(BaseModel):
    loop: LoopStatus | None = Field(None, description="None until a pre-plan is loaded")
    noise: NoiseStatus | None = Field(None, description="None until a pre-plan is loaded")
    loaded: bool
    running: bool
    progress: float
    index: int
    total: int
    skipped: int
    fitting: bool = Field(
        False, description="the moves are done and the samples are being fitted (about 1 s)"
    )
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
    epipolar: list[EpipolarLine] = Field(description="the click's line in every other camera")


class TargetInfo(BaseModel):
    mode: Literal["none", "marker", "pixels"]
    s_star: list[tuple[float, float]] | None = Field(None, description="per camera, px")
    point_mm: tuple[float, float, float] | None = None
    pending: PendingClick | None = None
    proposed_mm: tuple[float, float, float] | None = Field(
        None, description="a target proposed in the 3D view, not applied (status only)"
    )


class TrialInfo(BaseModel):
    id: int
    protocol: str
    elapsed_s: float
    duration_s: float
    phase: Literal["homing", "running"] = Field(
        "running", description="homing: the robot moves to the protocol's start pose first"
    )


class ViserInfo(BaseModel):
    url: str


class LeaseEventInfo(BaseModel):
    at: str = Field(description="UTC, ISO 8601")
    kind: Literal["acquired", "released", "takeover", "expired"]
    holder: str
    previous: str | None = Field(None, description="takeover: whose lease was revoked")


class LeaseEndInfo(BaseModel):
    kind: Literal["released", "takeover", "expired"]
    at: str = Field(description="UTC, ISO 8601")
    holder: str = Field(description="whose lease it was")
    by: str | None = Field(description="takeover: who took control")
    timeout_s: float | None = Field(description="expired: the lease timeout that ran out, s")


class ControlInfo(BaseModel):
    holder: str | None = Field(description="who holds the control lease (null: nobody)")
    you: bool = Field(description="the X-CSM-Lease header of this request is the live lease")
    since: str | None
    timeout_s: float
    ended: LeaseEndInfo | None = Field(
        None, description="how the lease in this request's X-CSM-Lease ended, if it did"
    )
    events: list[LeaseEventInfo] = Field(description="the last 10 lease events, oldest first")


class StopReasonInfo(BaseModel):
    kind: Literal["operator", "lease_expired", "lease_released"] = Field(
        description="operator: STOP was pressed; lease_expired: the operator's heartbeats "
        "stopped, so the console halted the robot; lease_released: the operator gave the "
        "lease up (its page closed) while the robot moved, so the console halted it"
    )
    at: str = Field(description="UTC, ISO 8601")
    holder: str | None = Field(
        description="whose lease expired or was given up, or who pressed STOP (null: an "
        "operator without the lease)"
    )
    timeout_s: float | None = Field(description="lease_expired: the lease timeout, s")


class StorageInfo(BaseModel):
    """The data directory's disk and the trial store (``csm_console.app.storage``,
    ``csm_console.app.store``)."""

    level: Literal["ok", "warning", "refuse"] = Field(
        description="free space against the thresholds: refuse = no trial starts, a running "
        "one ends (failed) and recordings stop"
    )
    free_mb: float = Field(description="free space on the data directory's disk, MB")
    warn_free_mb: float = Field(description="the warning threshold (storage_warn_free_mb), MB")
    refuse_free_mb: float = Field(description="the refusal threshold, MB")
    data_dir_mb: float = Field(description="the data directory's size, MB")
    recordings_mb: float = Field(description="the recordings' size, MB")
    recordings_cap_mb: float = Field(description="their cap (recordings_max_mb), MB")
    growth_mb_per_min: float | None = Field(
        description="the data directory's growth over the last minute, MB/min (null: not "
        "measured yet)"
    )
    minutes_to_refusal: float | None = Field(
        description="at that growth, minutes until the free space reaches the refusal "
        "threshold (null: not growing)"
    )
    minutes_to_recordings_cap: float | None = Field(
        description="at the recordings' growth, minutes until they reach their cap, after "
        "which the oldest are deleted (null: not growing)"
    )
    store_ok: bool = Field(description="the trial store's last write was committed")
    store_error: str | None = Field(
        description="why the trial store's last write failed (until one succeeds)"
    )
    store_last_error: str | None = Field(
        description="the last failure since the console started, even once writes succeed"
    )
    store_last_error_at: str | None = Field(description="when, UTC ISO 8601")
    store_failed_writes: int = Field(description="failed transactions since the start")


class JogStatus(BaseModel):
    """The jog, the drives and the soft limits (``csm_console.app.runtime.jog_part``)."""

    active: bool = Field(description="a jog is held")
    axis: str | None = Field(description="the held jog's axis")
    direction: int | None
    speed: float | None = Field(description="the held jog's speed, in its unit")
    unit: str | None = Field(description="rad/s (a joint) or mm/s (x, y, z)")
    note: str = Field(description="why the last jog ended ('' if nothing to say)")
    drives_enabled: bool = Field(description="the console enabled the drives")
    can_home: bool = Field(description="the rig has endstops to home to")
    homing: bool
    soft_limits_rad: tuple[float, float] = Field(
        description="the range a jog moves each joint in (the drives' range less the stop "
        "margin), rad"
    )
    joint_limits_rad: tuple[float, float] = Field(description="the drives' joint range, rad")
    slow_margin_rad: float = Field(description="closer to a limit than this, joints slow")
    default_joint_speed_rad_s: float
    max_joint_speed_rad_s: float
    default_speed_mm_s: float
    max_speed_mm_s: float
    refresh_s: float = Field(description="a jog not refreshed for this long ends, s")


class Status(BaseModel):
    role: Literal["operator", "monitor"]
    control: ControlInfo
    state: str
    message: str
    stopped: bool
    stop_reason: StopReasonInfo | None = Field(
        None, description="why the stop latch is set (the first cause), or null"
    )
    fault: str | None
    rig: RigInfo
    viser: ViserInfo | None
    preplan: PreplanStatus
    target: TargetInfo
    tracking: dict[str, bool]
    target_filter: TargetFilterStatus | None = Field(
        None, description="the CSM controller's target filter (null: no CSM controller)"
    )
    config: ControlConfig
    trial: TrialInfo | None
    last_trial: dict[str, Any] | None
    allowed: list[str] = Field(
        default_factory=list,
        description="the operator actions allowed now (csm_console.app.runtime.actions."
        "ACTIONS); the page renders its buttons from it",
    )
    refused: dict[str, str] = Field(
        default_factory=dict, description="each refused action → why (a button's tooltip)"
    )
    recording: dict[str, Any] | None = Field(
        None, description="the MCAP recorder (GET /api/recording), or null"
    )
    storage: StorageInfo | None = Field(
        None, description="free space, growth and the trial store's health (null: unknown)"
    )
    jog: JogStatus | None = Field(None, description="the jog, the drives and the soft limits")


class Trial(BaseModel):
    id: int
    created: str
    protocol: str
    params: dict[str, Any]
    config: dict[str, Any]
    rig_id: str
    rig: dict[str, Any] = Field(default_factory=dict, description="the rig beyond its id")
    status: str
    message: str
    metrics: dict[str, float | None]
    duration_s: float | None
    n_samples: int
    recording: bool = Field(
        False, description="an MCAP recording can be downloaded and replayed (it reads)"
    )
    recording_state: Literal["complete", "recovered", "truncated", "unreadable"] | None = Field(
        None,
        description="how the recording reads: complete; recovered (cut short by a crash, "
        "repaired at start: the last second or so is missing); truncated (cut short, read "
        "up to where it was cut); unreadable (not offered); null: no recording",
    )
    series: dict[str, list[float | None]] | None = None
