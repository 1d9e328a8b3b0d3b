"""The trial store's exports: the per-trial CSV's columns, a trial as one flat row, and
the table of every trial as CSV or Parquet (``GET /api/trials.csv``, ``.parquet``)."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

__all__ = [
    "Column",
    "csv_line",
    "expand",
    "iso_utc",
    "sample_columns",
    "table_columns",
    "table_csv",
    "table_parquet",
    "trial_row",
]


@dataclass(frozen=True)
class Column:
    """One column of the per-trial CSV: its name (unit last), unit and meaning."""

    name: str
    unit: str
    description: str


def sample_columns(n_cameras: int) -> list[Column]:
    """The per-trial CSV's columns in order (docs/api.md lists them too)."""
    cols = [
        Column("k", "", "cycle index within the trial, from 0"),
        Column("t_s", "s", "time since the trial started (the control loop's clock)"),
        Column("captured_at_unix_s", "s", "when the cycle's frames were captured, Unix time"),
        Column("captured_at_iso", "", "the same instant, ISO 8601 UTC with microseconds"),
        Column("state", "", "the console's state in that cycle (tracking, holding, lost, …)"),
    ]
    for name, what in (
        ("s", "marker image point"),
        ("s_star", "target image point s*"),
        ("e", "image error s* − s"),
    ):
        for c in range(n_cameras):
            for ax in ("u", "v"):
                cols.append(Column(f"{name}{c}_{ax}_px", "px", f"{what}, camera {c}, {ax}"))
    cols += [Column(f"q{i}_rad", "rad", f"encoder angle of joint {i}") for i in range(3)]
    cols += [Column(f"qdot{i}_rad_s", "rad/s", f"commanded speed of joint {i}") for i in range(3)]
    cols += [
        Column("err_true_mm", "mm", "ground-truth distance end effector ↔ target (simulation)"),
        Column("err_vms_mm", "mm", "the same distance measured by the cameras (VMS)"),
    ]
    return cols


def iso_utc(unix_s: float | None) -> str | None:
    """``unix_s`` as ISO 8601 UTC with microseconds (None stays None)."""
    if unix_s is None:
        return None
    return datetime.fromtimestamp(unix_s, UTC).isoformat(timespec="microseconds")


def trial_row(trial: dict[str, Any]) -> dict[str, Any]:
    """A trial as one flat row: id, protocol, status, controller, seed, rig id, start time
    (ISO and Unix s), duration, then ``param_<name>`` for each protocol parameter,
    ``config_<field>`` for each controller setting and ``metric_<name>`` for each metric.
    Vector parameters (``target_mm``) are split per axis (``param_target_x_mm``…)."""
    created = datetime.fromisoformat(trial["created"])
    row: dict[str, Any] = {
        "id": trial["id"],
        "protocol": trial["protocol"],
        "status": trial["status"],
        "controller": trial["config"].get("controller"),
        "seed": trial["params"].get("seed"),
        "rig_id": trial["rig_id"],
        "started_at_iso": trial["created"],
        "started_at_unix_s": created.timestamp(),
        "duration_s": trial["duration_s"],
        "n_samples": trial["n_samples"],
    }
    for name, value in trial["params"].items():
        if name in ("protocol", "seed"):
            continue
        if isinstance(value, list) and len(value) == 3 and name.endswith("_mm"):
            stem = name[: -len("_mm")]
            for axis, v in zip("xyz", value, strict=True):
                row[f"param_{stem}_{axis}_mm"] = v
        else:
            row[f"param_{name}"] = value
    for name, value in trial["config"].items():
        row[f"config_{name}"] = value
    for name, value in trial["metrics"].items():
        row[f"metric_{name}"] = value
    return row


def table_columns(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Every column of ``rows`` in first-seen order (trials differ in their parameters)."""
    seen: dict[str, None] = {}
    for row in rows:
        seen.update(dict.fromkeys(row))
    return list(seen)


def table_csv(rows: Sequence[dict[str, Any]]) -> str:
    """``rows`` (:func:`trial_row`) as CSV, a column's absent values empty."""
    columns = table_columns(rows)
    return "".join(
        [csv_line(columns)] + [csv_line([_cell(r.get(c)) for c in columns]) for r in rows]
    )


def table_parquet(rows: Sequence[dict[str, Any]]) -> bytes:
    """``rows`` (:func:`trial_row`) as a Parquet file (pyarrow infers each column's type;
    absent values are nulls)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = table_columns(rows)
    table = pa.Table.from_pylist([{c: r.get(c) for c in columns} for r in rows])
    buf = pa.BufferOutputStream()
    pq.write_table(table, buf)
    data: bytes = buf.getvalue().to_pybytes()
    return data


def _cell(value: object) -> object:
    return json.dumps(value) if isinstance(value, list | dict) else value


def expand(text: str | None, n: int) -> list[object]:
    values: list[object] = json.loads(text) if text else [None] * n
    return values


def csv_line(values: Sequence[object]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(["" if v is None else v for v in values])
    return buf.getvalue()
