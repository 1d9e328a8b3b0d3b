"""The sweep's worker tasks: a pre-plan, and a batch of trials that share it.

Each trial becomes one dataset row: its parameter columns, its metrics (a headline error
per protocol, :func:`rebound_mm`, :func:`oscillation_mm`, and for a conveyor trial
:func:`reach_bound_mm`), where and with which code it ran, or, for a trial that raised,
a failed row with its traceback.
"""

from __future__ import annotations

import json
import math
import os
import socket
import sys
import time
import traceback
from collections.abc import Sequence
from datetime import UTC, datetime

import numpy as np

from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.cycle import LoopState
from csm_console.controller.control.preplan import PreplanSamples, preplan_grid
from csm_console.controller.sim.rig import RigConfig, SimRig
from csm_console.controller.sim.robot import TrueRobot
from csm_console.controller.study.experiments import (
    TrialResult,
    run_preplan,
    run_trial,
)
from csm_console.controller.study.experiments import reach_bound_mm as rig_reach_bound_mm
from csm_console.tools.sweep.plan import Trial
from csm_console.tools.sweep.version import code_version, software_versions

__all__ = [
    "oscillation_mm",
    "reach_bound_mm",
    "rebound_mm",
    "run_batch",
    "run_preplan_task",
]


def rebound_mm(err_mm: FloatArray) -> float:
    """Largest rise of an error signal above its running minimum, mm.

    Args:
        err_mm: ground-truth 3D error per cycle, shape (n,), mm.

    Returns:
        0 for an error that never increases; an overshoot past a static target, an
        oscillation about a moving one and a slow drift of the lag all count (see
        oscillation_mm for the swings alone).
    """
    e = np.asarray(err_mm, dtype=np.float64)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return math.nan
    return float(np.max(e - np.minimum.accumulate(e)))


def oscillation_mm(err_mm: FloatArray, hysteresis_mm: float = 0.5) -> tuple[float, int]:
    """Swings of an error signal between its turning points.

    A turning point is a local extremum the signal then leaves by at least
    ``hysteresis_mm`` (so noise below it is ignored). The approach (start → first
    turning point) and the last segment (last turning point → end, e.g. a slow drift of
    the lag) are not swings; an overshoot and an oscillation are.

    Args:
        err_mm: ground-truth 3D error per cycle, shape (n,), mm.
        hysteresis_mm: smallest reversal that counts, mm.

    Returns:
        (largest swing, mm; number of swings): (0, 0) for a monotone approach.
    """
    e = np.asarray(err_mm, dtype=np.float64)
    e = e[np.isfinite(e)]
    if e.size < 2:
        return 0.0, 0
    turns: list[float] = []
    cand, trend = float(e[0]), 0
    for x in e[1:].tolist():
        if trend == 0:
            if x <= cand - hysteresis_mm or x >= cand + hysteresis_mm:
                trend = -1 if x < cand else 1
                cand = x
        elif trend < 0:
            if x < cand:
                cand = x
            elif x >= cand + hysteresis_mm:
                turns.append(cand)
                trend, cand = 1, x
        elif x > cand:
            cand = x
        elif x <= cand - hysteresis_mm:
            turns.append(cand)
            trend, cand = -1, x
    swings = np.abs(np.diff(turns))
    return (float(swings.max()), int(swings.size)) if swings.size else (0.0, 0)


def reach_bound_mm(result: TrialResult, config: RigConfig, robot: TrueRobot) -> float:
    """The lowest score any controller could have had in a conveyor trial, mm
    (:func:`csm_console.controller.study.reach.scored_rms_bound`): for the robot as built (its true
    geometry, at rest at the rig's start pose when the trial began), the rig's drives and
    servo lag, against the belt as it ran (the targets the trial recorded, ripple
    included), over the cycles its score is taken on. A trial's error is never below it;
    a cell whose bound is above a fifth of the paper's method's error cannot be won by
    5× by any controller. NaN for the other protocols.

    ``csm-console reach --robot N --noise-seed S`` (S: the row's ``noise_seed``) prints
    the same bound for a belt speed; without them, the bound for the nominal robot and a
    belt without a ripple phase, which can differ from a drawn robot's by a third and
    more (docs/sweeps.md, ``reach_bound_mm``).
    """
    if result.spec.protocol != "conveyor" or result.t.size == 0:
        return math.nan
    half = (
        len(result.t) // 2
    )  # the score's cycles (csm_console.controller.study.trials.score_arrays)
    # the truth is taken mid-exposure; time runs from the first frame, the robot at rest
    t = result.t[half:] - result.t[0] + 0.5 * config.exposure_s
    targets = result.target_mm[half:]
    ok = np.all(np.isfinite(targets), axis=1)
    if not ok.any():
        return math.nan
    return rig_reach_bound_mm(config, robot.geometry, t[ok], targets[ok])


def _worker_name() -> str:
    if "distributed" in sys.modules:
        try:
            from distributed import get_worker

            return str(get_worker().address)
        except ValueError:
            pass
    return f"{socket.gethostname()}:{os.getpid()}"


def _row_metrics(result: TrialResult) -> dict[str, object]:
    """The dataset's metric columns from one trial (a headline error per protocol: the
    final error of a static trial, the RMS over the scored part of a moving one)."""
    m = result.metrics
    err = result.true_err_mm
    fault = bool(result.states) and result.states[-1] == str(LoopState.FAULT)
    tail = err[max(0, len(err) - 5) :]
    protocol = result.spec.protocol
    oscillation = oscillation_mm(err)
    if protocol == "static":
        head, vms, final, vms_final = (
            m["error_mm"],
            m["vms_error_mm"],
            m["error_mm"],
            m["vms_error_mm"],
        )
        duration, completed = m["duration_s"], bool(m["completed"]) and not fault
    else:
        head, vms = m["rms_mm"], m["vms_rms_mm"]
        final = m.get("final_mm", float(np.mean(tail)) if tail.size else math.nan)
        vms_final = m.get("vms_final_mm", math.nan)
        duration, completed = float(result.t[-1]) if result.t.size else 0.0, not fault
    return {
        "error_mm": float(head),
        "vms_error_mm": float(vms),
        "final_mm": float(final),
        "vms_final_mm": float(vms_final),
        "duration_s": float(duration),
        "completed": completed,
        "fault": fault,
        "rebound_mm": rebound_mm(err),
        "oscillation_mm": oscillation[0],
        "swings": oscillation[1],
        "max_error_after_half_mm": float(np.max(err[len(err) // 2 :])) if err.size else math.nan,
        "cycles": len(result.t),
        # the command's smoothness (csm_console.controller.study.trials.smoothness_arrays)
        "dq_mean_rad_s": float(m["dq_mean_rad_s"]),
        "dq_p99_rad_s": float(m["dq_p99_rad_s"]),
        "qddot_rms_rad_s2": float(m["qddot_rms_rad_s2"]),
        "clipped_cycles": int(m["clipped_cycles"]),
        "metrics": json.dumps(m, sort_keys=True, default=float),
    }


def _base_row(trial: Trial, worker: str) -> dict[str, object]:
    v = software_versions()
    return {
        "key": trial.key,
        **dict(trial.params),
        "worker": worker,
        "code_version": v["code_version"],
        "git_commit": v["git_commit"],
        "versions": json.dumps(v, sort_keys=True),
    }


def _failed_row(trial: Trial, error: str, worker: str = "") -> dict[str, object]:
    return {
        **_base_row(trial, worker),
        "status": "failed",
        "error": error[-4000:],
        "finished_at": datetime.now(UTC),
    }


def run_preplan_task(
    config: RigConfig, robot_seed: int, spacing_mm: tuple[float, float], key: str
) -> PreplanSamples:
    """Draw the robot from ``robot_seed`` and run the pre-plan (a worker task)."""
    _one_thread()
    robot = SimRig.draw_robot(config, robot_seed)
    grid = preplan_grid(config.nominal, *spacing_mm)
    samples, _ = run_preplan(config, robot, robot_seed, rig_id=f"sweep-{key}", grid=grid)
    return samples


def run_batch(
    config: RigConfig, robot_seed: int, preplan: PreplanSamples, trials: Sequence[Trial]
) -> list[dict[str, object]]:
    """Run trials that share a rig, robot and pre-plan (a worker task); one row each. A
    trial that raises gives a failed row with its traceback, and the batch goes on."""
    _one_thread()
    worker = _worker_name()
    robot = SimRig.draw_robot(config, robot_seed)
    rows: list[dict[str, object]] = []
    for trial in trials:
        if trial.code != code_version():
            rows.append(
                _failed_row(
                    trial,
                    f"worker {worker} runs code {code_version()}, the sweep's keys were "
                    f"made with {trial.code}",
                    worker,
                )
            )
            continue
        wall0, cpu0 = time.perf_counter(), time.process_time()
        started = datetime.now(UTC)
        try:
            result = run_trial(trial.spec, config, robot, preplan)
            metrics = _row_metrics(result)
            metrics["reach_bound_mm"] = reach_bound_mm(result, config, robot)
        except Exception:
            rows.append(_failed_row(trial, traceback.format_exc(), worker))
            continue
        rows.append(
            {
                **_base_row(trial, worker),
                "status": "ok",
                "error": None,
                **metrics,
                "wall_s": time.perf_counter() - wall0,
                "cpu_s": time.process_time() - cpu0,
                "started_at": started,
                "finished_at": datetime.now(UTC),
            }
        )
    return rows


def _one_thread() -> None:
    """One OpenCV thread per worker process: trials are spread over processes."""
    import cv2

    if cv2.getNumThreads() != 1:
        cv2.setNumThreads(1)
