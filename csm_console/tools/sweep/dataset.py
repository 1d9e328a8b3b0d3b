"""The sweep's Parquet dataset: its schema, the sink that appends rows, and reading it.

A sweep's rows are written as they arrive, one Parquet file per flush (``part-*.parquet``,
each renamed into place whole), so a killed sweep keeps what it finished;
:func:`finished_keys` tells a re-run which trials already have an ``ok`` row.
"""

from __future__ import annotations

import json
import math
import os
import time
import uuid
from collections.abc import Iterable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

from csm_console.tools.sweep.plan import Trial

if TYPE_CHECKING:
    import pyarrow as pa


__all__ = [
    "finished_keys",
    "read_dataset",
]


def _fixed_schema() -> pa.Schema:
    import pyarrow as pa

    ts = pa.timestamp("ms", tz="UTC")
    s, f, i, b = pa.string(), pa.float64(), pa.int64(), pa.bool_()
    return pa.schema(
        [
            ("key", s),
            ("status", s),
            ("error", s),
            ("sweep", s),
            ("controller", s),
            ("controller_base", s),
            ("gain", f),
            ("gain_default", b),
            ("kalman", b),
            ("overrides", s),
            ("protocol", s),
            ("cell", s),
            ("target_index", i),
            ("target_x_mm", f),
            ("target_y_mm", f),
            ("target_z_mm", f),
            ("speed_mm_s", f),
            ("path", s),
            ("rig", s),
            ("rig_params", s),
            ("rig_hash", s),
            ("robot_seed", i),
            ("trial_seed", i),
            ("noise_seed", i),
            ("preplan_key", s),
            ("preplan_spacing_mm", s),
            ("error_mm", f),
            ("vms_error_mm", f),
            ("final_mm", f),
            ("vms_final_mm", f),
            ("duration_s", f),
            ("completed", b),
            ("fault", b),
            ("rebound_mm", f),
            ("oscillation_mm", f),
            ("swings", i),
            ("max_error_after_half_mm", f),
            ("reach_bound_mm", f),
            ("cycles", i),
            ("dq_mean_rad_s", f),
            ("dq_p99_rad_s", f),
            ("qddot_rms_rad_s2", f),
            ("clipped_cycles", i),
            ("metrics", s),
            ("wall_s", f),
            ("cpu_s", f),
            ("worker", s),
            ("code_version", s),
            ("git_commit", s),
            ("versions", s),
            ("started_at", ts),
            ("finished_at", ts),
        ]
    )


def _axis_value(value: object) -> object:
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return json.dumps(value, default=list)


def _schema(trials: Sequence[Trial]) -> pa.Schema:
    """The fixed columns and one typed column per axis parameter (``ctrl.*``,
    ``rig.*``): bool, float64 for numbers, else string (JSON for tuples)."""
    import pyarrow as pa

    schema = _fixed_schema()
    values: dict[str, list[object]] = {}
    for t in trials:
        for k, v in t.params:
            if k.startswith(("ctrl.", "rig.")):
                values.setdefault(k, []).append(v)
    for name, vs in values.items():
        if all(isinstance(v, bool) for v in vs):
            typ = pa.bool_()
        elif all(isinstance(v, int | float) and not isinstance(v, bool) for v in vs):
            typ = pa.float64()
        else:
            typ = pa.string()
        schema = schema.append(pa.field(name, typ))
    return schema


def _normalise(row: Mapping[str, object], schema: pa.Schema) -> dict[str, object]:
    import pyarrow as pa

    out: dict[str, object] = {}
    for fld in schema:
        v = row.get(fld.name)
        if fld.name.startswith(("ctrl.", "rig.")):
            if pa.types.is_string(fld.type):
                v = None if v is None else str(_axis_value(v))
            elif pa.types.is_floating(fld.type) and v is not None:
                v = float(v)  # type: ignore[arg-type]
        elif isinstance(v, float) and not math.isfinite(v):
            v = None  # Parquet null: "not measured" (e.g. a marker never seen)
        out[fld.name] = v
    return out


class _ParquetSink:
    """Buffers rows and writes them as one Parquet file per flush (atomically: a
    hidden temporary file renamed into place), at most every ``flush_s`` seconds."""

    def __init__(self, directory: Path, schema: pa.Schema, flush_s: float) -> None:
        self.directory = directory
        self.schema = schema
        self.flush_s = flush_s
        self.run_id = f"{datetime.now(UTC):%Y%m%dT%H%M%S}-{uuid.uuid4().hex[:6]}"
        self.rows: list[dict[str, object]] = []
        self.files: list[Path] = []
        self.last = time.monotonic()
        directory.mkdir(parents=True, exist_ok=True)

    def add(self, rows: Iterable[Mapping[str, object]]) -> None:
        self.rows += [_normalise(r, self.schema) for r in rows]
        if time.monotonic() - self.last >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.last = time.monotonic()
        if not self.rows:
            return
        table = pa.Table.from_pylist(self.rows, schema=self.schema)
        path = self.directory / f"part-{self.run_id}-{len(self.files):05d}.parquet"
        tmp = self.directory / f".{path.name}.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, path)
        self.files.append(path)
        self.rows = []


def _part_files(directory: Path) -> list[Path]:
    return sorted(directory.glob("part-*.parquet")) if directory.is_dir() else []


def read_dataset(directory: str | Path, columns: Sequence[str] | None = None) -> pa.Table:
    """Every row of a sweep dataset (all part files, columns unified across runs of
    different specs; missing ones are null). Plain Parquet: ``pandas.read_parquet`` or
    ``polars.read_parquet`` read the same directory."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = []
    for path in _part_files(Path(directory)):
        names = pq.read_schema(path).names
        cols = None if columns is None else [c for c in columns if c in names]
        tables.append(pq.read_table(path, columns=cols))
    if not tables:
        return _fixed_schema().empty_table()
    return pa.concat_tables(tables, promote_options="permissive")


def finished_keys(directory: str | Path) -> set[str]:
    """Keys of the trials that have an ``ok`` row in the dataset."""
    table = read_dataset(directory, columns=["key", "status"])
    return {
        k
        for k, s in zip(table["key"].to_pylist(), table["status"].to_pylist(), strict=True)
        if s == "ok"
    }
