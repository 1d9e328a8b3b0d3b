"""Executor benchmark of ``csm-console sweep``: the same sweep on a local pool of 1 and
2 processes and on a Dask LocalCluster of 2, side by side in one run.

``python -m csm_console.tools.sweep.bench docs/sweeps/bench-100.toml`` prints a Markdown
table: start-up time of the executor (its worker processes started and the trial code
imported in each), wall time of the sweep, the speed-up over one
local process and the overhead per trial, ms: (wall × workers − Σ trial wall) / trials,
i.e. everything a worker spends not running a trial (scheduling, transfer of arguments
and rows, idle time at the tail). Σ trial CPU beside
Σ trial wall shows how much the trials were preempted (on a machine shared with other
work, 2 workers on 2 cores do not get 2 cores). The pre-plan is run once beforehand and
read from the cache by every run.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import dataclasses  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

__all__ = ["main"]


def _warm_worker(pause_s: float = 0.0) -> int:
    """Import the trial code in a worker (and hold it briefly, so that each of a pool's
    workers gets one of these)."""
    import csm_console.tools.sweep  # noqa: F401

    time.sleep(pause_s)
    return os.getpid()


def _warm(backend: Any, n: int) -> None:
    """Start every worker process and import the trial code there, so that the sweep's
    wall time holds no process start-up."""
    if hasattr(backend, "client"):
        backend.client.run(_warm_worker)
    else:
        futures = [backend.submit(_warm_worker, 0.5, key="warm") for _ in range(n)]
        for f in futures:
            f.result()


def main(argv: Sequence[str] | None = None) -> int:
    from csm_console.tools.sweep import (
        DaskBackend,
        LocalBackend,
        expand,
        read_dataset,
        run_preplan_task,
        run_sweep,
    )
    from csm_console.tools.sweep.spec import load_sweep_spec

    args = list(sys.argv[1:] if argv is None else argv)
    spec_path = Path(args[0] if args else "docs/sweeps/bench-100.toml")
    _, plan = load_sweep_spec(spec_path)
    trials = expand(plan)
    work = Path(tempfile.mkdtemp(prefix="sweep-bench-"))
    cache = work / "preplans"
    cache.mkdir()
    for key in dict.fromkeys(t.preplan for t in trials):
        t = next(t for t in trials if t.preplan == key)
        run_preplan_task(plan.rigs[t.rig].config, t.robot_seed, plan.preplan_spacing_mm, key).save(
            cache / f"{key}.json"
        )
    runs: list[tuple[str, int, int]] = [
        ("local", 1, plan.batch_size),
        ("local", 2, plan.batch_size),
        ("dask-local", 2, plan.batch_size),
        ("local", 2, 4),
        ("dask-local", 2, 4),
    ]
    results: list[dict[str, Any]] = []
    load0 = os.getloadavg()
    for kind, n, batch in runs:
        t0 = time.perf_counter()
        backend: Any = LocalBackend(n) if kind == "local" else DaskBackend(n_workers=n)
        _warm(backend, n)
        startup = time.perf_counter() - t0
        out = work / f"{kind}-{n}-{batch}"
        try:
            summary = run_sweep(
                dataclasses.replace(plan, batch_size=batch), out, backend, preplan_cache=cache
            )
        finally:
            backend.close()
        rows = read_dataset(out, columns=["wall_s", "cpu_s", "status"]).to_pylist()
        trial_wall = sum(r["wall_s"] or 0.0 for r in rows)
        trial_cpu = sum(r["cpu_s"] or 0.0 for r in rows)
        results.append(
            {
                "executor": f"{kind} {n}",
                "batch": batch,
                "workers": n,
                "startup_s": startup,
                "wall_s": summary.wall_s,
                "trials": summary.ran,
                "failed": summary.failed,
                "trial_wall_s": trial_wall,
                "trial_cpu_s": trial_cpu,
                "overhead_ms": 1e3 * (summary.wall_s * n - trial_wall) / max(1, summary.ran),
            }
        )
        print(f"{kind} {n} (batch {batch}): {summary.wall_s:.1f} s", file=sys.stderr)
    base = results[0]["wall_s"]
    print(
        f"# {spec_path.name}: {len(trials)} trials; load average before {load0[0]:.1f}, "
        f"after {os.getloadavg()[0]:.1f} (2-core VM shared with other work)\n"
    )
    print(
        "| executor | trials per task | start-up s | sweep wall s | trials/s | speed-up "
        "over local 1 | Σ trial wall s | Σ trial CPU s | overhead ms/trial |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in results:
        print(
            f"| {r['executor']} | {r['batch']} | {r['startup_s']:.1f} | {r['wall_s']:.1f} | "
            f"{r['trials'] / r['wall_s']:.2f} | {base / r['wall_s']:.2f}× | "
            f"{r['trial_wall_s']:.1f} | {r['trial_cpu_s']:.1f} | {r['overhead_ms']:.0f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
