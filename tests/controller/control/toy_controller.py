"""A toy controller, declared the way a new controller is: in a module of its own that
registers it (tests/controller/control/test_registry.py registers it before the console,
the bench or the sweep start, and takes it out again)."""

from __future__ import annotations

from dataclasses import replace

from csm_console.controller.control.catalog import CONTROLLERS, ControllerKind
from csm_console.controller.control.controller_config import (
    ControllerConfig,
    Option,
    Switch,
    paper_config,
)
from csm_console.controller.control.controllers import CSMController

TOY = "toy"
TOY_SWITCH = Switch(
    "toy: unweighted fit",
    lambda c: replace(c, weighted=False),
    key="toy_weighted",
    description="toy: eq (17) weights in the view-parameter fit",
)
TOY_OPTION = Option("dead_reckoning_s", 0.3, "toy: coast on the encoders, s", 0.0, 2.0)


def _toy_config(k: float, kalman: bool) -> ControllerConfig:
    return replace(paper_config(1.5 * k, kalman=kalman), name=TOY)


TOY_KIND = ControllerKind(
    name=TOY,
    summary="the paper's law at 1.5 times the gain (a test of the registry)",
    build=lambda geom, preplan, period_s, drive, config, detector: CSMController(
        geom, preplan, config or _toy_config(2.3, True), period_s
    ),
    config=_toy_config,
    options=(TOY_OPTION,),
    switches=(TOY_SWITCH,),
)


def register() -> None:
    """Register the toy (what a controller's module does when it is imported; here a
    call, so that a test can take it out again and leave the registry as it found it)."""
    if TOY not in CONTROLLERS:
        CONTROLLERS.register(TOY_KIND)
