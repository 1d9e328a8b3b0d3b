"""The CSM controller's configuration: every improvement over the paper is a switch of
:class:`ControllerConfig`; :func:`paper_config` is the method as published and
:func:`improved_config` ours (:mod:`csm_console.controller.control.controllers` runs them
and registers both). :data:`IMPROVED_SWITCHES` are improved's parts that the ablation
study reverts one at a time, and the console's switches; :data:`IMPROVED_OPTIONS` its
other console settings.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from csm_console.controller.math.control_law import ControlLawConfig
from csm_console.controller.math.gains import PLANNER_ACCEL_MARGIN, PLANNER_JERK_FACTOR
from csm_console.controller.math.target_filter import TargetFilterConfig
from csm_console.controller.math.validation import require_numbers
from csm_console.controller.vision.detector import DetectorConfig

__all__ = [
    "FIXED_GAIN",
    "IMPROVED_OPTIONS",
    "IMPROVED_SWITCHES",
    "PAPER_FILTER",
    "STILL_STEP_RAD_S",
    "ControllerConfig",
    "Option",
    "Switch",
    "improved_config",
    "paper_config",
]


# improved's largest planned change of a joint's command per cycle for a still target,
# rad/s: a fifth under the smoothness target's 0.25 rad/s per cycle (docs/bench.md), the
# room the servo's share and the filter's noise take on top of the plan
STILL_STEP_RAD_S = 0.2


@dataclass(frozen=True)
class ControllerConfig:
    """A CSM controller variant. Every improvement over the paper is a switch.

    Attributes:
        name: label in reports.
        law: eq (26) parameters (gain, J_csm mode, stop rule, saturation).
        target_filter: Kalman filter tuning (Appendix A).
        weighted: eq (17) weights (False: the unweighted fit of eq 14).
        l_min_px: clamp on eq (17)'s distance, px.
        refit_px: re-estimate the view parameters when the target moved more than this
            since the last fit, px (0 = whenever it moved, as the paper does).
        stiction_compensation: raise joint commands below this speed (rad/s) to it while
            the error is above ``stiction_min_error_px`` (0 = off).
        stiction_min_error_px: see ``stiction_compensation``.
        dead_reckoning_mm: while the disc is hidden (e.g. crossing the ring), predict its
            image position from the encoders through the view parameters, as long as the
            nominal end-effector has moved less than this since it was last seen, mm.
        dead_reckoning_s: … and for at most this long, s.
        feedforward_lead_s: feed forward the target's velocity predicted this far ahead
            (ṡ* + s̈*·lead, constant-acceleration filter): the command acts a period after
            the frame and the joints lag it by their time constant. 0 = the paper's ṡ*.
        target_coast_s: while the target is hidden, coast on its filter prediction for at
            most this long.
        filtered_target: servo onto the filter's position estimate instead of the
            measured ring (the paper uses the measurement and filters only ṡ*).
        moving_threshold_px_s: target image speed above which the state is "tracking".
        detector: marker detector settings.
        identified_noise: take the target filter's measurement noise from the ring's
            noise the pre-plan identified (``PreplanSamples.noise``; the configured
            ``target_filter.measurement_noise_px`` where it has none).
        shrink_acceleration: feed the target's acceleration forward in proportion to
            its signal-to-noise ratio (``CSMController._trusted``).
        identify: use the loop identified by the pre-plan (delay, lag, limits, camera
            latency); otherwise, or when the pre-plan has none, assume the nominal loop
            (:func:`csm_console.controller.math.identification.assumed_loop`).
        auto_gain: derive k (and k_i) from the loop model by the phase-margin rule of
            :mod:`csm_console.controller.math.gains`, and the feed-forward lead from its delays;
            ``law.k`` and ``feedforward_lead_s`` are then unused.
        predict: act on the error predicted for when the command takes effect: the
            end-effector from the encoders and the commands already sent through the
            servo model (a Smith predictor), the target from its filter.
        integral: integral action on the (predicted) error, in Cartesian space, held
            while the planner has a share of the command or the command saturates
            (anti-windup).
        planner: approach and intercept in minimum time under the drives' limits
            (ruckig), blended into camera-space servoing as the error closes.
        landing_holds: the planner's last holds come from the servo's own model of a
            hold once the target's state can be reached within this many of them
            (:class:`csm_console.controller.control.intercept.Landing`); 0 = ruckig's plan to the
            end.
        phase_margin_deg: the gain rule's phase margin.
        blend_mm: (below, above): pure servoing below the first distance, pure planner
            above the second, a smooth blend between, mm; the distance is the error, or
            the overshoot of the velocity mismatch the servo would have to take out,
            whichever is larger (``PlanBlend.blend``).
        integral_limit_mm_s: the integral term's bound per axis, mm/s (it may have to
            carry a whole belt's speed when the feed-forward is off).
        planner_accel_margin: the share of the identified acceleration the planner plans
            with (:func:`csm_console.controller.math.gains.derive_gains`).
        planner_jerk_factor: the planner's jerk limit in units of a/(τ + T/2)
            (:func:`csm_console.controller.math.gains.derive_gains`).
        still_step_rad_s: the largest change of a joint's command per cycle that the
            planner plans for a still target, rad/s (its acceleration at most this over
            the period; inf: the drives' whole acceleration, as for a moving target).
            A still target does not get away: the approach trades a fraction of a
            second for a command without a jolt (docs/bench.md, the smoothness target
            of 0.25 rad/s per 48 ms cycle). Still is what the filter's motion test says
            (its weight below ½); until it has first decided (0.4 s), a plan sets off
            at the drives' whole acceleration but brakes within this step
            (``PlanBlend``): limits that came only with the decision could not stop an
            arm already at speed, and a belt's intercept loses only the gentler braking
            it has not yet begun.
    """

    name: str = "improved"
    law: ControlLawConfig = field(default_factory=ControlLawConfig)
    target_filter: TargetFilterConfig = field(default_factory=TargetFilterConfig)
    weighted: bool = True
    l_min_px: float = 1.0
    refit_px: float = 0.0
    stiction_compensation: float = 0.0
    stiction_min_error_px: float = 0.3
    dead_reckoning_mm: float = 40.0
    dead_reckoning_s: float = 3.0
    feedforward_lead_s: float = 0.0
    target_coast_s: float = 0.5
    filtered_target: bool = False
    moving_threshold_px_s: float = 5.0
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    identified_noise: bool = False
    shrink_acceleration: bool = False
    identify: bool = False
    auto_gain: bool = False
    predict: bool = False
    integral: bool = False
    planner: bool = False
    phase_margin_deg: float = 50.0
    blend_mm: tuple[float, float] = (2.0, 20.0)
    integral_limit_mm_s: float = 100.0
    landing_holds: int = 4
    planner_accel_margin: float = PLANNER_ACCEL_MARGIN
    planner_jerk_factor: float = PLANNER_JERK_FACTOR
    still_step_rad_s: float = math.inf

    def __post_init__(self) -> None:
        if self.landing_holds == 1 or self.landing_holds < 0:
            raise ValueError(
                f"ControllerConfig.landing_holds must be 0 (off) or ≥ 2; got {self.landing_holds}"
            )
        if not (0 <= self.blend_mm[0] < self.blend_mm[1]):
            raise ValueError(f"ControllerConfig.blend_mm must be (low, high); got {self.blend_mm}")
        if not 0 < self.phase_margin_deg < 90:
            raise ValueError("ControllerConfig.phase_margin_deg must be in (0, 90)")
        step = self.still_step_rad_s
        if isinstance(step, bool) or not (isinstance(step, (int, float)) and step > 0):
            raise ValueError(
                "ControllerConfig.still_step_rad_s must be positive (inf: the drives' whole "
                f"acceleration); got {self.still_step_rad_s!r}"
            )
        if not 0 < self.planner_accel_margin <= 1:
            raise ValueError(
                "ControllerConfig.planner_accel_margin must be in (0, 1]; got "
                f"{self.planner_accel_margin!r}"
            )
        require_numbers(
            self,
            positive=(
                "l_min_px",
                "target_coast_s",
                "moving_threshold_px_s",
                "integral_limit_mm_s",
                "planner_jerk_factor",
            ),
            non_negative=(
                "feedforward_lead_s",
                "stiction_compensation",
                "stiction_min_error_px",
                "dead_reckoning_mm",
                "refit_px",
                "dead_reckoning_s",
            ),
        )


def paper_config(k: float = 2.3, *, kalman: bool = True) -> ControllerConfig:
    """The method as published: constant J_csm blocks (eq 21), Kalman feedforward, K = kI,
    stop commanding while every coordinate is within 1 px."""
    return ControllerConfig(
        name="paper",
        law=ControlLawConfig(
            k=k, jacobian_mode="paper", stop_at_convergence=True, feedforward=kalman
        ),
    )


def improved_config(k: float = 2.3, *, kalman: bool = True, **switches: object) -> ControllerConfig:
    """Our best: exact J_csm (docs/math.md §3), continuous servoing instead of the stop
    rule, a constant-acceleration target filter with the hand's tremor modelled apart
    and a still mode beside it (servoing onto the filter's smooth estimate, its velocity
    fed forward only while the target is seen to move), the loop identified by the
    pre-plan, gains derived from it,
    latency predicted away and a limit-aware intercept planner. Integral action
    (``integral``) is an option, off: measured on the smoothness matrix, it cost more
    cells than it won (docs/robustness.md). ``k`` and ``feedforward_lead_s`` serve only
    when ``auto_gain`` is switched off. ``switches`` override any ControllerConfig field
    (e.g. ``planner=False``)."""
    base = ControllerConfig(
        name="improved",
        law=ControlLawConfig(
            k=k, jacobian_mode="exact", stop_at_convergence=False, feedforward=kalman
        ),
        # a responsive constant-acceleration filter for the hand's motion, with its
        # tremor modelled apart (docs/math.md §5) and servoed past, not chased
        # with its motion test: a still target's velocity (its noise) is not fed
        # forward; its measurement noise identified by the pre-plan, its process noise moved by
        # the consistency of its innovations from a narrow start (docs/math.md §5)
        target_filter=TargetFilterConfig(
            model="ca",
            process_noise=1e4,
            tremor_hz=6.0,
            tremor_band_hz=(3.0, 10.0),
            motion_test=True,
            adapt=True,
            stop_model=True,
        ),
        identified_noise=True,
        shrink_acceleration=True,
        filtered_target=True,
        feedforward_lead_s=0.07,
        refit_px=10.0,
        identify=True,
        auto_gain=True,
        predict=True,
        planner=True,
        still_step_rad_s=STILL_STEP_RAD_S,
    )
    return replace(base, **switches)  # type: ignore[arg-type]


# The switch of the filter, named in the ablation study and the console's constant-
# acceleration filter: the paper's constant-velocity filter instead.
PAPER_FILTER = "paper's CV filter"
FIXED_GAIN = 3.1  # the gain of the ablation's "fixed gain": the paper's conveyor gain, 1/s


def _paper_filter(c: ControllerConfig) -> ControllerConfig:
    return replace(c, target_filter=TargetFilterConfig(), filtered_target=False)


def _law(c: ControllerConfig, **fields: object) -> ControllerConfig:
    return replace(c, law=replace(c.law, **fields))  # type: ignore[arg-type]


def _filter(c: ControllerConfig, **fields: object) -> ControllerConfig:
    return replace(c, target_filter=replace(c.target_filter, **fields))  # type: ignore[arg-type]


@dataclass(frozen=True)
class Switch:
    """One of improved's parts, and how it is reverted to the paper's choice.

    Attributes:
        label: its name in the ablation study.
        off: the configuration with the part reverted.
        key: its name in the console's settings and the API (None: the ablation only).
        default: the console's value that keeps the part (False where the key names
            the paper's choice, as ``stop_rule``).
        description: what the key does (API schema, console page).
    """

    label: str
    off: Callable[[ControllerConfig], ControllerConfig]
    key: str | None = None
    default: bool = True
    description: str = ""


@dataclass(frozen=True)
class Option:
    """A console setting of a controller beside the gain: the :class:`ControllerConfig`
    field ``key``, its ``default``, what it does, a number's bounds, and the console's
    settings it makes unused while on (``replaces``: improved's ``auto_gain`` derives
    ``gain`` and ``feedforward_lead_s`` from the loop model)."""

    key: str
    default: bool | float
    description: str
    minimum: float | None = None
    maximum: float | None = None
    replaces: tuple[str, ...] = ()


# improved's parts, each reverted to the paper's choice (the ablation study's order)
IMPROVED_SWITCHES: tuple[Switch, ...] = (
    Switch(
        "paper J_csm (eq 21)",
        lambda c: _law(c, jacobian_mode="paper"),
        "exact_jacobian",
        description="improved: exact J_csm (false: eq 21)",
    ),
    Switch(
        "stop rule (1 px)",
        lambda c: _law(c, stop_at_convergence=True),
        "stop_rule",
        default=False,
        description="improved: stop commanding within 1 px",
    ),
    Switch(
        PAPER_FILTER,
        _paper_filter,
        "ca_filter",
        description="improved: constant-acceleration target filter",
    ),
    Switch(
        "no tremor model",
        lambda c: replace(_filter(c, tremor_hz=0.0), filtered_target=False),
    ),
    Switch("no still-target gate", lambda c: _filter(c, motion_test=False)),
    Switch("no still mode (IMM)", lambda c: _filter(c, stop_model=False)),
    Switch("no consistency test (fixed band)", lambda c: _filter(c, adapt=False)),
    Switch("noise not identified", lambda c: replace(c, identified_noise=False)),
    Switch("acceleration fed forward whole", lambda c: replace(c, shrink_acceleration=False)),
    Switch("re-fit at every move", lambda c: replace(c, refit_px=0.0)),
    Switch("unweighted fit (eq 14)", lambda c: replace(c, weighted=False)),
    Switch(
        "loop not identified",
        lambda c: replace(c, identify=False),
        "identify",
        description="improved: model the loop the pre-plan identified (false: the nominal "
        "loop, one period of delay, a 40 ms servo, no camera latency, the rated limits)",
    ),
    Switch(
        "fixed gain (k = 3.1)",
        lambda c: _law(replace(c, auto_gain=False), k=FIXED_GAIN),
    ),
    Switch(
        "no latency prediction",
        lambda c: replace(c, predict=False),
        "predict",
        description="improved: act on the error predicted for when the command acts "
        "(the servo model: a Smith predictor)",
    ),
    Switch("no landing (ruckig to the end)", lambda c: replace(c, landing_holds=0)),
    Switch(
        "no intercept planner",
        lambda c: replace(c, planner=False),
        "planner",
        description="improved: approach by the minimum-time intercept under the drives' "
        "limits (ruckig, landed by the servo's model of a hold)",
    ),
)

IMPROVED_OPTIONS: tuple[Option, ...] = (
    Option("feedforward_lead_s", 0.07, "improved: s̈* lead", minimum=0.0, maximum=0.5),
    Option(
        "integral",
        False,
        "improved: integral action on the error (off: on the smoothness matrix it made "
        "53 of 147 cells worse and 7 better, docs/robustness.md)",
    ),
    Option(
        "auto_gain",
        True,
        "improved: derive k, k_i and the lead from the pre-plan's identified loop "
        "(gain and feedforward_lead_s are then unused)",
        replaces=("gain", "feedforward_lead_s"),
    ),
)
