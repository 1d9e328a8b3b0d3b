"""``csm-console sweep``: crossed parameter studies on local processes or a Dask cluster.

A :class:`SweepPlan` (built from a validated spec file by ``csm_console.tools.sweep.spec``) crosses
rig variants × robot seeds × controller variants × protocol cells × trial seeds. Each
point is one trial of :func:`csm_console.controller.study.experiments.run_trial`, one row of a
Parquet dataset. Trials that share a (rig, robot seed) share its pre-plan: it is run once, cached
on disk by its content hash and shared with the workers (``Client.scatter`` on Dask).
Rows are written as results arrive, one Parquet file per flush, so a killed sweep keeps
what it finished; a re-run skips every trial whose key (a hash of the trial, its rig and
the code version) already has an ``ok`` row.

The package, by concern: :mod:`~csm_console.tools.sweep.plan` (the plan and its trial grid),
:mod:`~csm_console.tools.sweep.version` (the code version in every key),
:mod:`~csm_console.tools.sweep.tasks` (the worker tasks and a row's metrics),
:mod:`~csm_console.tools.sweep.dataset` (the Parquet dataset),
:mod:`~csm_console.tools.sweep.backends` (local processes or Dask) and
:mod:`~csm_console.tools.sweep.runner` (the driver and resume).
"""

from __future__ import annotations

from csm_console.tools.sweep.backends import Backend, DaskBackend, LocalBackend
from csm_console.tools.sweep.dataset import finished_keys, read_dataset
from csm_console.tools.sweep.plan import (
    DEFAULT_GAINS,
    CellSpec,
    ControllerVariant,
    RigVariant,
    SweepPlan,
    Trial,
    estimate_seconds,
    expand,
    preplan_key,
)
from csm_console.tools.sweep.runner import SweepProgress, SweepSummary, pending_trials, run_sweep
from csm_console.tools.sweep.tasks import (
    oscillation_mm,
    reach_bound_mm,
    rebound_mm,
    run_batch,
    run_preplan_task,
)
from csm_console.tools.sweep.version import code_version, software_versions

__all__ = [
    "DEFAULT_GAINS",
    "Backend",
    "CellSpec",
    "ControllerVariant",
    "DaskBackend",
    "LocalBackend",
    "RigVariant",
    "SweepPlan",
    "SweepProgress",
    "SweepSummary",
    "Trial",
    "code_version",
    "estimate_seconds",
    "expand",
    "finished_keys",
    "oscillation_mm",
    "pending_trials",
    "preplan_key",
    "reach_bound_mm",
    "read_dataset",
    "rebound_mm",
    "run_batch",
    "run_preplan_task",
    "run_sweep",
    "software_versions",
]
