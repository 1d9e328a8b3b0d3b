"""The registry of controllers: each controller is declared once, here or in a module of
its own, with its name, its configuration, its factory, its options and its switches.

Everything that offers a choice of controller reads it: the trial model
(``csm_console.controller.study.trials``: the one ``make_controller``), the bench's
controllers and its ablation study, the sweep's controller names, the console's settings
and its API schema (``csm_console.app.control_schemas.ControlConfig`` is generated from the
options and switches), and the console page (``GET /api/controllers``).

Its switches and options are declared with :class:`Switch` and :class:`Option` (of
``controller_config``, where improved's are). A controller registers itself when its
module is imported (``CONTROLLERS.register``);
:mod:`csm_console.controller.control.catalog` imports the built-in ones. A controller
added by a module of its own is found everywhere once that module is imported before
the console or the bench starts.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

from csm_console.controller.control.controller_config import ControllerConfig, Option, Switch
from csm_console.controller.control.cycle import CycleResult
from csm_console.controller.control.preplan import PreplanSamples
from csm_console.controller.control.rig import Observation
from csm_console.controller.math.camera_space import ViewParameterEstimator
from csm_console.controller.math.kinematics import DeltaGeometry
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.vision.detector import DetectorConfig

__all__ = [
    "CONTROLLERS",
    "Controller",
    "ControllerKind",
    "ControllerRegistry",
    "Factory",
    "Option",
    "Switch",
]


class Controller(Protocol):
    """What the loop and the console drive: one cycle per observation, a target, start
    and stop, and the cameras' view parameters it fitted from the pre-plan
    (``estimators``, one per camera; the console's clicks go through them).
    ``CSMController`` and ``KinematicController`` are two."""

    @property
    def estimators(self) -> Sequence[ViewParameterEstimator]: ...

    def step(self, obs: Observation) -> CycleResult: ...

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def track_marker(self) -> None: ...

    def set_target_pixels(self, s_star: Any) -> None: ...


class Factory(Protocol):
    """Builds a controller from the nominal model, the pre-plan's samples, the control
    period (s), the rig's drive limits, its configuration (None for a controller
    without one) and the marker detector's settings (None: the defaults)."""

    def __call__(
        self,
        geom: DeltaGeometry,
        preplan: PreplanSamples,
        period_s: float,
        drive: DriveLimits,
        config: ControllerConfig | None,
        detector: DetectorConfig | None,
    ) -> Controller: ...


@dataclass(frozen=True)
class ControllerKind:
    """One controller.

    Attributes:
        name: its name in settings, specs, reports and the API.
        summary: one line on what it is.
        build: its factory.
        config: its configuration at a given gain k (1/s) and Kalman switch (None: the
            controller has no :class:`ControllerConfig`, as the kinematic one).
        own_config: its own configuration, whose gains it derives itself (None: it
            has none; trials then run it at the protocol's gains).
        options: the settings the console offers for it beside k and the Kalman
            switch, each a :class:`ControllerConfig` field set as the console chose.
        switches: its parts that can be reverted (the ablation study, the console).
    """

    name: str
    summary: str
    build: Factory
    config: Callable[[float, bool], ControllerConfig] | None = None
    own_config: Callable[[bool], ControllerConfig] | None = None
    options: tuple[Option, ...] = ()
    switches: tuple[Switch, ...] = field(default=())

    def switch(self, label: str) -> Switch | None:
        """The switch of the ablation study named ``label`` (None: it has none, as for
        the study's "all switches on")."""
        return next((s for s in self.switches if s.label == label), None)

    def console_config(self, k: float, values: dict[str, Any]) -> ControllerConfig | None:
        """The configuration of the console's choice: gain ``k`` (1/s), ``values`` the
        console's settings by key (the Kalman switch, the options and the switches;
        missing keys take their defaults). None for a controller without one."""
        if self.config is None:
            return None
        kalman = bool(values.get("kalman", True))
        chosen = {o.key: values.get(o.key, o.default) for o in self.options}
        config = replace(self.config(k, kalman), **chosen)
        for s in self.switches:
            if s.key is not None and bool(values.get(s.key, s.default)) != s.default:
                config = s.off(config)
        return config

    def derives_gains(self, values: dict[str, Any]) -> bool:
        """The console's choice runs on the gains this controller derives itself."""
        return self.own_config is not None and bool(values.get("auto_gain", True))


class ControllerRegistry:
    """The controllers by name, in the order they were registered."""

    def __init__(self) -> None:
        self._kinds: dict[str, ControllerKind] = {}

    def register(self, kind: ControllerKind) -> ControllerKind:
        """Add ``kind``; returns it.

        Raises:
            ValueError: a controller of that name is registered, or a console key of
                its options and switches is used twice.
        """
        if kind.name in self._kinds:
            raise ValueError(f"a controller named {kind.name!r} is registered already")
        keys = [o.key for o in kind.options] + [s.key for s in kind.switches if s.key]
        if len(set(keys)) != len(keys) or {"controller", "gain", "kalman"} & set(keys):
            raise ValueError(f"{kind.name}: its options' and switches' keys must be unique")
        self._kinds[kind.name] = kind
        return kind

    def unregister(self, name: str) -> None:
        """Remove a controller (tests that register a toy one)."""
        self._kinds.pop(name, None)

    def names(self) -> tuple[str, ...]:
        return tuple(self._kinds)

    def get(self, name: str) -> ControllerKind:
        """The controller named ``name``.

        Raises:
            ValueError: none is registered by that name (says which are).
        """
        try:
            return self._kinds[name]
        except KeyError:
            raise ValueError(f"unknown controller {name!r}; choose from {self.names()}") from None

    def __contains__(self, name: object) -> bool:
        return name in self._kinds

    def __iter__(self) -> Iterator[ControllerKind]:
        return iter(self._kinds.values())

    def options(self) -> dict[str, Option]:
        """Every controller's console options, by key (the first declaration wins)."""
        out: dict[str, Option] = {}
        for kind in self:
            for o in kind.options:
                out.setdefault(o.key, o)
        return out

    def console_switches(self) -> dict[str, Switch]:
        """Every controller's switches that the console offers, by key."""
        out: dict[str, Switch] = {}
        for kind in self:
            for s in kind.switches:
                if s.key is not None:
                    out.setdefault(s.key, s)
        return out


CONTROLLERS = ControllerRegistry()
