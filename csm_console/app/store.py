"""Trial records in SQLite (stdlib sqlite3, WAL): one writer thread, readers on demand.

The control loop never waits on the disk: it hands rows to :meth:`TrialStore.append`,
which queues them; the writer thread commits at least every ``commit_interval_s``, so a
killed process loses at most that much. Trials still marked "running" when the store is
opened again were cut short by a crash and become "incomplete" (their samples are kept).

A write that fails (a full disk, a read-only file) is never silent: the transaction is
rolled back, every trial it touched is marked failed with the reason
(:meth:`TrialStore.failure`, which the runtime reads each cycle to end the trial), the
store's :meth:`health` carries the error until a later write succeeds, and a trial's
final status that could not be written is shown by the readers and written again after
the next successful commit. The writer thread survives the failure; should it ever end,
the next write starts a new one. :meth:`TrialStore.check` writes a probe row and waits
for its commit: the console calls it before it accepts a trial.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import queue
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

__all__ = [
    "Column",
    "SampleRow",
    "StoreHealth",
    "StoreUnavailableError",
    "TrialStatus",
    "TrialStore",
    "iso_utc",
    "sample_columns",
    "table_csv",
    "table_parquet",
    "trial_row",
]

log = logging.getLogger(__name__)

TrialStatus = str  # running | complete | cancelled | incomplete | failed

_SCHEMA = """
CREATE TABLE IF NOT EXISTS trials (
    id          INTEGER PRIMARY KEY,
    created     TEXT NOT NULL,
    protocol    TEXT NOT NULL,
    params      TEXT NOT NULL,            -- JSON
    config      TEXT NOT NULL,            -- JSON: the controller settings
    rig_id      TEXT NOT NULL,
    status      TEXT NOT NULL,
    message     TEXT NOT NULL DEFAULT '',
    metrics     TEXT NOT NULL DEFAULT '{}',
    duration_s  REAL,
    rig         TEXT NOT NULL DEFAULT '{}' -- JSON: the rig the trial ran on
);
CREATE TABLE IF NOT EXISTS samples (
    trial_id    INTEGER NOT NULL REFERENCES trials(id) ON DELETE CASCADE,
    k           INTEGER NOT NULL,          -- cycle index within the trial
    t           REAL NOT NULL,             -- s since the trial started
    state       TEXT NOT NULL,
    s           TEXT,                      -- JSON [u¹, v¹, u², v²], px
    s_star      TEXT,
    e           TEXT,
    q           TEXT NOT NULL,             -- JSON encoder angles, rad
    q_dot       TEXT NOT NULL,             -- JSON command, rad/s
    err_true_mm REAL,
    err_vms_mm  REAL,
    captured_at REAL,                      -- Unix s (wall clock) when the frames were taken
    PRIMARY KEY (trial_id, k)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS probe (            -- one row, rewritten by TrialStore.check
    id          INTEGER PRIMARY KEY CHECK (id = 1),
    at          TEXT NOT NULL
);
"""
# columns added after the first release: a database made before gets them, NULL
_ADDED = (
    ("trials", "rig", "TEXT NOT NULL DEFAULT '{}'"),
    ("samples", "captured_at", "REAL"),
)
_SAMPLE_COLUMNS = (
    "trial_id, k, t, state, s, s_star, e, q, q_dot, err_true_mm, err_vms_mm, captured_at"
)


@dataclass(frozen=True)
class SampleRow:
    """One cycle of a trial. Vectors are plain float lists (None where unknown)."""

    k: int
    t: float
    state: str
    s: list[float] | None
    s_star: list[float] | None
    e: list[float] | None
    q: list[float]
    q_dot: list[float]
    err_true_mm: float | None
    err_vms_mm: float | None
    captured_at: float | None = None  # Unix s (wall clock) when the frames were taken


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


def _vec(x: list[float] | None) -> str | None:
    return None if x is None else json.dumps([round(v, 5) for v in x])


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else x


def _finite_json(obj: Any) -> str:
    """JSON with non-finite numbers as null (SQLite JSON readers reject NaN)."""

    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    return json.dumps(clean(obj))


_Op = Callable[[sqlite3.Connection], object]


class StoreUnavailableError(RuntimeError):
    """The trial store cannot take writes now (its reason is the message)."""


@dataclass(frozen=True)
class StoreHealth:
    """The store's writes, as ``GET /api/status`` shows them (``storage``).

    Attributes:
        ok: the last write was committed (or nothing failed since the store opened).
        error: why the last write failed, while no later one has succeeded.
        last_error: the last failure since the store opened, and ``last_error_at`` when
            (UTC, ISO 8601), even once writes succeed again.
        failed_writes: transactions that failed since the store opened.
        writer_restarts: times the writer thread had to be started again.
    """

    ok: bool
    error: str | None
    last_error: str | None
    last_error_at: str | None
    failed_writes: int
    writer_restarts: int


@dataclass
class _Txn:
    """What the writer's open transaction holds: the trials it touched."""

    trials: set[int]
    since: float | None = None  # monotonic s of its first write (None: nothing to commit)


class TrialStore:
    """The trial database at ``path`` (created with its folder if missing)."""

    def __init__(self, path: Path, *, commit_interval_s: float = 0.5) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.commit_interval_s = commit_interval_s
        con = self._connect()
        with con:
            con.executescript(_SCHEMA)
            for table, column, decl in _ADDED:
                have = {r["name"] for r in con.execute(f"PRAGMA table_info({table})")}
                if column not in have:
                    con.execute(f"ALTER TABLE {table} ADD COLUMN {column} {decl}")
            con.execute(
                "UPDATE trials SET status = 'incomplete', message = "
                "'the console stopped while this trial ran' WHERE status = 'running'"
            )
            row = con.execute("SELECT COALESCE(MAX(id), 0) FROM trials").fetchone()
        con.close()
        self._next_id = int(row[0]) + 1
        self._id_lock = threading.Lock()
        self._ops: queue.SimpleQueue[tuple[_Op, Future[object], int | None] | None] = (
            queue.SimpleQueue()
        )
        self._failed: dict[int, str] = {}  # trial id → why its data could not be written
        self._unwritten: dict[int, tuple[object, ...]] = {}  # trial id → its finish's values
        self._error: str | None = None
        self._last_error: tuple[str, str] | None = None
        self._failed_writes = 0
        self._restarts = 0
        self._closed = False
        self._writer_lock = threading.Lock()
        self._writer = self._start_writer()

    def _connect(self) -> sqlite3.Connection:
        con = sqlite3.connect(self.path, timeout=10.0, check_same_thread=False)
        con.execute("PRAGMA journal_mode=WAL")
        con.execute("PRAGMA synchronous=NORMAL")
        con.execute("PRAGMA foreign_keys=ON")
        con.row_factory = sqlite3.Row
        return con

    # --- the writer -------------------------------------------------------------------
    def _start_writer(self) -> threading.Thread:
        thread = threading.Thread(target=self._write_loop, name="trial-store", daemon=True)
        thread.start()
        return thread

    def _write_loop(self) -> None:
        try:
            con = self._connect()
        except sqlite3.Error as exc:  # the next write tries again (a new writer)
            self._fail(_Txn(set()), exc)
            return
        txn = _Txn(set())
        try:
            while True:
                timeout = (
                    None
                    if txn.since is None
                    else max(0.0, txn.since + self.commit_interval_s - time.monotonic())
                )
                try:
                    item = self._ops.get(timeout=timeout)
                except queue.Empty:  # time to commit
                    pass
                else:
                    if item is None:
                        break
                    self._apply(con, txn, *item)
                if txn.since is not None and time.monotonic() - txn.since >= self.commit_interval_s:
                    self._commit(con, txn)
        finally:
            self._commit(con, txn)
            con.close()

    def _apply(
        self, con: sqlite3.Connection, txn: _Txn, op: _Op, fut: Future[object], trial: int | None
    ) -> None:
        """Run one queued write in the open transaction; a storage error rolls it back."""
        if trial is not None:
            txn.trials.add(trial)
        try:
            result = op(con)
        except sqlite3.Error as exc:  # the disk or the file refused: the whole batch is lost
            self._fail(txn, exc)
            _rollback(con)
            fut.set_exception(exc)
            return
        except Exception as exc:  # a refusal of the operation itself (reported, no rollback)
            fut.set_exception(exc)
            return
        if con.in_transaction:
            txn.since = txn.since if txn.since is not None else time.monotonic()
        else:  # the op committed itself
            self._committed(con, txn)
        fut.set_result(result)

    def _commit(self, con: sqlite3.Connection, txn: _Txn) -> None:
        if txn.since is None and not con.in_transaction:
            return
        try:
            con.commit()
        except sqlite3.Error as exc:
            self._fail(txn, exc)
            _rollback(con)
            return
        self._committed(con, txn)

    def _committed(self, con: sqlite3.Connection, txn: _Txn) -> None:
        """A commit went through: the error is over; write the finishes that failed."""
        txn.trials.clear()
        txn.since = None
        self._error = None
        for trial_id, values in list(self._unwritten.items()):
            try:
                with con:
                    con.execute(_FINISH, values)
            except sqlite3.Error:
                _rollback(con)
                return
            del self._unwritten[trial_id]

    def _fail(self, txn: _Txn, exc: BaseException) -> None:
        """A write failed: the trials of its transaction lost data; say so everywhere."""
        why = f"{type(exc).__name__}: {exc}"
        log.error("trial store: a write failed (%s); trials %s lose data", why, sorted(txn.trials))
        self._error = why
        self._last_error = (why, datetime.now(UTC).isoformat(timespec="seconds"))
        self._failed_writes += 1
        for trial in txn.trials:
            self._failed.setdefault(trial, why)
        txn.trials.clear()
        txn.since = None

    def _submit(self, op: _Op, trial: int | None = None) -> Future[object]:
        """Queue ``op`` for the writer (started again if it ever ended); ``trial``: the
        trial whose data it writes (marked failed if it cannot be written)."""
        if not self._closed and not self._writer.is_alive():
            with self._writer_lock:
                if not self._writer.is_alive():
                    self._restarts += 1
                    log.warning("trial store: the writer had ended; starting a new one")
                    self._writer = self._start_writer()
        fut: Future[object] = Future()
        self._ops.put((op, fut, trial))
        return fut

    def flush(self, timeout: float = 10.0) -> None:
        """Wait until everything queued so far is committed."""
        self._submit(lambda con: con.commit()).result(timeout)

    def close(self) -> None:
        """Commit what is queued and stop the writer."""
        self._closed = True
        if self._writer.is_alive():
            self._ops.put(None)
            self._writer.join(timeout=30.0)

    # --- health (any thread) ------------------------------------------------------------
    def failure(self, trial_id: int) -> str | None:
        """Why some of the trial's data could not be written, or None."""
        return self._failed.get(trial_id)

    def health(self) -> StoreHealth:
        last = self._last_error
        return StoreHealth(
            ok=self._error is None,
            error=self._error,
            last_error=None if last is None else last[0],
            last_error_at=None if last is None else last[1],
            failed_writes=self._failed_writes,
            writer_restarts=self._restarts,
        )

    def check(self, timeout: float = 3.0) -> None:
        """Write a probe row and wait for its commit: the store takes writes now.

        Raises:
            StoreUnavailableError: the write failed, or did not commit within ``timeout`` s.
        """
        stamp = datetime.now(UTC).isoformat(timespec="seconds")

        def op(con: sqlite3.Connection) -> None:
            con.execute("INSERT OR REPLACE INTO probe (id, at) VALUES (1, ?)", (stamp,))
            con.commit()

        try:
            self._submit(op).result(timeout)
        except TimeoutError:
            raise StoreUnavailableError(
                f"the trial store did not answer within {timeout:g} s"
            ) from None
        except sqlite3.Error as exc:
            raise StoreUnavailableError(f"the trial store cannot write: {exc}") from None

    # --- writes (from any thread; none of them waits on the disk) ---------------------------
    def create_trial(
        self,
        protocol: str,
        params: dict[str, Any],
        config: dict[str, Any],
        rig_id: str,
        rig: dict[str, Any] | None = None,
    ) -> int:
        """A new running trial; ``rig`` describes the rig beyond its id (the sidecar)."""
        with self._id_lock:
            trial_id = self._next_id
            self._next_id += 1
        created = datetime.now(UTC).isoformat(timespec="seconds")
        row = (
            trial_id,
            created,
            protocol,
            _finite_json(params),
            _finite_json(config),
            rig_id,
            _finite_json(rig or {}),
        )

        def op(con: sqlite3.Connection) -> None:
            con.execute(
                "INSERT INTO trials (id, created, protocol, params, config, rig_id, rig, status) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, 'running')",
                row,
            )
            con.commit()  # readers see the trial at once

        self._submit(op, trial_id)
        return trial_id

    def append(self, trial_id: int, row: SampleRow) -> None:
        values = (
            trial_id,
            row.k,
            row.t,
            row.state,
            _vec(row.s),
            _vec(row.s_star),
            _vec(row.e),
            _vec(row.q),
            _vec(row.q_dot),
            _num(row.err_true_mm),
            _num(row.err_vms_mm),
            _num(row.captured_at),
        )
        self._submit(
            lambda con: con.execute(
                f"INSERT INTO samples ({_SAMPLE_COLUMNS}) VALUES ({', '.join('?' * 12)})",
                values,
            ),
            trial_id,
        )

    def finish(
        self,
        trial_id: int,
        status: TrialStatus,
        metrics: dict[str, float],
        duration_s: float,
        message: str = "",
    ) -> None:
        """The trial's end. Should it fail to be written, readers show it all the same
        and it is written again after the next successful commit (never lost while the
        console runs)."""
        values = (status, _finite_json(metrics), duration_s, message, trial_id)

        def op(con: sqlite3.Connection) -> None:  # (_unwritten: the writer's thread only)
            try:
                con.execute(_FINISH, values)
                con.commit()
            except sqlite3.Error:
                self._unwritten[trial_id] = values
                raise
            self._unwritten.pop(trial_id, None)

        self._submit(op)  # (not marked failed if it fails: it is written again)

    def delete(self, trial_id: int, timeout: float = 3.0) -> bool:
        """Delete a trial that is not running. Returns False if there is none.

        Raises:
            RuntimeError: the trial is running.
            StoreUnavailableError: the store could not delete it (within ``timeout`` s).
        """

        def op(con: sqlite3.Connection) -> bool:
            row = con.execute("SELECT status FROM trials WHERE id = ?", (trial_id,)).fetchone()
            if row is None:
                return False
            if row["status"] == "running" and trial_id not in self._unwritten:
                raise RuntimeError(f"trial {trial_id} is running; cancel it first")
            con.execute("DELETE FROM samples WHERE trial_id = ?", (trial_id,))
            con.execute("DELETE FROM trials WHERE id = ?", (trial_id,))
            con.commit()
            self._failed.pop(trial_id, None)
            self._unwritten.pop(trial_id, None)
            return True

        try:
            return bool(self._submit(op).result(timeout))
        except TimeoutError:
            raise StoreUnavailableError(
                f"the trial store did not answer within {timeout:g} s"
            ) from None
        except sqlite3.Error as exc:
            raise StoreUnavailableError(
                f"the trial store could not delete trial {trial_id}: {exc}"
            ) from None

    # --- reads (a connection per call: WAL readers never block the writer) --------------------
    def _read(self) -> sqlite3.Connection:
        con = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, timeout=10.0)
        con.row_factory = sqlite3.Row
        return con

    def _trial_dict(self, row: sqlite3.Row, n_samples: int) -> dict[str, Any]:
        """A trial's row, with what the database does not hold yet: a final status that
        could not be written, data that was lost."""
        trial = self._row_dict(row, n_samples)
        unwritten = self._unwritten.get(trial["id"])
        if unwritten is not None and trial["status"] == "running":
            status, metrics, duration_s, message, _ = unwritten
            trial.update(
                status=status,
                metrics=json.loads(str(metrics)),
                duration_s=duration_s,
                message=message,
            )
        lost = self._failed.get(trial["id"])
        if lost is not None:
            trial["status"] = "failed"
            note = f"not all of it could be stored ({lost})"
            if note not in trial["message"]:
                trial["message"] = f"{trial['message']}; {note}" if trial["message"] else note
        return trial

    @staticmethod
    def _row_dict(row: sqlite3.Row, n_samples: int) -> dict[str, Any]:
        return {
            "id": row["id"],
            "created": row["created"],
            "protocol": row["protocol"],
            "params": json.loads(row["params"]),
            "config": json.loads(row["config"]),
            "rig_id": row["rig_id"],
            "rig": json.loads(row["rig"]),
            "status": row["status"],
            "message": row["message"],
            "metrics": json.loads(row["metrics"]),
            "duration_s": row["duration_s"],
            "n_samples": n_samples,
        }

    def list_trials(self) -> list[dict[str, Any]]:
        con = self._read()
        try:
            rows = con.execute(
                "SELECT t.*, (SELECT COUNT(*) FROM samples s WHERE s.trial_id = t.id) AS n "
                "FROM trials t ORDER BY t.id DESC"
            ).fetchall()
            return [self._trial_dict(r, r["n"]) for r in rows]
        finally:
            con.close()

    def get_trial(self, trial_id: int) -> dict[str, Any] | None:
        con = self._read()
        try:
            row = con.execute("SELECT * FROM trials WHERE id = ?", (trial_id,)).fetchone()
            if row is None:
                return None
            n = con.execute(
                "SELECT COUNT(*) FROM samples WHERE trial_id = ?", (trial_id,)
            ).fetchone()[0]
            return self._trial_dict(row, n)
        finally:
            con.close()

    def samples(self, trial_id: int) -> Iterator[sqlite3.Row]:
        con = self._read()
        try:
            yield from con.execute(
                "SELECT * FROM samples WHERE trial_id = ? ORDER BY k", (trial_id,)
            )
        finally:
            con.close()

    def series(self, trial_id: int, max_points: int = 2000) -> dict[str, list[float | None]]:
        """The trial's error series, every n-th cycle so that at most ``max_points``."""
        rows = list(self.samples(trial_id))
        step = max(1, math.ceil(len(rows) / max_points))
        out: dict[str, list[float | None]] = {
            "t": [],
            "e_px": [],
            "err_true_mm": [],
            "err_vms_mm": [],
        }
        for r in rows[::step]:
            e = json.loads(r["e"]) if r["e"] else None
            out["t"].append(r["t"])
            out["e_px"].append(max(abs(v) for v in e) if e else None)
            out["err_true_mm"].append(r["err_true_mm"])
            out["err_vms_mm"].append(r["err_vms_mm"])
        return out

    def csv(self, trial_id: int, n_cameras: int) -> Iterator[str]:
        """Every recorded cycle as CSV lines (header first, :func:`sample_columns`);
        vectors expanded per axis, unknown values empty."""
        yield _csv_line([c.name for c in sample_columns(n_cameras)])
        for r in self.samples(trial_id):
            line: list[object] = [
                r["k"],
                r["t"],
                r["captured_at"],
                iso_utc(r["captured_at"]),
                r["state"],
            ]
            for name in ("s", "s_star", "e"):
                line += _expand(r[name], 2 * n_cameras)
            line += _expand(r["q"], 3) + _expand(r["q_dot"], 3)
            line += [r["err_true_mm"], r["err_vms_mm"]]
            yield _csv_line(line)

    def sidecar(self, trial_id: int, n_cameras: int) -> dict[str, Any] | None:
        """The metadata that belongs beside a trial's CSV: what produced it (controller,
        its configuration, protocol and its parameters, seed, rig) and what each column
        means (None if there is no such trial)."""
        trial = self.get_trial(trial_id)
        if trial is None:
            return None
        return {
            "trial": trial["id"],
            "csv": f"trial-{trial['id']}.csv",
            "started_at": trial["created"],
            "status": trial["status"],
            "message": trial["message"],
            "protocol": trial["protocol"],
            "params": trial["params"],
            "seed": trial["params"].get("seed"),
            "controller": trial["config"].get("controller"),
            "config": trial["config"],
            "rig_id": trial["rig_id"],
            "rig": trial["rig"],
            "metrics": trial["metrics"],
            "duration_s": trial["duration_s"],
            "n_samples": trial["n_samples"],
            "columns": [vars(c) for c in sample_columns(n_cameras)],
        }

    def trial_table(self) -> list[dict[str, Any]]:
        """One flat row per trial, oldest first: :func:`trial_row`."""
        return [trial_row(t) for t in reversed(self.list_trials())]


_FINISH = "UPDATE trials SET status = ?, metrics = ?, duration_s = ?, message = ? WHERE id = ?"


def _rollback(con: sqlite3.Connection) -> None:
    try:
        con.rollback()
    except sqlite3.Error:  # nothing to roll back, or the file is gone: the next write says
        pass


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
        [_csv_line(columns)] + [_csv_line([_cell(r.get(c)) for c in columns]) for r in rows]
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


def _expand(text: str | None, n: int) -> list[object]:
    values: list[object] = json.loads(text) if text else [None] * n
    return values


def _csv_line(values: Sequence[object]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(["" if v is None else v for v in values])
    return buf.getvalue()
