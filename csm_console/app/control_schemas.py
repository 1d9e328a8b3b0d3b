"""The controller's settings in the API, generated from the registry of controllers
(``csm_console.controller.control.registry``): ``GET/PUT /api/config``'s
:data:`ControlConfig` and ``GET /api/controllers``' :class:`ControllerInfo`; and
:class:`Strict`, the base of every request model (``csm_console.app.schemas``).

A controller's options and switches are declared once, with the controller; this module
turns them into the API's fields, with their defaults, bounds and descriptions.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ConfigDict, Field, create_model

from csm_console.app.settings import GAIN_MIN_PER_S, ControllerName
from csm_console.controller.control.catalog import CONTROLLERS

__all__ = [
    "ControlConfig",
    "ControlConfigBase",
    "ControllerInfo",
    "ControllerOptionInfo",
    "ControllerSwitchInfo",
    "Strict",
    "controller_infos",
]


class Strict(BaseModel):
    """Request models: strict types (no coercion), unknown fields, NaN and Inf refused;
    immutable once validated (every request model of the API derives from it)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, strict=True)


class ControlConfigBase(Strict):
    """What every controller takes: its name, the gain k of eq (26) and the Kalman
    feed-forward switch. :data:`ControlConfig` adds the registered controllers' options
    and switches."""

    controller: ControllerName = "improved"
    gain: float = Field(4.0, ge=GAIN_MIN_PER_S, le=20, description="k of eq (26), 1/s")
    kalman: bool = Field(True, description="Kalman feed-forward of the target velocity")


def control_config_model() -> type[ControlConfigBase]:
    """``GET/PUT /api/config``'s model, generated from the registry of controllers: each
    controller's options and its switches that the console offers, with their defaults,
    bounds and descriptions (``csm_console.controller.control.registry``)."""
    fields: dict[str, Any] = {}
    for o in CONTROLLERS.options().values():
        if isinstance(o.default, bool):
            fields[o.key] = (bool, Field(o.default, description=o.description))
        else:
            fields[o.key] = (
                float,
                Field(o.default, ge=o.minimum, le=o.maximum, description=o.description),
            )
    for s in CONTROLLERS.console_switches().values():
        fields[str(s.key)] = (bool, Field(s.default, description=s.description))
    return create_model(
        "ControlConfig",
        __base__=ControlConfigBase,
        __doc__="The controller variant and its switches (``GET/PUT /api/config``).",
        **fields,
    )


if TYPE_CHECKING:
    ControlConfig = ControlConfigBase
else:
    ControlConfig = control_config_model()


class ControllerOptionInfo(BaseModel):
    key: str = Field(description="its field in GET/PUT /api/config")
    default: bool | float
    description: str
    minimum: float | None = None
    maximum: float | None = None
    replaces: list[str] = Field(
        default_factory=list, description="the settings it makes unused while on"
    )


class ControllerSwitchInfo(BaseModel):
    key: str = Field(description="its field in GET/PUT /api/config")
    default: bool = Field(description="the value that keeps the controller's own choice")
    label: str = Field(description="its name in the bench's ablation study (reverted)")
    description: str


class ControllerInfo(BaseModel):
    """A registered controller, as the console page offers it (``GET /api/controllers``)."""

    name: str
    summary: str
    configurable: bool = Field(description="has a gain and a Kalman switch to set")
    derives_gains: bool = Field(description="can derive its own gains (auto_gain)")
    options: list[ControllerOptionInfo]
    switches: list[ControllerSwitchInfo]


def controller_infos() -> list[ControllerInfo]:
    """Every registered controller, in the registry's order."""
    return [
        ControllerInfo(
            name=kind.name,
            summary=kind.summary,
            configurable=kind.config is not None,
            derives_gains=kind.own_config is not None,
            options=[
                ControllerOptionInfo(**{**vars(o), "replaces": list(o.replaces)})
                for o in kind.options
            ],
            switches=[
                ControllerSwitchInfo(
                    key=s.key, default=s.default, label=s.label, description=s.description
                )
                for s in kind.switches
                if s.key is not None
            ],
        )
        for kind in CONTROLLERS
    ]
