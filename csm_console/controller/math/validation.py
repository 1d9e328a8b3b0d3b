"""Construction-time checks shared by the frozen configuration dataclasses, and the
error class of bad input from outside the program (an operator's request, a file)."""

from __future__ import annotations

import math

__all__ = ["InputError", "require_numbers"]


class InputError(ValueError):
    """Bad input from outside the program: a request the console refuses with its reason
    (HTTP 422), nothing changed. Raise it only where the input is checked; any other
    exception, a ``ValueError`` from deep inside included, is a bug (HTTP 500)."""


def require_numbers(
    obj: object, *, positive: tuple[str, ...] = (), non_negative: tuple[str, ...] = ()
) -> None:
    """Raise ValueError unless each named attribute of ``obj`` is a finite real number,
    > 0 for ``positive`` and ≥ 0 for ``non_negative``."""
    cls = type(obj).__name__
    for names, strict, what in ((positive, True, "positive"), (non_negative, False, "≥ 0")):
        for name in names:
            value: object = getattr(obj, name)
            ok = (
                isinstance(value, int | float)
                and not isinstance(value, bool)
                and math.isfinite(value)
                and (value > 0 if strict else value >= 0)
            )
            if not ok:
                raise ValueError(f"{cls}.{name} must be finite and {what}; got {value!r}")
