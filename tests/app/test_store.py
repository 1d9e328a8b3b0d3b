"""The SQLite trial store: round trip, CSV, and a process killed in the middle of a trial."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from app.store import SampleRow, TrialStore


def _row(k: int) -> SampleRow:
    return SampleRow(
        k=k,
        t=0.048 * k,
        state="tracking",
        s=[1.0, 2.0, 3.0, 4.0],
        s_star=[1.5, 2.5, 3.5, 4.5],
        e=[0.5, 0.5, 0.5, 0.5],
        q=[0.1, 0.2, 0.3],
        q_dot=[0.0, 0.0, 0.01],
        err_true_mm=0.3,
        err_vms_mm=None,
    )


def test_round_trip_and_csv(tmp_path: Path) -> None:
    store = TrialStore(tmp_path / "t.sqlite3")
    tid = store.create_trial("static", {"target_mm": [0, 0, -400]}, {"gain": 5.0}, "rig")
    for k in range(10):
        store.append(tid, _row(k))
    store.finish(tid, "complete", {"final_mm": 0.3, "bad": float("nan")}, 0.43)
    store.flush()
    trial = store.get_trial(tid)
    assert trial is not None
    assert trial["status"] == "complete" and trial["n_samples"] == 10
    assert trial["metrics"] == {"final_mm": 0.3, "bad": None}
    assert store.series(tid)["e_px"] == [0.5] * 10
    lines = list(store.csv(tid, n_cameras=2))
    assert lines[0].startswith("k,t,state,s0_u,s0_v,s1_u,s1_v,s_star0_u")
    assert lines[1].strip().endswith(",0.3,")  # err_vms_mm unknown: empty
    assert len(lines) == 11
    assert store.delete(tid) and store.get_trial(tid) is None and not store.delete(tid)
    store.close()


WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from app.store import SampleRow, TrialStore
    store = TrialStore(Path(sys.argv[1]))
    tid = store.create_trial("conveyor", {"speed_mm_s": 95}, {}, "rig")
    k = 0
    while True:  # one cycle every 10 ms until killed
        store.append(tid, SampleRow(k, 0.01 * k, "tracking", None, None, None,
                                    [0, 0, 0], [0, 0, 0], 1.0, None))
        print(k, flush=True)
        k += 1
        time.sleep(0.01)
    """
)


def test_a_killed_process_loses_at_most_a_second(tmp_path: Path) -> None:
    db = tmp_path / "t.sqlite3"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(db)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert proc.stdout is not None
    last = -1
    deadline = time.monotonic() + 30
    while last < 250 and time.monotonic() < deadline:  # ≈ 2.5 s of samples
        last = int(proc.stdout.readline())
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    store = TrialStore(db)  # reopening marks the cut-short trial
    trial = store.list_trials()[0]
    assert trial["status"] == "incomplete" and "stopped" in trial["message"]
    # at most 1 s of samples (100 cycles) lost
    assert trial["n_samples"] >= last + 1 - 100, (trial["n_samples"], last)
    store.close()
