"""``csm-console bench``: the paper's experiments for several controllers in one run.

Draws one robot from the seed, runs its pre-plan once, then spreads the paper's trials
over all cores, and returns the report (schema in docs/bench.md) that
:mod:`csm_console.controller.study.bench_report` prints as Tables 1–3 with the published numbers
beside each controller's; the command also writes it as JSON, a Markdown copy and figures.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import multiprocessing
import os
import platform
import re
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from csm_console.controller.control.catalog import CONTROLLERS
from csm_console.controller.control.preplan import preplan_grid
from csm_console.controller.sim.rig import RigConfig, SimRig
from csm_console.controller.sim.robot import TrueRobot
from csm_console.controller.sim.world import engine_name, worker_start_method
from csm_console.controller.study.experiments import (
    ABLATIONS,
    ALL_ON,
    OWN,
    TrialResult,
    TrialSpec,
    ablation_trials,
    profile_config,
    protocol_trials,
    run_preplan,
    run_trial,
    with_overrides,
)
from csm_console.controller.vision.markers import DetectorConfig

__all__ = [
    "BenchOptions",
    "jsonable",
    "provenance",
    "report_json",
    "rig_record",
    "run_bench",
    "trial_records",
    "write_trials",
]


@dataclass(frozen=True)
class BenchOptions:
    # every registered controller (csm_console.controller.control.registry)
    controllers: tuple[str, ...] = field(default_factory=CONTROLLERS.names)
    profile: str = "paper"
    seed: int = 0
    quick: bool = False
    rig_overrides: dict[str, Any] | None = None
    workers: int | None = None
    ablation: bool = False
    # what ran the bench, for the report's provenance (None: this process's sys.argv)
    command: tuple[str, ...] | None = None
    # the trials' detector: DetectorConfig(adaptive=True) (docs/vision.md) instead of the
    # fixed thresholds
    adaptive_detector: bool = False


# --- provenance: what produced a report ------------------------------------------------


def jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON values: NaN and ±inf become None (JSON has no NaN), numpy
    scalars and arrays Python numbers and lists, dataclasses dicts, enums their value,
    paths strings."""
    if isinstance(obj, bool | None | str):
        return obj
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, enum.Enum):
        return jsonable(obj.value)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot write {type(obj).__name__} to the report")


def report_json(report: dict[str, Any]) -> str:
    """The report as JSON text: ``null`` where a figure is NaN (strict JSON, no NaN)."""
    return json.dumps(jsonable(report), indent=1, allow_nan=False)


def rig_record(rig_config: RigConfig) -> dict[str, Any]:
    """Every parameter of the effective rig (profile and overrides applied)."""
    record: dict[str, Any] = jsonable(rig_config)
    return record


def _git_commit() -> dict[str, Any]:
    """The commit of the checkout this package runs from, or "not a git checkout" (an
    installed wheel, or a copy without git: a venv inside a checkout does not count)."""
    package_root = Path(__file__).resolve().parent.parent
    try:
        top = subprocess.run(
            ["git", "rev-parse", "--show-toplevel", "HEAD"],
            cwd=package_root,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.split()
        if len(top) != 2 or Path(top[0]).resolve() != package_root:
            return {"commit": "not a git checkout"}
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=package_root,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return {"commit": "not a git checkout"}
    return {"commit": top[1], "dirty": bool(dirty)}


def _versions() -> dict[str, str | None]:
    """Versions of csm-console and of every runtime dependency (None: not installed)."""
    names = ["numpy", "opencv-python-headless", "filterpy", "scipy", "pyarrow", "matplotlib"]
    try:
        requires = metadata.requires("csm-console") or []
        names = [
            m.group(0)
            for r in requires
            if "extra ==" not in r and (m := re.match(r"[A-Za-z0-9._-]+", r)) is not None
        ] + ["scipy"]  # filterpy's own dependency, and the Kalman filter's numerics
    except metadata.PackageNotFoundError:
        pass
    out: dict[str, str | None] = {}
    for name in ["csm-console", *names]:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def provenance(command: Sequence[str] | None = None) -> dict[str, Any]:
    """What produced a report: the command line, the code (git commit), the package
    versions, Python and the platform."""
    return {
        "command": list(command if command is not None else sys.argv),
        "git": _git_commit(),
        "packages": _versions(),
        "python": {
            "version": platform.python_version(),
            "implementation": platform.python_implementation(),
            "executable": sys.executable,
        },
        "platform": {
            "system": platform.system(),
            "release": platform.release(),
            "machine": platform.machine(),
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "start_method": multiprocessing.get_start_method(),
        },
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


# --- the trials' records -----------------------------------------------------------------


def trial_records(results: Sequence[TrialResult]) -> dict[str, list[Any]]:
    """Every cycle of every trial as columns of one long table (one row per cycle):
    the trial's spec and metrics on each of its rows, then the cycle's records."""
    cols: dict[str, list[Any]] = defaultdict(list)
    metric_names = sorted({k for r in results for k in r.metrics})
    n_e = max((r.e_vec.shape[1] for r in results if r.e_vec.ndim == 2), default=0)
    for index, r in enumerate(results):
        n = len(r.t)
        spec = r.spec
        target = spec.target or (None, None, None)
        per_trial: dict[str, Any] = {
            "trial": index,
            "controller": spec.controller,
            "protocol": spec.protocol,
            "seed": spec.seed,
            "gain": spec.gain,
            "gain_key": spec.gain_key,
            "kalman": spec.kalman,
            "static_target_x_mm": target[0],
            "static_target_y_mm": target[1],
            "static_target_z_mm": target[2],
            "speed_mm_s": spec.speed,
            "path": spec.path,
            "group": spec.group,
            "ablation": spec.ablation,
        }
        per_trial |= {f"metric_{k}": jsonable(r.metrics.get(k)) for k in metric_names}
        for key, value in per_trial.items():
            cols[key].extend([value] * n)
        cols["k"].extend(range(n))
        cols["t_s"].extend(np.asarray(r.t, float).tolist())
        cols["state"].extend(r.states)
        for name, values in (
            ("true_err_mm", r.true_err_mm),
            ("vms_err_mm", r.vms_err_mm),
            ("e_max_px", r.e_px),
            ("compute_ms", r.compute_ms),
            ("cpu_ms", r.cpu_ms),
            ("detect_cpu_ms", r.detect_cpu_ms),
        ):
            cols[name].extend(jsonable(np.asarray(values, float)))
        for j in range(n_e):
            camera, axis = divmod(j, 2)
            have = r.e_vec.ndim == 2 and j < r.e_vec.shape[1]
            e = r.e_vec[:, j] if have else np.full(n, np.nan)
            cols[f"e{camera}_{'uv'[axis]}_px"].extend(jsonable(np.asarray(e, float)))
        for names, values in (
            (("ee_x_mm", "ee_y_mm", "ee_z_mm"), r.ee_mm),
            (("target_x_mm", "target_y_mm", "target_z_mm"), r.target_mm),
            (("qdot0_rad_s", "qdot1_rad_s", "qdot2_rad_s"), r.q_dot),
        ):
            arr = np.asarray(values, float).reshape(n, 3)
            for i, column in enumerate(names):
                cols[column].extend(jsonable(arr[:, i]))
    return dict(cols)


def write_trials(results: Sequence[TrialResult], path: Path, report: dict[str, Any]) -> None:
    """Every trial's per-cycle records (:func:`trial_records`) as a Parquet file at
    ``path``, the report (with its provenance) in the file's metadata under
    ``csm_bench_report``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table(trial_records(results))
    table = table.replace_schema_metadata({"csm_bench_report": report_json(report)})
    pq.write_table(table, path)


def _trial_worker(
    spec: TrialSpec,
    rig_config: RigConfig,
    robot: TrueRobot,
    preplan: Any,
    detector: DetectorConfig | None = None,
) -> TrialResult:
    return run_trial(spec, rig_config, robot, preplan, detector)


def _stats(values: Sequence[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    return {
        "mean_mm": float(np.mean(v)),
        "max_mm": float(np.max(v)),
        "min_mm": float(np.min(v)),
        "std_mm": float(np.std(v)),
    }


def _summarise(results: list[TrialResult]) -> dict[str, Any]:
    """Aggregate one controller's trials into the report's schema."""
    out: dict[str, Any] = {}
    static: dict[str, list[TrialResult]] = defaultdict(list)
    conveyor: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    conveyor_vms: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    freehand: dict[str, dict[str, dict[str, float]]] = defaultdict(dict)
    for r in results:
        s = r.spec
        if s.protocol == "static":
            static[s.gain_key].append(r)
        elif s.protocol == "conveyor":
            key = (f"{s.speed:g}", s.gain_key, "kf" if s.kalman else "no_kf")
            conveyor[key].append(r.metrics["rms_mm"])
            conveyor_vms[key].append(r.metrics["vms_rms_mm"])
        else:
            assert s.path is not None
            freehand[s.gain_key][s.path] = {
                k: r.metrics[k] for k in ("rms_mm", "final_mm", "vms_rms_mm", "vms_final_mm")
            }
    for gain_key, trials in sorted(static.items(), key=lambda kv: kv[0] != "2.3"):
        block: dict[str, Any] = _stats([t.metrics["error_mm"] for t in trials])
        block["duration_s"] = float(np.mean([t.metrics["duration_s"] for t in trials]))
        block["completed"] = int(sum(t.metrics["completed"] for t in trials))
        block["trials"] = len(trials)
        block["gain"] = trials[0].spec.gain if gain_key != OWN else OWN
        vms = [
            t.metrics["vms_error_mm"] for t in trials if math.isfinite(t.metrics["vms_error_mm"])
        ]
        block["vms_mean_mm"] = float(np.mean(vms)) if vms else math.nan
        out["static" if gain_key == "2.3" else f"static_{gain_key}"] = block
    conv: dict[str, dict[str, dict[str, float]]] = defaultdict(lambda: defaultdict(dict))
    conv_vms: dict[str, dict[str, dict[str, float]]] = defaultdict(lambda: defaultdict(dict))
    for (speed, gain, kf), values in sorted(conveyor.items()):
        conv[speed][gain][kf] = float(np.mean(values))
        conv_vms[speed][gain][kf] = float(np.nanmean(conveyor_vms[(speed, gain, kf)]))
    if conv:
        out["conveyor"] = {k: dict(v) for k, v in conv.items()}
        out["conveyor_vms"] = {k: dict(v) for k, v in conv_vms.items()}
    for gain_key, paths in sorted(freehand.items(), key=lambda kv: kv[0] != "2.7"):
        out["freehand" if gain_key == "2.7" else f"freehand_{gain_key}"] = {
            p: {"rms_mm": m["rms_mm"], "final_mm": m["final_mm"]} for p, m in paths.items()
        }
        out[("freehand" if gain_key == "2.7" else f"freehand_{gain_key}") + "_vms"] = {
            p: {"rms_mm": m["vms_rms_mm"], "final_mm": m["vms_final_mm"]} for p, m in paths.items()
        }
    out["smoothness"] = _smoothness(results)
    out["cycle_ms_parallel"] = _percentiles(
        np.concatenate([r.cpu_ms for r in results]) if results else np.zeros(1)
    )
    return out


SMOOTHNESS_KEYS = ("dq_mean_rad_s", "dq_p99_rad_s", "qddot_rms_rad_s2", "clipped_share")


def _smoothness(results: Sequence[TrialResult]) -> dict[str, dict[str, float]]:
    """The command's smoothness (``csm_console.controller.study.trials.smoothness_arrays``) per
    protocol cell of the controller's own configuration (improved's derived gains, the paper's
    published gains with the filter): the mean over the cell's trials of each trial's
    mean |Δq̇|, the worst trial's p99 and RMS acceleration, the clipped cycles' share
    of the worst trial, a freehand stop's largest step, and the worst trial's p99 from
    0.5 s on over the whole trial. Cells: "static", "conveyor <speed>",
    "freehand <path>"."""
    own = {"static": ("2.3", OWN), "conveyor": ("3.1", OWN), "freehand": ("2.7", OWN)}
    cells: dict[str, list[TrialResult]] = defaultdict(list)
    for r in results:
        s = r.spec
        if s.gain_key not in own[s.protocol] or not s.kalman:
            continue
        if s.protocol == "static":
            name = "static"
        elif s.protocol == "conveyor":
            name = f"conveyor {s.speed:g}"
        else:
            name = f"freehand {s.path}"
        cells[name].append(r)
    out: dict[str, dict[str, float]] = {}
    for name, trials in sorted(cells.items()):
        m = [t.metrics for t in trials]
        clipped = sum(x["clipped_cycles"] for x in m)
        stops = [
            x["stop_step_rad_s"] for x in m if math.isfinite(x.get("stop_step_rad_s", math.nan))
        ]
        out[name] = {
            "dq_mean_rad_s": float(np.nanmean([x["dq_mean_rad_s"] for x in m])),
            "dq_p99_rad_s": float(np.nanmax([x["dq_p99_rad_s"] for x in m])),
            "qddot_rms_rad_s2": float(np.nanmax([x["qddot_rms_rad_s2"] for x in m])),
            "clipped_cycles": float(clipped),
            "clipped_share": float(np.nanmax([x["clipped_share"] for x in m]) if clipped else 0.0),
            "stop_step_rad_s": float(max(stops)) if stops else math.nan,
            "dq_p99_start_rad_s": float(np.nanmax([x["dq_p99_start_rad_s"] for x in m])),
            "trials": float(len(trials)),
        }
    return out


def _percentiles(ms: np.ndarray) -> dict[str, float]:
    return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99))}


def _timing_pass(
    name: str, specs: list[TrialSpec], rig_config: RigConfig, robot: TrueRobot, preplan: Any
) -> dict[str, float]:
    """Cycle compute time on one core with nothing else running, in this process after
    the parallel trials (whose own figures include the workers preempting each other):
    the first two static trials, the first conveyor trial of each speed with the filter
    (the paper's method at k = 3.1, improved in its own configuration), and the first
    two freehand paths. CPU time (median, p99, ms), wall time, and the split: the marker
    detection's median and the rest of the cycle's (filter, re-fit, law, planner)."""
    # a controller with its own configuration is timed in it (improved: planner on)
    own = CONTROLLERS.get(name).own_config is not None
    mine = [s for s in specs if s.controller == name and (s.gain_key == OWN) == own]
    conveyor: dict[float | None, TrialSpec] = {}
    for s in mine:
        if s.protocol == "conveyor" and s.gain_key in ("3.1", OWN) and s.kalman:
            conveyor.setdefault(s.speed, s)
    picks = (
        [s for s in mine if s.protocol == "static"][:2]
        + list(conveyor.values())
        + [s for s in mine if s.protocol == "freehand"][:2]
    )
    runs = [run_trial(s, rig_config, robot, preplan) for s in picks]
    cpu_ms = np.concatenate([r.cpu_ms for r in runs])
    detect_ms = np.concatenate([r.detect_cpu_ms for r in runs])
    wall = _percentiles(np.concatenate([r.compute_ms for r in runs]))
    # the cycle less its marker detection: the filter, the re-fit, the law, the planner
    rest = _percentiles(cpu_ms - detect_ms)
    return {
        **_percentiles(cpu_ms),
        "wall_median": wall["median"],
        "wall_p99": wall["p99"],
        "detect_median": float(np.median(detect_ms)),
        "rest_median": rest["median"],
        "rest_p99": rest["p99"],
    }


def _summarise_ablation(results: list[TrialResult]) -> dict[str, Any]:
    static = [r.metrics["error_mm"] for r in results if r.spec.protocol == "static"]
    conveyor: dict[str, list[float]] = defaultdict(list)
    for r in results:
        if r.spec.protocol == "conveyor":
            conveyor[f"{r.spec.speed:g}"].append(r.metrics["rms_mm"])
    freehand = [r.metrics["rms_mm"] for r in results if r.spec.protocol == "freehand"]
    final = [r.metrics["final_mm"] for r in results if r.spec.protocol == "freehand"]
    dq = {
        p: float(np.mean([r.metrics["dq_mean_rad_s"] for r in results if r.spec.protocol == p]))
        for p in ("static", "conveyor", "freehand")
        if any(r.spec.protocol == p for r in results)
    }
    return {
        "dq_mean_rad_s": dq,
        "static_mean_mm": float(np.mean(static)),
        "conveyor_rms_mm": {k: float(np.mean(v)) for k, v in conveyor.items()},
        "freehand_rms_mm": {"mean": float(np.mean(freehand)), "max": float(np.max(freehand))},
        "freehand_final_mm": {"max": float(np.max(final))},
    }


def run_bench(
    options: BenchOptions, progress: Callable[[int, int], None] | None = None
) -> tuple[dict[str, Any], list[TrialResult]]:
    """Run the protocol; returns (report, every trial's records)."""
    t0 = time.perf_counter()
    rig_config = profile_config(options.profile)
    if options.rig_overrides:
        rig_config = with_overrides(rig_config, options.rig_overrides)
    geom = rig_config.nominal
    robot = SimRig.draw_robot(rig_config, options.seed)
    open_loop = robot.open_loop_errors(geom, preplan_grid(geom))
    # the pre-plan (the calibration, done once, in good light) on clean frames: a
    # corruption (--corrupt) acts on the trials
    preplan, preplan_cycles = run_preplan(
        replace(rig_config, corruption=None), robot, options.seed, rig_id=f"sim-seed{options.seed}"
    )
    detector = DetectorConfig(adaptive=True) if options.adaptive_detector else None
    specs = protocol_trials(options.controllers, geom, options.seed, quick=options.quick)
    if options.ablation:
        specs += ablation_trials(geom, options.seed)
    workers = options.workers or os.cpu_count() or 1
    results: list[TrialResult] = []
    done = 0
    if workers == 1:
        for spec in specs:
            results.append(run_trial(spec, rig_config, robot, preplan, detector))
            done += 1
            if progress:
                progress(done, len(specs))
    else:
        # the platform's default start method (spawn on Windows and macOS): the workers
        # get everything they need as arguments, nothing from a forked parent
        method = worker_start_method(rig_config)
        context = multiprocessing.get_context(method) if method else None
        with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            futures = [
                pool.submit(_trial_worker, s, rig_config, robot, preplan, detector) for s in specs
            ]
            for fut in as_completed(futures):
                results.append(fut.result())
                done += 1
                if progress:
                    progress(done, len(specs))
    by_controller: dict[str, list[TrialResult]] = defaultdict(list)
    by_ablation: dict[str, list[TrialResult]] = defaultdict(list)
    for r in results:
        if r.spec.ablation:
            by_ablation[r.spec.ablation].append(r)
        else:
            by_controller[r.spec.controller].append(r)
    report: dict[str, Any] = {
        "profile": options.profile,
        "seed": options.seed,
        "quick": options.quick,
        "provenance": provenance(options.command),
        # the --rig file's values as given, and every parameter of the rig they make
        "rig_overrides": options.rig_overrides or {},
        "rig": rig_record(rig_config),
        # the world the trials ran on: "own" or "mujoco <version>" (docs/mujoco.md)
        "engine": engine_name(rig_config),
        "detector": "adaptive" if options.adaptive_detector else "fixed",
        "wall_s": time.perf_counter() - t0,
        "workers": workers,
        "period_ms": 1e3 * rig_config.period_s,
        "robot": {
            "open_loop_error_mm": {
                "mean": float(np.mean(open_loop)),
                "max": float(np.max(open_loop)),
            }
        },
        "preplan": {
            "samples": int(preplan.X.shape[0]),
            "poses": len(preplan_grid(geom)),
            "cycles": preplan_cycles,
        },
        "controllers": {name: _summarise(by_controller[name]) for name in options.controllers},
    }
    for name in options.controllers:
        report["controllers"][name]["cycle_ms"] = _timing_pass(
            name, specs, rig_config, robot, preplan
        )
    if by_ablation:
        report["ablation"] = {
            name: _summarise_ablation(by_ablation[name])
            for name in (ALL_ON, *ABLATIONS)
            if name in by_ablation
        }
    return report, results
