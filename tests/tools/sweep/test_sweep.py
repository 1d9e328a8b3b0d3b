"""csm_console.tools.sweep: executors give the same rows, a lost worker's tasks are retried, a
killed sweep resumes with only its missing trials, a raising trial is a failed row.

The trials are the smallest the API allows: a 16-pose pre-plan (150 / 75 mm grid), two
static targets and short conveyor runs.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from csm_console.controller.control.overrides import apply_overrides
from csm_console.controller.control.preplan import PreplanSamples
from csm_console.tools import sweep
from csm_console.tools.sweep import (
    DaskBackend,
    LocalBackend,
    oscillation_mm,
    pending_trials,
    read_dataset,
    run_sweep,
    tasks,
)
from csm_console.tools.sweep.report import write_report
from csm_console.tools.sweep.spec import load_sweep_spec

# 3 controller variants × (2 static targets + 2 conveyor speeds) = 12 cells, one seed
SPEC_12 = """
name = "twelve"
batch_size = 2
[seeds]
trial = [7]
[preplan]
spacing_xy_mm = 150
spacing_z_mm = 75
[[controllers]]
name = "paper"
gain = [2.3, 3.1]
[[controllers]]
name = "improved"
[controllers.overrides]
feedforward_lead_s = 0.05
[protocols.static]
targets = 2
[protocols.conveyor]
speeds = [110, 120]
"""

METRICS = ["error_mm", "vms_error_mm", "final_mm", "duration_s", "completed", "oscillation_mm"]


def _spec(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _rows(dataset: Path) -> dict[str, dict]:
    return {r["key"]: r for r in read_dataset(dataset).to_pylist()}


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep-local")
    _, plan = load_sweep_spec(_spec(tmp, SPEC_12))
    backend = LocalBackend(2)
    try:
        summary = run_sweep(plan, tmp / "ds", backend, flush_s=0.0)
    finally:
        backend.close()
    return plan, tmp / "ds", summary


def test_local_pool_runs_every_cell_once(local_run):
    plan, dataset, summary = local_run
    assert plan.n_cells == 12 and plan.n_trials == 12
    assert (summary.ran, summary.failed, summary.skipped, summary.preplans_run) == (12, 0, 0, 1)
    rows = _rows(dataset)
    assert len(rows) == 12 and all(r["status"] == "ok" for r in rows.values())
    assert {r["cell"] for r in rows.values()} == {"target 0", "target 1", "110 mm/s", "120 mm/s"}
    r = next(iter(rows.values()))
    assert r["wall_s"] > 0 and r["cpu_s"] > 0 and r["worker"] and r["code_version"]
    assert r["git_commit"] and "numpy" in r["versions"]
    # improved's override reached its controller; paper kept the protocol's gains
    assert {r["overrides"] for r in rows.values() if r["controller"] == "improved"} == {
        '{"feedforward_lead_s": 0.05}'
    }


def test_a_conveyor_trials_error_is_never_below_its_reach_bound(local_run):
    """Every conveyor row records the lowest score any controller could have had there
    (the robot as built, the belt as it ran); no trial beats it, and at 110–120 mm/s
    from home it is not vacuous. Other protocols have none."""
    _, dataset, _ = local_run
    rows = _rows(dataset).values()
    conveyor = [r for r in rows if r["protocol"] == "conveyor"]
    assert len(conveyor) == 6
    for r in conveyor:
        assert 0.0 < r["reach_bound_mm"] <= r["error_mm"], r["cell"]
    assert all(r["reach_bound_mm"] is None for r in rows if r["protocol"] == "static")


def test_dask_local_gives_identical_metrics_row_for_row(local_run, tmp_path):
    plan, local_ds, _ = local_run
    backend = DaskBackend(n_workers=2)
    try:
        summary = run_sweep(plan, tmp_path / "ds", backend, flush_s=0.0)
    finally:
        backend.close()
    assert summary.ran == 12 and summary.failed == 0
    local, dask = _rows(local_ds), _rows(tmp_path / "ds")
    assert local.keys() == dask.keys()
    assert any(r["worker"].startswith("tcp://") for r in dask.values())
    for key, row in local.items():
        for m in METRICS:
            assert dask[key][m] == row[m], (row["controller"], row["cell"], m)


def test_rerun_skips_finished_cells_and_reuses_the_preplan(local_run, tmp_path):
    plan, dataset, _ = local_run
    assert pending_trials(plan, dataset) == []
    backend = LocalBackend(1)
    try:
        again = run_sweep(plan, dataset, backend)
        forced = run_sweep(plan, tmp_path / "forced", backend, preplan_cache=dataset / "_preplans")
    finally:
        backend.close()
    assert (again.ran, again.skipped, again.files) == (0, 12, ())
    assert forced.ran == 12 and forced.preplans_run == 0 and forced.preplans_cached == 1


def test_killed_dask_worker_tasks_are_retried(tmp_path):
    from distributed import LocalCluster

    spec = SPEC_12.replace("batch_size = 2", "batch_size = 1").replace("[7]", "[7, 8]")
    _, plan = load_sweep_spec(_spec(tmp_path, spec))
    cluster = LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    )
    backend = DaskBackend(address=cluster.scheduler_address)
    killed = []

    def kill_one(progress):
        if progress.done >= 2 and not killed:
            pids = backend.client.run(os.getpid)
            victim = sorted(pids.values())[0]
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)

    try:
        summary = run_sweep(plan, tmp_path / "ds", backend, progress=kill_one, flush_s=0.0)
    finally:
        backend.close()
        cluster.close()
    assert killed
    rows = _rows(tmp_path / "ds")
    assert summary.ran == plan.n_trials == len(rows) == 24
    assert all(r["status"] == "ok" for r in rows.values()), [
        r["error"] for r in rows.values() if r["error"]
    ]


def test_killed_local_worker_tasks_are_retried(tmp_path):
    import psutil

    spec = SPEC_12.replace("batch_size = 2", "batch_size = 1")
    _, plan = load_sweep_spec(_spec(tmp_path, spec))
    backend = LocalBackend(2)
    killed = []

    def kill_one(progress):
        if progress.done >= 2 and not killed:
            # the pool's processes are the forkserver's children
            (server,) = [
                p for p in psutil.Process().children() if "forkserver" in " ".join(p.cmdline())
            ]
            workers = server.children()
            workers[0].kill()
            killed.append(workers[0].pid)

    try:
        summary = run_sweep(plan, tmp_path / "ds", backend, progress=kill_one, flush_s=0.0)
    finally:
        backend.close()
    assert killed and summary.retried >= 1
    rows = _rows(tmp_path / "ds")
    assert summary.ran == plan.n_trials == len(rows) == 12
    assert all(r["status"] == "ok" for r in rows.values())


def test_killed_sweep_reruns_only_the_missing_trials(tmp_path):
    spec = SPEC_12.replace("batch_size = 2", "batch_size = 1").replace("[7]", "[1, 2]")
    path = _spec(tmp_path, spec)
    dataset = tmp_path / "ds"
    cmd = [sys.executable, "-m", "csm_console.tools.cli", "sweep", str(path), "--out", str(dataset)]
    proc = subprocess.Popen(
        [*cmd, "--workers", "2", "--flush-s", "0", "--quiet"],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while len(list(dataset.glob("part-*.parquet"))) < 3:
            assert proc.poll() is None, "the sweep ended before it could be killed"
            assert time.monotonic() < deadline
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    _, plan = load_sweep_spec(path)
    done = {k for k, r in _rows(dataset).items() if r["status"] == "ok"}
    assert 3 <= len(done) < plan.n_trials == 24
    missing = pending_trials(plan, dataset)
    assert len(missing) == plan.n_trials - len(done)
    backend = LocalBackend(2)
    try:
        summary = run_sweep(plan, dataset, backend)
    finally:
        backend.close()
    assert summary.ran == len(missing) and summary.skipped == len(done)
    assert summary.preplans_run == 0  # the killed run had cached it
    assert {k for k, r in _rows(dataset).items() if r["status"] == "ok"} == {
        t.key for t in sweep.expand(plan)
    }


def test_a_trial_that_raises_is_a_failed_row(local_run, monkeypatch):
    plan, dataset, _ = local_run
    trials = sweep.expand(plan)[:2]
    samples = PreplanSamples.load(next((dataset / "_preplans").glob("*.json")))
    calls = []

    def run_trial(spec, *args):
        calls.append(spec)
        if len(calls) == 1:
            raise RuntimeError("boom")
        return real(spec, *args)

    real = tasks.run_trial
    monkeypatch.setattr(tasks, "run_trial", run_trial)
    rows = tasks.run_batch(plan.rigs[0].config, 0, samples, trials)
    assert [r["status"] for r in rows] == ["failed", "ok"]
    assert "RuntimeError: boom" in rows[0]["error"]


def test_report_tables_and_figures(local_run, tmp_path):
    _, dataset, _ = local_run
    paths = write_report(dataset, tmp_path / "report")
    text = paths[0].read_text()
    assert "## static" in text and "## conveyor" in text
    assert "paper / improved" in text and "Gain study — paper, conveyor" in text
    names = {p.name for p in paths}
    assert "robustness.png" in names and "heatmap-paper-conveyor-paper.png" in names
    for p in paths[1:]:
        assert p.stat().st_size > 10_000


def test_report_is_of_the_newest_code_version(local_run, tmp_path):
    """A dataset that outlived a code change: the older version's rows (other keys) are
    left out of the report, and the report says how many."""
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    from csm_console.tools.sweep.report import latest_rows

    _, dataset, _ = local_run
    copy = tmp_path / "dataset"
    shutil.copytree(dataset, copy)
    rows, older = latest_rows(copy)
    assert older == 0 and rows
    table = pq.read_table(next(copy.glob("part-*.parquet")))
    stale = table.to_pylist()[:3]
    for r in stale:
        r["key"] = "old-" + r["key"]
        r["code_version"] = "an-older-version"
        r["finished_at"] = r["finished_at"].replace(year=2025)
    pq.write_table(
        pa.Table.from_pylist(stale, schema=table.schema), copy / "part-old-00000.parquet"
    )
    n_stale = len({r["key"] for r in stale})  # a retried trial's rows share their key
    again, older = latest_rows(copy)
    assert older == n_stale and len(again) == len(rows)
    text = write_report(copy, tmp_path / "report")[0].read_text()
    assert f"({n_stale} trials of older code versions in the dataset are left out" in text


def test_oscillation_ignores_approach_drift_and_noise():
    t = np.linspace(0.0, 1.0, 200)
    approach = 100.0 * np.exp(-8 * t)
    assert oscillation_mm(approach) == (0.0, 0)
    drift = np.concatenate([approach, 1.0 + np.linspace(0, 4, 50)])
    assert oscillation_mm(drift) == (0.0, 0)
    noisy = approach + 0.2 * np.sin(60 * t)
    assert oscillation_mm(noisy) == (0.0, 0)
    ringing = approach + np.where(t > 0.5, 3.0 * np.abs(np.sin(20 * (t - 0.5))), 0.0)
    amp, swings = oscillation_mm(ringing)
    assert swings >= 2 and 2.0 < amp < 4.0


def test_overrides_by_field_name():
    from csm_console.controller.control.controllers import paper_config

    c = apply_overrides(
        paper_config(), {"law.k": 4.0, "feedforward_lead_s": 0.1, "target_filter.model": "ca"}
    )
    assert (c.law.k, c.feedforward_lead_s, c.target_filter.model) == (4.0, 0.1, "ca")
    assert c.law.jacobian_mode == "paper"
    with pytest.raises(ValueError, match=r"law\.kk"):
        apply_overrides(paper_config(), {"law.kk": 1.0}, what="ControllerConfig")
    with pytest.raises(ValueError, match=r"law\.k"):
        apply_overrides(paper_config(), {"law.k": -1.0}, what="ControllerConfig")


def _conveyor_row(controller, rig, cell, err, **extra):
    """A sweep row of a conveyor trial, as the report reads it."""
    return {
        "key": f"{controller}{rig}{cell}{err}{sorted(extra.items())}",
        "status": "ok",
        "controller": controller,
        "controller_base": controller,
        "gain": None,
        "gain_default": True,
        "kalman": True,
        "protocol": "conveyor",
        "cell": cell,
        "speed_mm_s": float(cell.split()[0]),
        "rig": rig,
        "error_mm": err,
        "vms_error_mm": err,
        "oscillation_mm": 0.0,
        "completed": True,
        **extra,
    }


def test_report_robustness_matrix_pairs_paper_and_improved():
    from csm_console.tools.sweep.report import _matrix_table, aggregate

    row = _conveyor_row
    rows = [
        row("paper", "default", "70 mm/s", 6.0),
        row("improved", "default", "70 mm/s", 1.0),
        row("improved", "default", "70 mm/s", 2.0),
        row("paper", "slow-servo", "70 mm/s", 9.0),
        row("improved", "slow-servo", "70 mm/s", 4.5),
    ]
    text = "\n".join(_matrix_table(aggregate(rows)))
    assert "| default | 6.00 / 1.50 = 4.0× |" in text
    assert "| slow-servo | 9.00 / 4.50 = 2.0× |" in text
    assert "conveyor: 2.0× (slow-servo" in text
    assert "within reach" not in text and "possible" not in text  # no bounds recorded


def test_report_robustness_matrix_marks_the_cells_beyond_reach():
    """A conveyor cell whose trials' mean reach bound is above a fifth of the paper's
    error says how much any controller could win there, and the summary also names the
    worst cell that the 5× target can be met on."""
    from csm_console.tools.sweep.report import _matrix_table, aggregate

    row = _conveyor_row
    rows = [
        row("paper", "default", "120 mm/s", 6.0, reach_bound_mm=0.1),
        row("improved", "default", "120 mm/s", 1.0, reach_bound_mm=0.1),
        row("paper", "slow-servo", "120 mm/s", 20.0, reach_bound_mm=14.0),
        row("improved", "slow-servo", "120 mm/s", 15.0, reach_bound_mm=14.0),
        row("improved", "slow-servo", "120 mm/s", 16.0, reach_bound_mm=15.0),
    ]
    text = "\n".join(_matrix_table(aggregate(rows)))
    assert "| default | 6.00 / 1.00 = 6.0× |" in text  # 60× possible: not marked
    assert "| slow-servo | 20.00 / 15.50 = 1.3× (≤ 1.4× possible) |" in text
    assert "- conveyor: 1.3× (slow-servo" in text
    assert "- conveyor, within reach: 6.0× (default" in text
    assert "slow-servo, 120 mm/s: 20.00 / 15.50 mm, reach bound 14.50 mm" in text


def test_report_checks_improved_against_its_other_variants():
    """With improved twice (its own configuration and without the loop identification),
    the matrix still pairs paper with its own configuration, and a section lists every
    cell where the own configuration is worse than the other variant, saying whether by
    more than the seeds' spread."""
    from csm_console.tools.sweep.report import _matrix_table, _variant_check, aggregate

    def rows_of(controller, cell, errors, identify=None):
        return [
            _conveyor_row(controller, "default", cell, e, **{"ctrl.identify": identify})
            for e in errors
        ]

    rows = [
        *rows_of("paper", "70 mm/s", [6.0, 6.0, 6.0]),
        *rows_of("improved", "70 mm/s", [1.0, 1.1, 0.9]),
        *rows_of("improved", "70 mm/s", [1.2, 1.3, 1.1], identify=False),
        *rows_of("paper", "95 mm/s", [8.0, 8.0, 8.0]),
        *rows_of("improved", "95 mm/s", [2.0, 2.1, 1.9]),  # worse, beyond the spread
        *rows_of("improved", "95 mm/s", [1.6, 1.65, 1.55], identify=False),
        *rows_of("paper", "120 mm/s", [9.0, 9.0, 9.0]),
        *rows_of("improved", "120 mm/s", [1.0, 1.5, 0.5]),  # worse, within the spread
        *rows_of("improved", "120 mm/s", [0.9, 1.4, 0.4], identify=False),
    ]
    cells = aggregate(rows)
    assert "| default | 6.00 / 1.00 = 6.0× | 8.00 / 2.00 = 4.0× |" in "\n".join(
        _matrix_table(cells)
    )
    text = "\n".join(_variant_check(cells))
    assert (
        "## improved against improved identify=False: worse in 2 of 3 cells, "
        "1 of them by more than the seeds' spread" in text
    )
    assert "| default | 95 mm/s | 2.00 ± 0.06 | 1.60 ± 0.03 | 0.80× | yes |" in text
    assert "| default | 120 mm/s | 1.00 ± 0.29 | 0.90 ± 0.29 | 0.90× | no |" in text
