"""The loop host: the control loop's thread, the one-writer call queue into it, and the
immutable per-cycle snapshot it publishes (latest value, many readers).

Operator actions never touch controller state from a web thread: they are queued with
:meth:`LoopHost.call` and run at the start of the next cycle, on the loop thread
(:meth:`LoopHost._run_commands`), so every mutation happens in one place and the loop
never takes a lock the web layer holds. Testable without a thread: run the queued calls
and publish snapshots by hand.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import TypeVar

from csm_console.app.snapshot import Snapshot
from csm_console.controller.math.validation import InputError

__all__ = ["ConflictError", "LoopHost"]

log = logging.getLogger(__name__)
T = TypeVar("T")


class ConflictError(RuntimeError):
    """The action is not allowed in the current state (HTTP 409); says what to do."""


class LoopHost:
    """Thread, call queue and snapshots of one control loop (the runtime's base)."""

    def __init__(self) -> None:
        self._commands: queue.SimpleQueue[tuple[Callable[[], object], Future[object]]] = (
            queue.SimpleQueue()
        )
        self._seq = 0
        self._snapshot: Snapshot | None = None
        self._snapshot_cond = threading.Condition()
        self._listeners: list[Callable[[Snapshot], None]] = []
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None

    def _halt_on_bug(self, exc: Exception) -> None:
        """An action raised something other than a refusal (the runtime latches a fault)."""

    def call(self, fn: Callable[[], T], timeout: float = 5.0) -> T:
        """Run ``fn`` on the loop thread at the start of the next cycle and return its
        result (its exception propagates)."""
        if self._thread is None or not self._thread.is_alive():
            raise ConflictError("the control loop is not running")
        result: T = self.submit(fn).result(timeout)  # type: ignore[assignment]
        return result

    def submit(self, fn: Callable[[], object]) -> Future[object]:
        """Queue ``fn`` for the loop thread's next cycle; its future holds the result."""
        fut: Future[object] = Future()
        self._commands.put((fn, fut))
        return fut

    def _run_commands(self) -> None:
        while True:
            try:
                fn, fut = self._commands.get_nowait()
            except queue.Empty:
                return
            try:
                fut.set_result(fn())
            except (InputError, ConflictError) as exc:  # refused: nothing was changed
                fut.set_exception(exc)
            except Exception as exc:  # a bug: the action may be half done, so halt
                log.exception("operator action failed: halting the robot")
                self._halt_on_bug(exc)
                fut.set_exception(exc)

    def _fail_pending_commands(self) -> None:
        while True:
            try:
                _, fut = self._commands.get_nowait()
            except queue.Empty:
                return
            fut.set_exception(ConflictError("the control loop is not running"))

    def next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def publish(self, snap: Snapshot) -> None:
        """Publish the cycle's snapshot (loop thread): readers see it whole, listeners
        are called in turn."""
        with self._snapshot_cond:
            self._snapshot = snap
            self._snapshot_cond.notify_all()
        for listener in self._listeners:
            listener(snap)

    # --- readers (any thread) ------------------------------------------------------------------
    @property
    def snapshot(self) -> Snapshot | None:
        return self._snapshot

    def wait_snapshot(self, after_seq: int, timeout: float) -> Snapshot | None:
        """The newest snapshot newer than ``after_seq``, waiting up to ``timeout`` s."""
        with self._snapshot_cond:
            self._snapshot_cond.wait_for(
                lambda: self._snapshot is not None and self._snapshot.seq > after_seq, timeout
            )
            snap = self._snapshot
        return snap if snap is not None and snap.seq > after_seq else None

    def add_listener(self, fn: Callable[[Snapshot], None]) -> None:
        """Call ``fn(snapshot)`` on the loop thread after every cycle: it must not block."""
        self._listeners.append(fn)
