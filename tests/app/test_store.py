"""The SQLite trial store: round trip, CSV, and a process killed in the middle of a trial."""

from __future__ import annotations

import io
import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pyarrow.parquet as pq

from csm_console.app.store import SampleRow, TrialStore
from csm_console.app.store_exports import table_csv, table_parquet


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
        captured_at=1_765_800_000.0 + 0.048 * k,
    )


def test_round_trip_and_csv(tmp_path: Path) -> None:
    store = TrialStore(tmp_path / "t.sqlite3")
    tid = store.create_trial(
        "static",
        {"target_mm": [0, 0, -400], "seed": 7},
        {"controller": "improved", "gain": 5.0},
        "rig",
        {"id": "rig", "kind": "sim"},
    )
    for k in range(10):
        store.append(tid, _row(k))
    store.finish(tid, "complete", {"final_mm": 0.3, "bad": float("nan")}, 0.43)
    store.flush()
    trial = store.get_trial(tid)
    assert trial is not None
    assert trial["status"] == "complete" and trial["n_samples"] == 10
    assert trial["metrics"] == {"final_mm": 0.3, "bad": None}
    assert trial["rig"] == {"id": "rig", "kind": "sim"}
    assert store.series(tid)["e_px"] == [0.5] * 10
    lines = list(store.csv(tid, n_cameras=2))
    header = lines[0].strip().split(",")
    assert header[:9] == [
        "k",
        "t_s",
        "captured_at_unix_s",
        "captured_at_iso",
        "state",
        "s0_u_px",
        "s0_v_px",
        "s1_u_px",
        "s1_v_px",
    ]
    assert header[-8:] == [
        "q0_rad",
        "q1_rad",
        "q2_rad",
        "qdot0_rad_s",
        "qdot1_rad_s",
        "qdot2_rad_s",
        "err_true_mm",
        "err_vms_mm",
    ]
    assert "s_star1_v_px" in header and "e0_u_px" in header
    first = dict(zip(header, lines[1].strip().split(","), strict=True))
    assert float(first["captured_at_unix_s"]) == 1_765_800_000.0
    assert first["captured_at_iso"] == "2025-12-15T12:00:00.000000+00:00"
    assert first["err_vms_mm"] == ""  # unknown: empty
    assert len(lines) == 11 and all(len(line.split(",")) == len(header) for line in lines)

    meta = store.sidecar(tid, n_cameras=2)
    assert meta is not None
    assert (meta["controller"], meta["seed"], meta["protocol"]) == ("improved", 7, "static")
    assert meta["config"]["gain"] == 5.0 and meta["rig"]["kind"] == "sim"
    assert [c["name"] for c in meta["columns"]] == header
    assert {c["name"]: c["unit"] for c in meta["columns"]}["qdot2_rad_s"] == "rad/s"
    json.dumps(meta, allow_nan=False)
    assert store.sidecar(999, n_cameras=2) is None

    assert store.delete(tid) and store.get_trial(tid) is None and not store.delete(tid)
    store.close()


def test_the_table_of_trials(tmp_path: Path) -> None:
    store = TrialStore(tmp_path / "t.sqlite3")
    a = store.create_trial(
        "static", {"target_mm": [1, 2, -400], "seed": 3}, {"controller": "paper", "gain": 2.3}, "r"
    )
    store.finish(a, "complete", {"final_mm": 0.5, "duration_s": 1.2}, 1.2)
    b = store.create_trial(
        "conveyor",
        {"speed_mm_s": 95.0, "seed": 4},
        {"controller": "improved", "gain": 4.0, "kalman": True},
        "r",
    )
    store.finish(b, "complete", {"rms_mm": 9.0}, 12.0)
    store.flush()
    rows = store.trial_table()
    assert [r["id"] for r in rows] == [a, b]
    assert rows[0]["param_target_x_mm"] == 1 and rows[0]["param_target_z_mm"] == -400
    assert rows[1]["param_speed_mm_s"] == 95.0 and rows[1]["config_kalman"] is True
    assert (rows[0]["controller"], rows[0]["seed"], rows[0]["metric_final_mm"]) == (
        "paper",
        3,
        0.5,
    )
    assert rows[0]["started_at_unix_s"] > 1.7e9

    text = table_csv(rows)
    header = text.splitlines()[0].split(",")
    for column in ("protocol", "controller", "config_gain", "rig_id", "seed", "started_at_iso"):
        assert column in header
    assert "metric_rms_mm" in header and "metric_final_mm" in header
    assert len(text.splitlines()) == 3

    table = pq.read_table(io.BytesIO(table_parquet(rows)))
    assert table.num_rows == 2 and set(header) == set(table.column_names)
    assert table.column("config_gain").to_pylist() == [2.3, 4.0]
    assert table.column("metric_rms_mm").to_pylist() == [None, 9.0]
    assert str(table.schema.field("config_gain").type) == "double"
    store.close()


def test_a_database_from_before_the_capture_times_is_upgraded(tmp_path: Path) -> None:
    db = tmp_path / "old.sqlite3"
    con = sqlite3.connect(db)
    con.executescript(
        """
        CREATE TABLE trials (id INTEGER PRIMARY KEY, created TEXT NOT NULL,
            protocol TEXT NOT NULL, params TEXT NOT NULL, config TEXT NOT NULL,
            rig_id TEXT NOT NULL, status TEXT NOT NULL, message TEXT NOT NULL DEFAULT '',
            metrics TEXT NOT NULL DEFAULT '{}', duration_s REAL);
        CREATE TABLE samples (trial_id INTEGER NOT NULL, k INTEGER NOT NULL, t REAL NOT NULL,
            state TEXT NOT NULL, s TEXT, s_star TEXT, e TEXT, q TEXT NOT NULL,
            q_dot TEXT NOT NULL, err_true_mm REAL, err_vms_mm REAL,
            PRIMARY KEY (trial_id, k)) WITHOUT ROWID;
        INSERT INTO trials VALUES (1, '2026-01-01T00:00:00+00:00', 'static', '{}', '{}',
            'r', 'complete', '', '{}', 1.0);
        INSERT INTO samples VALUES (1, 0, 0.0, 'tracking', NULL, NULL, NULL, '[0,0,0]',
            '[0,0,0]', NULL, NULL);
        """
    )
    con.close()
    store = TrialStore(db)
    assert store.get_trial(1)["rig"] == {}  # type: ignore[index]
    lines = list(store.csv(1, n_cameras=2))
    assert lines[1].startswith("0,0.0,,,tracking,")  # capture time unknown: empty
    tid = store.create_trial("static", {}, {}, "r")
    store.append(tid, _row(0))
    store.flush()
    assert list(store.csv(tid, n_cameras=2))[1].split(",")[2] == "1765800000.0"
    store.close()


WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from csm_console.app.store import SampleRow, TrialStore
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
