"""The sweep's driver: run a plan's missing trials on a backend, resuming a dataset.

Trials that share a (rig, robot seed) share its pre-plan: it is run once, cached on disk
by its content key and shared with the workers (:meth:`Backend.share`); then its trials
run in batches. A task whose local worker process died is resubmitted (up to
``max_attempts``); one the cluster gave up on is recorded as failed rows.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future
from concurrent.futures import wait as wait_futures
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from csm_console.controller.control.preplan import PreplanSamples
from csm_console.tools.sweep.backends import Backend
from csm_console.tools.sweep.dataset import _ParquetSink, _schema, finished_keys
from csm_console.tools.sweep.plan import SweepPlan, Trial, expand
from csm_console.tools.sweep.tasks import _failed_row, run_batch, run_preplan_task

__all__ = [
    "SweepProgress",
    "SweepSummary",
    "pending_trials",
    "run_sweep",
]


@dataclass(frozen=True)
class SweepProgress:
    """Counts while a sweep runs: trials done (ok + failed) of ``total`` to run."""

    done: int
    failed: int
    total: int
    elapsed_s: float


@dataclass(frozen=True)
class SweepSummary:
    """What a run of the sweep did.

    Attributes:
        trials: trials in the plan; skipped: already in the dataset; ran: run now
            (ok + failed); failed: recorded as failed; retried: tasks resubmitted after
            a worker was lost; preplans_run / preplans_cached: pre-plans computed now /
            read from the cache; files: Parquet files written; wall_s: elapsed time.
    """

    trials: int
    skipped: int
    ran: int
    failed: int
    retried: int
    preplans_run: int
    preplans_cached: int
    files: tuple[str, ...]
    wall_s: float


@dataclass
class _Task:
    kind: Literal["preplan", "batch"]
    preplan: str
    trials: list[Trial] = field(default_factory=list)
    attempts: int = 1


def _batches(trials: Sequence[Trial], size: int) -> Iterator[list[Trial]]:
    for i in range(0, len(trials), size):
        yield list(trials[i : i + size])


def pending_trials(plan: SweepPlan, dataset: str | Path, *, force: bool = False) -> list[Trial]:
    """The plan's trials that have no ``ok`` row in the dataset yet (all with force)."""
    trials = expand(plan)
    if force:
        return trials
    done = finished_keys(dataset)
    return [t for t in trials if t.key not in done]


def run_sweep(
    plan: SweepPlan,
    dataset: str | Path,
    backend: Backend,
    *,
    force: bool = False,
    preplan_cache: str | Path | None = None,
    progress: Callable[[SweepProgress], None] | None = None,
    flush_s: float = 5.0,
    max_attempts: int = 3,
) -> SweepSummary:
    """Run the plan's missing trials on ``backend`` and append their rows to ``dataset``.

    Args:
        plan: the sweep.
        dataset: directory of the Parquet dataset (created if absent).
        backend: LocalBackend or DaskBackend (the caller closes it).
        force: re-run trials that already have an ``ok`` row.
        preplan_cache: directory of cached pre-plans (default DATASET/_preplans).
        progress: called after each finished task.
        flush_s: write the buffered rows at most this often, s (0 = every task).
        max_attempts: a task whose local worker process dies is resubmitted up to this
            many times in all, then recorded as failed.
    """
    t0 = time.perf_counter()
    directory = Path(dataset)
    all_trials = expand(plan)
    done_keys = set() if force else finished_keys(directory)
    todo = [t for t in all_trials if t.key not in done_keys]
    cache_dir = Path(preplan_cache) if preplan_cache is not None else directory / "_preplans"
    cache_dir.mkdir(parents=True, exist_ok=True)
    sink = _ParquetSink(directory, _schema(all_trials), flush_s)
    groups: dict[str, list[Trial]] = {}
    for t in todo:
        groups.setdefault(t.preplan, []).append(t)
    rig_of = {t.preplan: (plan.rigs[t.rig].config, t.robot_seed) for t in todo}
    pending: dict[Future[Any], _Task] = {}
    lost: list[_Task] = []  # tasks of a local pool that broke (a worker process died)
    shared: dict[str, object] = {}
    counts = {"done": 0, "failed": 0, "retried": 0, "run": 0, "cached": 0}

    def submit(task: _Task) -> None:
        config, robot_seed = rig_of[task.preplan]
        fut: Future[Any]
        try:
            if task.kind == "preplan":
                fut = backend.submit(
                    run_preplan_task,
                    config,
                    robot_seed,
                    plan.preplan_spacing_mm,
                    task.preplan,
                    key=f"preplan-{task.preplan[:10]}",
                )
            else:
                fut = backend.submit(
                    run_batch,
                    config,
                    robot_seed,
                    shared[task.preplan],
                    task.trials,
                    key=f"trials-{task.preplan[:10]}",
                )
        except BrokenProcessPool:
            lost.append(task)
            return
        pending[fut] = task

    def start_batches(pkey: str, samples: PreplanSamples) -> None:
        shared[pkey] = backend.share(samples)
        for batch in _batches(groups[pkey], plan.batch_size):
            submit(_Task("batch", pkey, batch))

    def record(rows: list[dict[str, object]]) -> None:
        sink.add(rows)
        counts["done"] += len(rows)
        counts["failed"] += sum(1 for r in rows if r["status"] != "ok")
        if progress:
            progress(
                SweepProgress(counts["done"], counts["failed"], len(todo), time.perf_counter() - t0)
            )

    def fail(task: _Task, error: str) -> None:
        trials = groups[task.preplan] if task.kind == "preplan" else task.trials
        record([_failed_row(t, error) for t in trials])

    def finish(task: _Task, result: Any) -> None:
        if task.kind == "preplan":
            counts["run"] += 1
            result.save(cache_dir / f"{task.preplan}.json")
            start_batches(task.preplan, result)
        else:
            record(result)

    def collect(futures: Iterable[Future[Any]]) -> None:
        for fut in futures:
            task = pending.pop(fut)
            try:
                result = fut.result()
            except BrokenProcessPool:
                lost.append(task)
                continue
            except Exception as exc:  # a task the cluster gave up on (KilledWorker…)
                fail(task, f"{type(exc).__name__}: {exc}")
                continue
            finish(task, result)

    try:
        for pkey in groups:
            path = cache_dir / f"{pkey}.json"
            samples = None
            if path.exists():
                try:
                    samples = PreplanSamples.load(path, rig_id=f"sweep-{pkey}")
                except ValueError:
                    samples = None
            if samples is not None:
                counts["cached"] += 1
                start_batches(pkey, samples)
            else:
                submit(_Task("preplan", pkey))
        while pending or lost:
            if pending:
                collect(wait_futures(list(pending), return_when="FIRST_COMPLETED")[0])
            if lost:
                while pending:  # the broken pool fails every other pending task too
                    collect(wait_futures(list(pending))[0])
                backend.recover()
                retry, lost[:] = list(lost), []
                for task in retry:
                    if task.attempts >= max_attempts:
                        fail(task, f"worker process lost {task.attempts} times")
                    else:
                        task.attempts += 1
                        counts["retried"] += 1
                        submit(task)
    finally:
        sink.flush()
    return SweepSummary(
        trials=len(all_trials),
        skipped=len(all_trials) - len(todo),
        ran=counts["done"],
        failed=counts["failed"],
        retried=counts["retried"],
        preplans_run=counts["run"],
        preplans_cached=counts["cached"],
        files=tuple(str(p) for p in sink.files),
        wall_s=time.perf_counter() - t0,
    )
