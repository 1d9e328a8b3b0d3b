"""The settings reference, docs/settings.md, generated from
:class:`csm_console.app.settings.Settings` so that it cannot drift from the model
(tests/tools/test_settings_reference.py compares the file with :func:`reference`).

Regenerate it with ``csm-console settings-reference > docs/settings.md``.
"""

from __future__ import annotations

import types
import typing
from pathlib import Path
from typing import Any

from annotated_types import Ge, Gt, Le, Lt
from pydantic import SecretStr
from pydantic.fields import FieldInfo

from csm_console.app.settings import Settings

__all__ = ["reference"]

HEADER = """\
# Settings reference

Generated from the console's settings model (`csm_console/app/settings.py`) by
`csm-console settings-reference > docs/settings.md`; a test fails when the two differ.

The console (`csm-console serve`) reads its settings from, highest first:

1. the command line: `--host`, `--port`, `--data-dir`, `--rig` (`rig_file`),
   `--viser-port`;
2. environment variables, each setting's name in capitals after `CSM_`
   (`CSM_PORT=8001`); a tuple is written as JSON (`CSM_ALLOWED_HOSTS='["lab-pc"]'`);
3. a TOML file of `name = value` lines, named by `--config FILE.toml` or by the
   environment variable `CSM_CONFIG`;
4. the defaults below.

An unknown key in the TOML file, or a value outside its range, is refused at start
with the setting's name. A rig file (docs/rig-files.md) describes the rig itself; where it names a
controller, a gain or the Kalman feed-forward (`[control]`), it wins over these.

| setting | environment variable | default | values | what it sets |
|---|---|---|---|---|
"""

FOOTER = """
Other environment variables: `CSM_CONFIG` (the TOML file above). The console sets
`OPENBLAS_NUM_THREADS`, `OMP_NUM_THREADS` and `MKL_NUM_THREADS` to 1 unless they are
set (one BLAS thread per process).
"""


def _type_name(annotation: Any) -> str:
    """The values a setting takes, from its annotation."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Literal:
        return " \\| ".join(f"`{a}`" for a in args)
    if origin in (typing.Union, types.UnionType):
        inner = [_type_name(a) for a in args if a is not type(None)]
        return " or ".join(inner) + " or none"
    if origin is tuple:
        return f"list of {_type_name(args[0])}"
    names = {bool: "true \\| false", int: "integer", float: "number", str: "text"}
    if annotation in names:
        return names[annotation]
    if annotation is Path:
        return "path"
    if annotation is SecretStr:
        return "secret text"
    return str(getattr(annotation, "__name__", annotation))


def _bounds(field: FieldInfo) -> str:
    """The range the model enforces (``≥ 0, ≤ 65535``), or ''."""
    parts = []
    for m in field.metadata:
        for kind, sign in ((Ge, "≥"), (Gt, ">"), (Le, "≤"), (Lt, "<")):
            if isinstance(m, kind):
                v = getattr(m, kind.__name__.lower())
                parts.append(f"{sign} {v:g}" if isinstance(v, float) else f"{sign} {v}")
    return ", ".join(parts)


def _default(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, tuple):
        return "`[" + ", ".join(f'"{v}"' for v in value) + "]`"
    if isinstance(value, str | Path):
        return f'`"{value}"`'
    return f"`{value:g}`" if isinstance(value, float) else f"`{value}`"


def reference() -> str:
    """docs/settings.md: one row per field of :class:`Settings`.

    Raises:
        ValueError: a setting has no description (the reference would not say what it is).
    """
    rows = []
    for name, field in Settings.model_fields.items():
        if not field.description:
            raise ValueError(
                f"the setting {name} has no description in csm_console/app/settings.py"
            )
        values = _type_name(field.annotation)
        if bounds := _bounds(field):
            values = f"{values}, {bounds}"
        env = f"`{Settings.model_config.get('env_prefix', '')}{name.upper()}`"
        what = field.description.replace("|", "\\|")
        rows.append(f"| `{name}` | {env} | {_default(field.default)} | {values} | {what} |")
    return HEADER + "\n".join(rows) + "\n" + FOOTER
