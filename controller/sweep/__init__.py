"""``csm-console sweep``: crossed parameter studies on local processes or a Dask cluster.

A :class:`SweepPlan` (built from a validated spec file by ``app.sweep_spec``) crosses
rig variants × robot seeds × controller variants × protocol cells × trial seeds. Each
point is one trial of :func:`controller.experiments.run_trial`, one row of a Parquet
dataset. Trials that share a (rig, robot seed) share its pre-plan: it is run once, cached
on disk by its content hash and shared with the workers (``Client.scatter`` on Dask).
Rows are written as results arrive, one Parquet file per flush, so a killed sweep keeps
what it finished; a re-run skips every trial whose key (a hash of the trial, its rig and
the code version) already has an ``ok`` row.

The package, by concern: :mod:`~controller.sweep.plan` (the plan and its trial grid),
:mod:`~controller.sweep.version` (the code version in every key),
:mod:`~controller.sweep.tasks` (the worker tasks and a row's metrics),
:mod:`~controller.sweep.dataset` (the Parquet dataset), :mod:`~controller.sweep.backends`
(local processes or Dask) and :mod:`~controller.sweep.runner` (the driver and resume).
"""

from __future__ import annotations

from controller.sweep.backends import Backend, DaskBackend, LocalBackend
from controller.sweep.dataset import finished_keys, read_dataset
from controller.sweep.plan import (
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
from controller.sweep.runner import SweepProgress, SweepSummary, pending_trials, run_sweep
from controller.sweep.tasks import (
    oscillation_mm,
    reach_bound_mm,
    rebound_mm,
    run_batch,
    run_preplan_task,
)
from controller.sweep.version import code_version, software_versions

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
