"""The sweep's commands: ``sweep`` (a parameter study from a spec file, on local
processes or a Dask cluster) and ``sweep-report`` (its tables and figures)."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from csm_console.tools.cli.common import SubParsers

__all__ = ["add_sweep", "add_sweep_report"]


def add_sweep(sub: SubParsers) -> None:
    """``sweep``: a parameter study from a spec file."""
    sweep = sub.add_parser("sweep", help="run a parameter study from a spec file (docs/sweeps.md)")
    sweep.add_argument("spec", metavar="SWEEP.toml", help="the sweep spec")
    sweep.add_argument("--out", metavar="DIR", help="Parquet dataset (default sweeps/NAME)")
    where = sweep.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_positive_int, help="local processes (default: cores)")
    where.add_argument(
        "--dask-local", type=_positive_int, metavar="N", help="a Dask LocalCluster of N processes"
    )
    where.add_argument("--scheduler", metavar="tcp://HOST:8786", help="an existing Dask cluster")
    sweep.add_argument("--dry-run", action="store_true", help="print the counts and estimate")
    sweep.add_argument("--force", action="store_true", help="re-run trials already done")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.add_argument(
        "--preplan-cache", metavar="DIR", help="cached pre-plans (default DATASET/_preplans)"
    )
    sweep.add_argument(
        "--flush-s",
        type=float,
        default=5.0,
        help="write finished rows at most this often, s (default 5; 0 = every task)",
    )
    sweep.set_defaults(func=_sweep)


def add_sweep_report(sub: SubParsers) -> None:
    """``sweep-report``: a sweep dataset's tables and figures."""
    report = sub.add_parser("sweep-report", help="tables and figures of a sweep dataset")
    report.add_argument("dataset", metavar="DATASET", help="the sweep's Parquet directory")
    report.add_argument("--out", metavar="DIR", help="where to write (default DATASET/_report)")
    report.set_defaults(func=_sweep_report)


def _sweep(args: argparse.Namespace) -> int:
    from csm_console.tools.sweep import (
        DaskBackend,
        LocalBackend,
        estimate_seconds,
        pending_trials,
        run_sweep,
    )
    from csm_console.tools.sweep.spec import SweepSpecError, describe, load_sweep_spec

    try:
        spec, plan = load_sweep_spec(args.spec)
    except SweepSpecError as exc:
        print(f"csm-console sweep: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path("sweeps") / spec.name
    cache = Path(args.preplan_cache) if args.preplan_cache else out / "_preplans"
    todo = pending_trials(plan, out, force=args.force)
    preplans = {t.preplan for t in todo}
    uncached = [k for k in preplans if not (cache / f"{k}.json").exists()]
    workers = args.dask_local or args.workers or os.cpu_count() or 1
    print(
        f"sweep {spec.name}: {plan.n_cells} cells × {len(plan.robot_seeds)} robot seeds × "
        f"{len(plan.trial_seeds)} trial seeds = {plan.n_trials} trials; "
        f"{plan.n_trials - len(todo)} already in {out}, {len(todo)} to run; "
        f"pre-plans: {len(preplans) - len(uncached)} cached, {len(uncached)} to run"
    )
    for line in describe(plan):
        print(f"  {line}")
    seconds = estimate_seconds(plan, todo, len(uncached), 1 if args.scheduler else workers)
    where = "per worker of the cluster" if args.scheduler else f"on {workers} workers"
    print(f"estimate: {_duration(seconds)} {where}", flush=True)
    if args.dry_run:
        return 0
    if not todo:
        return 0
    try:
        if args.scheduler:
            backend: Any = DaskBackend(address=args.scheduler)
        elif args.dask_local:
            backend = DaskBackend(n_workers=args.dask_local)
        else:
            backend = LocalBackend(workers)
    except (OSError, ValueError, TimeoutError) as exc:
        print(f"csm-console sweep: cannot start the executor: {exc}", file=sys.stderr)
        return 2
    link = getattr(backend, "dashboard", None)
    if link and not args.quiet:
        print(f"Dask dashboard: {link}", flush=True)
    bar = None if args.quiet else _sweep_progress()
    try:
        summary = run_sweep(
            plan,
            out,
            backend,
            force=args.force,
            preplan_cache=cache,
            progress=bar,
            flush_s=args.flush_s,
        )
    finally:
        backend.close()
    print(
        f"sweep {spec.name}: ran {summary.ran} trials ({summary.failed} failed, "
        f"{summary.retried} tasks retried) in {_duration(summary.wall_s)} on {backend.name}; "
        f"skipped {summary.skipped} already done; pre-plans run {summary.preplans_run}, "
        f"cached {summary.preplans_cached}; dataset {out}"
    )
    return 1 if summary.failed else 0


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be ≥ 1; got {value}")
    return value


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"~{seconds:.0f} s"
    if seconds < 5400:
        return f"~{seconds / 60:.0f} min"
    return f"~{seconds / 3600:.1f} h"


def _sweep_progress() -> Callable[[Any], None]:
    from tqdm import tqdm

    state: dict[str, Any] = {}

    def update(p: Any) -> None:
        if "bar" not in state:
            state["bar"] = tqdm(
                total=p.total,
                unit="trial",
                desc="sweep",
                file=sys.stderr,
                mininterval=0.5 if sys.stderr.isatty() else 15.0,
            )
        bar = state["bar"]
        bar.set_postfix(failed=p.failed, refresh=False)
        bar.update(p.done - bar.n)
        if p.done >= p.total:
            bar.close()

    return update


def _sweep_report(args: argparse.Namespace) -> int:
    from csm_console.tools.sweep.report import write_report

    out = Path(args.out) if args.out else Path(args.dataset) / "_report"
    try:
        paths = write_report(Path(args.dataset), out)
    except ValueError as exc:
        print(f"csm-console sweep-report: {exc}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0
