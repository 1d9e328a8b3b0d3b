"""Generic overrides of frozen configuration dataclasses by field name.

``apply_overrides(config, {"law.k": 3.1, "feedforward_lead_s": 0.0})`` replaces fields
of ``config`` (nested dataclass fields through dotted keys) with
:func:`dataclasses.replace`, so every field a config gains later is reachable without
touching this module, and every value goes through the config's own validation.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypeVar

__all__ = ["apply_overrides", "field_paths"]

T = TypeVar("T")


def _as_field_value(current: object, value: object) -> object:
    """A TOML list becomes a tuple where the field holds a tuple (recursively)."""
    if isinstance(value, list) and isinstance(current, tuple):
        return tuple(
            _as_field_value(current[0] if current else (), v) if isinstance(v, list) else v
            for v in value
        )
    if isinstance(value, list):
        return tuple(tuple(v) if isinstance(v, list) else v for v in value)
    return value


def apply_overrides(config: T, overrides: Mapping[str, object], *, what: str = "") -> T:
    """``config`` with each ``"a.b.c": value`` of ``overrides`` replaced.

    Args:
        config: a (frozen) dataclass instance.
        overrides: dotted field paths → new values; a list is stored as a tuple.
        what: prefix of the key in error messages (e.g. ``"ControllerConfig"``).

    Raises:
        ValueError: an unknown or private field (the message names the dotted key), a
            table where the field is not a dataclass, or a value the config refuses.
    """
    nested: dict[str, dict[str, object]] = {}
    direct: dict[str, object] = {}
    prefix = f"{what}." if what else ""
    for key, value in overrides.items():
        head, _, rest = key.partition(".")
        names = {f.name for f in dataclasses.fields(config)}  # type: ignore[arg-type]
        if head not in names or head.startswith("_"):
            raise ValueError(f"unknown field '{prefix}{key}'; fields: {', '.join(sorted(names))}")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            direct[head] = _as_field_value(getattr(config, head), value)
    for head, sub in nested.items():
        current = getattr(config, head)
        if not dataclasses.is_dataclass(current) or isinstance(current, type):
            raise ValueError(f"field {prefix}{head!r} is not a table; cannot set {sorted(sub)}")
        if head in direct:
            raise ValueError(f"field {prefix}{head!r} is set both whole and by its fields")
        direct[head] = apply_overrides(current, sub, what=f"{prefix}{head}")
    try:
        out: T = dataclasses.replace(config, **direct)  # type: ignore[type-var]
    except (TypeError, ValueError) as exc:
        keys = ", ".join(f"{prefix}{k}" for k in direct)
        raise ValueError(f"{keys}: {exc}") from None
    return out


def field_paths(config: object, prefix: str = "") -> list[str]:
    """Every dotted field path of a dataclass instance (nested dataclasses expanded)."""
    out: list[str] = []
    for f in dataclasses.fields(config):  # type: ignore[arg-type]
        value: Any = getattr(config, f.name)
        path = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out += field_paths(value, f"{path}.")
        else:
            out.append(path)
    return out
