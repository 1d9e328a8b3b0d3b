"""Sweep spec files (TOML) for ``csm-console sweep``: validated, then turned into a
:class:`csm_console.tools.sweep.SweepPlan`.

Every axis is crossed with every other. An axis value is a list (one trial per item), a
range table ``{start, stop, step}`` or ``{start, stop, num}`` (``stop`` included), or
a scalar (a fixed value). A field that holds a tuple takes a list of lists as an axis.
Unknown keys, NaN and Inf, empty axes, unknown controllers and values a configuration
refuses are errors that name the key; ``docs/sweeps.md`` documents the format.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from csm_console.app.rigfile import load_rig_file
from csm_console.app.settings import ControllerName
from csm_console.controller.control.catalog import CONTROLLERS
from csm_console.controller.control.controller_config import ControllerConfig
from csm_console.controller.control.overrides import apply_overrides
from csm_console.controller.sim.rig import RigConfig
from csm_console.controller.sim.scenes import FREEHAND_PATHS
from csm_console.controller.sim.variants import draw_variants
from csm_console.controller.study.experiments import profile_config, with_overrides
from csm_console.tools.sweep.plan import CellSpec, ControllerVariant, RigVariant, SweepPlan

__all__ = ["SweepSpec", "SweepSpecError", "describe", "load_sweep_spec", "to_plan"]

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Seed = Annotated[int, Field(ge=0, lt=2**31)]
Label = Annotated[str, Field(pattern=r"^[\w.+=-][\w .+=/-]{0,63}$")]
FreehandPath = Literal[
    "circle", "square", "figure_eight", "lemniscate", "zig_zag", "decreasing_spiral"
]
assert set(FreehandPath.__args__) == set(FREEHAND_PATHS)  # type: ignore[attr-defined]
_RANGE_KEYS = {"start", "stop", "step", "num"}
_MAX_TRIALS = 1_000_000


class SweepSpecError(ValueError):
    """An invalid sweep spec; the message names the offending key."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class Range(_Strict):
    """``stop`` included (within 1e-9 of a step); exactly one of ``step`` and ``num``."""

    start: Finite
    stop: Finite
    step: Positive | None = None
    num: Annotated[int, Field(ge=1, le=10_000)] | None = None

    @model_validator(mode="after")
    def _one_of(self) -> Range:
        if (self.step is None) == (self.num is None):
            raise ValueError("give exactly one of step and num")
        if self.stop < self.start:
            raise ValueError("stop must be ≥ start")
        if self.step is not None and (self.stop - self.start) / self.step > 10_000:
            raise ValueError("more than 10000 values")
        return self

    def values(self) -> list[float]:
        if self.num is not None:
            if self.num == 1:
                return [self.start]
            d = (self.stop - self.start) / (self.num - 1)
            return [round(self.start + i * d, 12) for i in range(self.num)]
        assert self.step is not None
        n = math.floor((self.stop - self.start) / self.step + 1e-9) + 1
        return [round(self.start + i * self.step, 12) for i in range(n)]


class IntRange(_Strict):
    """Integer seeds ``start..stop``, both included."""

    start: Seed
    stop: Seed
    step: Annotated[int, Field(ge=1)] = 1

    @model_validator(mode="after")
    def _ordered(self) -> IntRange:
        if self.stop < self.start:
            raise ValueError("stop must be ≥ start")
        return self


SeedAxis = Annotated[list[Seed], Field(min_length=1)] | IntRange


def _seeds(axis: SeedAxis) -> tuple[int, ...]:
    if isinstance(axis, IntRange):
        return tuple(range(axis.start, axis.stop + 1, axis.step))
    if len(set(axis)) != len(axis):
        raise ValueError(f"repeated seeds in {axis}")
    return tuple(axis)


class Seeds(_Strict):
    trial: SeedAxis = Field(
        default=[0], description="trial seeds: image noise, belt phase, hand wander"
    )
    robot: SeedAxis = Field(
        default=[0], description="robot seeds: the drawn robot and its pre-plan's noise"
    )


class Preplan(_Strict):
    spacing_xy_mm: Positive = Field(50.0, description="pre-plan grid spacing in x and y")
    spacing_z_mm: Positive = Field(25.0, description="pre-plan grid spacing in z")


class DrawnRigs(_Strict):
    seed: int = Field(description="numpy seed of the draw (csm-console draw-rigs --seed)")
    count: Annotated[int, Field(ge=1, le=1000)] = Field(description="how many rigs")


class RigAxes(_Strict):
    profile: Literal["paper", "fast"] = "paper"
    base: dict[str, Any] = Field(default_factory=dict, description="applied to every variant")
    files: Annotated[list[str], Field(min_length=1)] | None = Field(
        None, description="axis: rig files (docs/rig-files.md), relative to the spec"
    )
    drawn: DrawnRigs | None = Field(
        None,
        description="axis: rigs drawn at random within the robustness ranges about the "
        "base rig, drawn-1 … drawn-N (without rig.base, the ones csm-console draw-rigs "
        "writes for that seed)",
    )
    include_base: bool = Field(
        False, description="with files or drawn rigs: the base rig too (its profile)"
    )
    values: dict[str, Any] = Field(default_factory=dict, description="axes: any rig key")


class ControllerEntry(_Strict):
    name: ControllerName
    label: Label | None = None
    gain: Positive | Annotated[list[Positive], Field(min_length=1)] | Range | None = None
    kalman: bool | Annotated[list[bool], Field(min_length=1)] = True
    overrides: dict[str, Any] = Field(
        default_factory=dict, description="ControllerConfig fields (dotted for nested)"
    )


class StaticCells(_Strict):
    targets: Annotated[int, Field(ge=1, le=1000)] | None = None
    points: Annotated[list[tuple[Finite, Finite, Finite]], Field(min_length=1)] | None = None
    targets_seed: Seed = 0

    @model_validator(mode="after")
    def _one_of(self) -> StaticCells:
        if (self.targets is None) == (self.points is None):
            raise ValueError("give exactly one of targets (how many to draw) and points")
        return self


class ConveyorCells(_Strict):
    speeds: Annotated[list[Positive], Field(min_length=1)] | Range


class FreehandCells(_Strict):
    paths: Annotated[list[FreehandPath], Field(min_length=1)]


class Protocols(_Strict):
    static: StaticCells | None = None
    conveyor: ConveyorCells | None = None
    freehand: FreehandCells | None = None

    @model_validator(mode="after")
    def _some(self) -> Protocols:
        if self.static is None and self.conveyor is None and self.freehand is None:
            raise ValueError("name at least one of static, conveyor, freehand")
        return self


class SweepSpec(_Strict):
    name: Label = "sweep"
    batch_size: Annotated[int, Field(ge=1, le=256)] = Field(
        4, description="trials per task (they share a pre-plan)"
    )
    seeds: Seeds = Seeds()
    preplan: Preplan = Preplan()
    rig: RigAxes = RigAxes()
    controllers: Annotated[list[ControllerEntry], Field(min_length=1)]
    protocols: Protocols


# --- from the document to the plan ------------------------------------------------------


def _check_finite(value: object, path: str) -> None:
    """Refuse NaN and Inf anywhere, naming the key (pydantic's ``allow_inf_nan`` does not
    reach into the free-form override tables)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise SweepSpecError(f"{path}: {value} is not allowed (NaN and Inf are refused)")
    if isinstance(value, Mapping):
        for k, v in value.items():
            _check_finite(v, f"{path}.{k}" if path else str(k))
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _check_finite(v, f"{path}[{i}]")


def _is_range(value: object) -> bool:
    return isinstance(value, Mapping) and "start" in value and set(value) <= _RANGE_KEYS


def _flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """TOML's nested tables (``law.k = …`` is ``{"law": {"k": …}}``) as dotted keys;
    a range table is a value, not a nesting."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and not _is_range(v):
            out.update(_flatten(v, f"{key}."))
        else:
            out[key] = v
    return out


def _axis(value: Any, where: str) -> list[Any]:
    """An axis value as its list of values (a scalar is a one-value axis)."""
    if _is_range(value):
        try:
            return list(Range.model_validate(value).values())
        except ValidationError as exc:
            raise SweepSpecError(f"{where}: {_errors(exc)}") from None
    if isinstance(value, list):
        if not value:
            raise SweepSpecError(f"{where}: empty axis")
        return value
    return [value]


def _nest(dotted: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in dotted.items():
        head, _, rest = key.partition(".")
        if rest:
            out.setdefault(head, {})
            if not isinstance(out[head], dict):
                raise SweepSpecError(f"rig key {head!r} is set both whole and by its fields")
            out[head][rest] = value
        else:
            out[head] = value
    return out


def _fmt(v: object) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _rig_variants(spec: SweepSpec, base_dir: Path) -> tuple[RigVariant, ...]:
    try:
        base = profile_config(spec.rig.profile)
        base = with_overrides(base, spec.rig.base)
    except (ValueError, TypeError) as exc:
        raise SweepSpecError(f"rig.base: {exc}") from None
    files: list[tuple[str, RigConfig]] = [("", base)]
    if spec.rig.files is not None or spec.rig.drawn is not None:
        files = [(spec.rig.profile, base)] if spec.rig.include_base else []
        for i, name in enumerate(spec.rig.files or ()):
            path = (base_dir / name).resolve()
            try:
                rigfile = load_rig_file(path)
                file_profile, file_seed, overrides = rigfile.world_overrides()
                if file_profile is not None or file_seed is not None:
                    raise ValueError(
                        "[sim] profile and robot_seed are the sweep's: rig.profile, seeds"
                    )
                files.append((path.stem, with_overrides(base, overrides)))
            except (ValueError, TypeError) as exc:
                raise SweepSpecError(f"rig.files[{i}] ({name}): {exc}") from None
        if spec.rig.drawn is not None:
            drawn = draw_variants(spec.rig.drawn.seed, spec.rig.drawn.count, base)
            for i, sim in enumerate(drawn, start=1):
                files.append((f"drawn-{i}", with_overrides(base, sim)))
    values = _flatten(spec.rig.values)
    axes = {k: _axis(v, f"rig.values.{k}") for k, v in values.items()}
    variants: list[RigVariant] = []
    for stem, config in files:
        for combo in itertools.product(*axes.values()):
            params = tuple(zip(axes, combo, strict=True))
            try:
                rig = with_overrides(config, _nest(dict(params)))
            except (ValueError, TypeError) as exc:
                keys = ", ".join(f"rig.values.{k}" for k in axes)
                raise SweepSpecError(f"{keys} = {list(combo)}: {exc}") from None
            label = " ".join([stem] * bool(stem) + [f"{k}={_fmt(v)}" for k, v in params])
            variants.append(RigVariant(label or spec.rig.profile, rig, params))
    return tuple(variants)


_ALIASES = {"gain": "law.k", "kalman": "law.feedforward"}


def _controller_variants(spec: SweepSpec) -> tuple[ControllerVariant, ...]:
    out: list[ControllerVariant] = []
    labels: set[str] = set()
    for i, entry in enumerate(spec.controllers):
        where = f"controllers[{i}]"
        label = entry.label or entry.name
        if label in labels:
            raise SweepSpecError(f"{where}.label: {label!r} is used twice; give each a label")
        labels.add(label)
        overrides = {_ALIASES.get(k, k): v for k, v in _flatten(entry.overrides).items()}
        kind = CONTROLLERS.get(entry.name)
        if kind.config is None and overrides:
            raise SweepSpecError(
                f"{where}.overrides: the {entry.name} controller has no ControllerConfig"
            )
        gains: list[Any] = [None]
        if entry.gain is not None:
            gains = entry.gain.values() if isinstance(entry.gain, Range) else _axis(entry.gain, "")
        kalmans: list[Any] = _axis(entry.kalman, f"{where}.kalman")
        for alias, sugar, name in (("law.k", "gain", "gains"), ("law.feedforward", "kalman", "")):
            if alias in overrides:
                if getattr(entry, sugar) != ControllerEntry.model_fields[sugar].default:
                    raise SweepSpecError(f"{where}: {sugar} is set twice ({alias} in overrides)")
                values = _axis(overrides.pop(alias), f"{where}.overrides.{alias}")
                if name == "gains":
                    gains = values
                else:
                    kalmans = values
        for g in gains:
            if g is not None and not (
                isinstance(g, int | float) and not isinstance(g, bool) and g > 0
            ):
                raise SweepSpecError(f"{where}.gain: {g!r} is not a positive number")
        for kf in kalmans:
            if not isinstance(kf, bool):
                raise SweepSpecError(f"{where}.kalman: {kf!r} is not true or false")
        axes = {k: _axis(v, f"{where}.overrides.{k}") for k, v in overrides.items()}
        # the overrides are checked against the controller's configuration at its defaults
        base: ControllerConfig | None = None
        if kind.own_config is not None:
            base = kind.own_config(True)
        elif kind.config is not None:
            base = kind.config(2.3, True)  # any valid gain: the overrides are checked here
        for combo in itertools.product(*axes.values()):
            fixed = tuple(zip(axes, combo, strict=True))
            if base is not None:
                try:
                    apply_overrides(base, dict(fixed), what="ControllerConfig")
                except ValueError as exc:
                    raise SweepSpecError(f"{where}.overrides: {exc}") from None
            params = tuple((k, v) for k, v in fixed if len(axes[k]) > 1)
            for g, kf in itertools.product(gains, kalmans):
                out.append(
                    ControllerVariant(
                        label=label,
                        base=entry.name,
                        gain=None if g is None else float(g),
                        kalman=kf,
                        overrides=tuple((k, _hashable(v)) for k, v in fixed),
                        params=params,
                    )
                )
    return tuple(out)


def _hashable(v: object) -> object:
    if isinstance(v, list):
        return tuple(_hashable(x) for x in v)
    return v


def _cells(spec: SweepSpec) -> tuple[CellSpec, ...]:
    p = spec.protocols
    cells: list[CellSpec] = []
    if p.static is not None:
        if p.static.points is not None:
            for i, pt in enumerate(p.static.points):
                target = (float(pt[0]), float(pt[1]), float(pt[2]))
                cells.append(CellSpec("static", f"target {i}", i, target=target))
        else:
            assert p.static.targets is not None
            for i in range(p.static.targets):
                cells.append(
                    CellSpec(
                        "static",
                        f"target {i}",
                        i,
                        n_targets=p.static.targets,
                        targets_seed=p.static.targets_seed,
                    )
                )
    if p.conveyor is not None:
        speeds = (
            p.conveyor.speeds.values()
            if isinstance(p.conveyor.speeds, Range)
            else p.conveyor.speeds
        )
        for v in dict.fromkeys(speeds):
            cells.append(CellSpec("conveyor", f"{v:g} mm/s", speed=float(v)))
    if p.freehand is not None:
        for path in dict.fromkeys(p.freehand.paths):
            cells.append(CellSpec("freehand", path, path=path))
    return tuple(cells)


def to_plan(spec: SweepSpec, base_dir: Path = Path()) -> SweepPlan:
    """The crossed plan of a validated spec; rig files are read relative to
    ``base_dir``. Builds every rig and controller configuration, so a value a config
    refuses is reported here, before any work.

    Raises:
        SweepSpecError: naming the key.
    """
    try:
        trial_seeds, robot_seeds = _seeds(spec.seeds.trial), _seeds(spec.seeds.robot)
    except ValueError as exc:
        raise SweepSpecError(f"seeds: {exc}") from None
    plan = SweepPlan(
        name=spec.name,
        rigs=_rig_variants(spec, base_dir),
        robot_seeds=robot_seeds,
        controllers=_controller_variants(spec),
        cells=_cells(spec),
        trial_seeds=trial_seeds,
        preplan_spacing_mm=(spec.preplan.spacing_xy_mm, spec.preplan.spacing_z_mm),
        batch_size=spec.batch_size,
    )
    if plan.n_trials > _MAX_TRIALS:
        raise SweepSpecError(f"{plan.n_trials} trials; a sweep is limited to {_MAX_TRIALS}")
    return plan


_UNION_TAGS = {"constrained-float", "constrained-int", "float", "int", "bool", "str"}
# where an axis accepts a list, a range table or a scalar, pydantic reports each
# alternative; these say only that the value is not of the other kinds
_TYPE_ONLY = {
    "model_type",
    "dict_type",
    "list_type",
    "float_type",
    "float_parsing",
    "int_type",
    "int_parsing",
    "bool_type",
    "bool_parsing",
}


def _errors(exc: ValidationError) -> str:
    """pydantic's errors as ``key[index].key: message``, one per key (the alternatives
    of a union that only say "not this type" are dropped when another says more)."""
    by_loc: dict[str, list[tuple[str, str]]] = {}
    for err in exc.errors():
        loc = ""
        for x in err["loc"]:
            if isinstance(x, int):
                loc += f"[{x}]"
            elif err["type"] != "extra_forbidden" and ("[" in x or x in _UNION_TAGS):
                continue
            else:
                loc += f".{x}" if loc else x
        by_loc.setdefault(loc, []).append((err["type"], err["msg"]))
    specific = any(t not in _TYPE_ONLY for errs in by_loc.values() for t, _ in errs)
    parts = []
    for loc, errs in by_loc.items():
        useful = [m for t, m in errs if t not in _TYPE_ONLY] if specific else [errs[0][1]]
        for msg in dict.fromkeys(useful):
            parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts)


def load_sweep_spec(path: str | Path) -> tuple[SweepSpec, SweepPlan]:
    """Read, validate and expand a sweep spec file.

    Raises:
        SweepSpecError: unreadable TOML or an invalid spec (the message names the key).
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SweepSpecError(f"cannot read sweep spec {path}: {exc}") from None
    try:
        _check_finite(doc, "")
        spec = SweepSpec.model_validate(doc)
        return spec, to_plan(spec, path.parent)
    except ValidationError as exc:
        raise SweepSpecError(f"sweep spec {path}: {_errors(exc)}") from None
    except SweepSpecError as exc:
        raise SweepSpecError(f"sweep spec {path}: {exc}") from None
    except ValueError as exc:  # a plan the controller refuses (identical variants, …)
        raise SweepSpecError(f"sweep spec {path}: {exc}") from None


def describe(plan: SweepPlan) -> Sequence[str]:
    """One line per axis, for the summary printed before a sweep."""
    return [
        f"rigs ({len(plan.rigs)}): " + ", ".join(r.label for r in plan.rigs),
        f"robot seeds ({len(plan.robot_seeds)}): {list(plan.robot_seeds)}",
        f"controller variants ({len(plan.controllers)}): "
        + ", ".join(
            " ".join(
                [c.label]
                + ([f"k={c.gain:g}"] if c.gain is not None else [])
                + ([] if c.kalman else ["no KF"])
                + [f"{k}={_fmt(v)}" for k, v in c.params]
            )
            for c in plan.controllers
        ),
        f"protocol cells ({len(plan.cells)}): " + ", ".join(c.label for c in plan.cells),
        f"trial seeds ({len(plan.trial_seeds)}): {list(plan.trial_seeds)}",
    ]
