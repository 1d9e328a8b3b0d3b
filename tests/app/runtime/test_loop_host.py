"""The loop host (csm_console.app.runtime.host) without a thread: queued calls run where the loop
would run them, snapshots are published whole."""

from __future__ import annotations

from typing import Any

import pytest

from csm_console.app.runtime.host import ConflictError, LoopHost
from csm_console.controller.math.validation import InputError


class Host(LoopHost):
    def __init__(self) -> None:
        super().__init__()
        self.halted: list[Exception] = []

    def _halt_on_bug(self, exc: Exception) -> None:
        self.halted.append(exc)


def test_calls_run_in_order_on_the_loop_side_and_refusals_do_not_halt() -> None:
    host, done = Host(), []
    ok = host.submit(lambda: done.append(1) or "one")
    refused = host.submit(lambda: (_ for _ in ()).throw(ConflictError("not now")))
    bad_input = host.submit(lambda: (_ for _ in ()).throw(InputError("bad")))
    assert done == [] and not ok.done()  # nothing runs until the loop takes the queue
    host._run_commands()
    assert ok.result() == "one" and done == [1]
    with pytest.raises(ConflictError):
        refused.result()
    with pytest.raises(InputError):
        bad_input.result()
    assert host.halted == []


def test_a_bug_in_an_action_halts() -> None:
    host = Host()
    fut = host.submit(lambda: 1 / 0)
    host._run_commands()
    with pytest.raises(ZeroDivisionError):
        fut.result()
    assert len(host.halted) == 1


def test_call_needs_the_loop_thread_and_pending_calls_fail_when_it_ends() -> None:
    host = Host()
    with pytest.raises(ConflictError, match="not running"):
        host.call(lambda: None)
    fut = host.submit(lambda: None)
    host._fail_pending_commands()
    with pytest.raises(ConflictError):
        fut.result()


def test_snapshots_latest_value_to_readers_and_listeners() -> None:
    host, heard = Host(), []
    host.add_listener(heard.append)
    assert host.wait_snapshot(0, timeout=0.01) is None
    snaps: list[Any] = []
    for _ in range(3):
        snap = type("Snap", (), {"seq": host.next_seq()})()
        snaps.append(snap)
        host.publish(snap)  # type: ignore[arg-type]
    assert host.snapshot is snaps[-1] and heard == snaps
    assert host.wait_snapshot(1, timeout=0.01) is snaps[-1]  # the newest, not the next
    assert host.wait_snapshot(3, timeout=0.01) is None
