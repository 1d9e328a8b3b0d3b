"""The trial store's SQLite side: its schema (and the columns added since the first
release), and the one writer thread that runs every write in a transaction it commits at
least every ``commit_interval_s``.

A write that fails (a full disk, a read-only file) rolls the transaction back and marks
every trial it touched failed with the reason (:meth:`StoreWriter.failure`); the
writer's :meth:`~StoreWriter.health` carries the error until a later write succeeds, and
a trial's final status that could not be written (``_unwritten``) is written again after
the next successful commit. The writer thread survives the failure; should it ever end,
the next write starts a new one. :class:`csm_console.app.store.TrialStore` builds its
writes and reads on it.
"""

from __future__ import annotations

import logging
import queue
import sqlite3
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

__all__ = ["FINISH_SQL", "Op", "StoreHealth", "StoreWriter", "rollback"]

log = logging.getLogger("csm_console.app.store")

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

# a trial's end (status, metrics, duration_s, message, id); written again if it failed
FINISH_SQL = "UPDATE trials SET status = ?, metrics = ?, duration_s = ?, message = ? WHERE id = ?"

Op = Callable[[sqlite3.Connection], object]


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


class StoreWriter:
    """The database at ``path`` (created with its folder if missing, its schema brought
    up to date, trials left "running" by a crash marked "incomplete") and its writer."""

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
        self._ops: queue.SimpleQueue[tuple[Op, Future[object], int | None] | None] = (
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
        self, con: sqlite3.Connection, txn: _Txn, op: Op, fut: Future[object], trial: int | None
    ) -> None:
        """Run one queued write in the open transaction; a storage error rolls it back."""
        if trial is not None:
            txn.trials.add(trial)
        try:
            result = op(con)
        except sqlite3.Error as exc:  # the disk or the file refused: the whole batch is lost
            self._fail(txn, exc)
            rollback(con)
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
            rollback(con)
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
                    con.execute(FINISH_SQL, values)
            except sqlite3.Error:
                rollback(con)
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

    def _submit(self, op: Op, trial: int | None = None) -> Future[object]:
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


def rollback(con: sqlite3.Connection) -> None:
    try:
        con.rollback()
    except sqlite3.Error:  # nothing to roll back, or the file is gone: the next write says
        pass
