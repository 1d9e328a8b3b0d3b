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

The schema and the writer thread are :mod:`csm_console.app.store_writer`'s; the per-trial
CSV's columns and the table of trials as CSV or Parquet, :mod:`csm_console.app.store_exports`'s.
"""

from __future__ import annotations

import json
import math
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from csm_console.app.store_exports import csv_line, expand, iso_utc, sample_columns, trial_row
from csm_console.app.store_writer import FINISH_SQL, StoreWriter

__all__ = ["SampleRow", "StoreUnavailableError", "TrialStatus", "TrialStore"]

TrialStatus = str  # running | complete | cancelled | incomplete | failed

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


class StoreUnavailableError(RuntimeError):
    """The trial store cannot take writes now (its reason is the message)."""


class TrialStore(StoreWriter):
    """The trial database at ``path`` (created with its folder if missing): the writes
    the writer thread runs, and the reads."""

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
                con.execute(FINISH_SQL, values)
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
        yield csv_line([c.name for c in sample_columns(n_cameras)])
        for r in self.samples(trial_id):
            line: list[object] = [
                r["k"],
                r["t"],
                r["captured_at"],
                iso_utc(r["captured_at"]),
                r["state"],
            ]
            for name in ("s", "s_star", "e"):
                line += expand(r[name], 2 * n_cameras)
            line += expand(r["q"], 3) + expand(r["q_dot"], 3)
            line += [r["err_true_mm"], r["err_vms_mm"]]
            yield csv_line(line)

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
