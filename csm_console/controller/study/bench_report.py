"""The bench's report as text: the paper's Tables 1–3 with the published numbers beside
each controller's, the cycle compute time, the vision measuring system beside ground
truth and the ablation study (``csm-console bench`` prints it and writes it as Markdown).

:func:`format_report` is pure: it turns the report of
:func:`csm_console.controller.study.bench.run_bench` and the published numbers
(:func:`load_paper_results`, shipped as data) into a string.
"""

from __future__ import annotations

import json
import math
from importlib import resources
from typing import Any

import numpy as np

__all__ = ["format_report", "load_paper_results"]


def load_paper_results() -> dict[str, Any]:
    """The paper's Tables 1–4 (shipped as data:
    csm_console/controller/study/data/paper_results.json)."""
    text = (
        resources.files("csm_console.controller.study.data")
        .joinpath("paper_results.json")
        .read_text()
    )
    data: dict[str, Any] = json.loads(text)
    return data


def _f(x: float | None, width: int = 8, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—".rjust(width)
    return f"{x:{width}.{digits}f}"


def _ratio(published: float | None, ours: float | None) -> str:
    if published is None or ours is None or not ours or not math.isfinite(ours):
        return "—".rjust(7)
    return f"{published / ours:6.1f}×"


def _smoothness_table(ctrl: dict[str, Any]) -> list[str]:
    """The command's smoothness per controller and cell (docs/bench.md)."""
    names = [n for n in ctrl if "smoothness" in ctrl[n]]
    cells = sorted({c for n in names for c in ctrl[n]["smoothness"]})
    if not cells:
        return []
    lines = [
        "## The command's smoothness (|Δq̇| per cycle over the scored window, rad/s)",
        "",
        "Per cell, each controller's mean |Δq̇| (mean over its trials) / the worst "
        "trial's p99 / its share of cycles the safety filter's acceleration limit clips "
        "(a freehand path adds the largest step at the hand's stop). The window: the "
        "conveyor's second half, the freehand's second half of the motion and the stop "
        "after it, a static trial from 0.5 s on. After the semicolon, the worst trial's "
        "p99 over the whole trial from 0.5 s on (the intercept and a hand's first "
        "seconds, which the window leaves out).",
        "",
        "| cell | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for cell in cells:
        row = []
        for n in names:
            m = ctrl[n]["smoothness"].get(cell)
            if m is None:
                row.append("—")
                continue
            text = (
                f"{_f(m['dq_mean_rad_s'], 0, 3)} / {_f(m['dq_p99_rad_s'], 0, 2)} / "
                f"{100 * m['clipped_share']:.1f} %"
            )
            if math.isfinite(m.get("stop_step_rad_s", math.nan)):
                text += f" (stop {m['stop_step_rad_s']:.2f})"
            if math.isfinite(m.get("dq_p99_start_rad_s", math.nan)):
                text += f"; {m['dq_p99_start_rad_s']:.2f}"
            row.append(text)
        lines.append(f"| {cell} | " + " | ".join(row) + " |")
    lines.append("")
    return lines


def format_report(report: dict[str, Any], paper: dict[str, Any]) -> str:
    """Tables 1–3 as Markdown-compatible text, published numbers beside ours."""
    ctrl = report["controllers"]
    names = list(ctrl)
    lines = [
        f"# csm-console bench — profile {report['profile']}, seed {report['seed']}"
        f"{' (quick)' if report.get('quick') else ''}",
        "",
    ]
    ol = report["robot"]["open_loop_error_mm"]
    lines += [
        f"Drawn robot: open-loop (nominal IK) error mean {ol['mean']:.2f} mm, max "
        f"{ol['max']:.2f} mm over the pre-plan grid (paper's kinematic control: "
        f"{paper['open_loop_kinematic_error_mm']} mm). Pre-plan: "
        f"{report['preplan']['samples']}/{report['preplan']['poses']} poses sampled. "
        f"Wall time {report['wall_s']:.1f} s on {report['workers']} workers.",
        "",
    ]

    pub = paper["static"]
    lines += [
        "## Table 1 — static positioning (ground-truth error, mm)",
        "",
        "| controller | gain | mean | max | min | std | duration s | VMS mean | published/ours |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| published | 2.3 | {pub['mean_mm']} | {pub['max_mm']} | {pub['min_mm']} | "
        f"{pub['std_mm']} | {pub['mean_task_duration_s']} | — | — |",
    ]
    for name in names:
        for key in [k for k in ctrl[name] if k.startswith("static")]:
            b = ctrl[name][key]
            lines.append(
                f"| {name} | {b['gain']} | {_f(b['mean_mm'])} | {_f(b['max_mm'])} | "
                f"{_f(b['min_mm'])} | {_f(b['std_mm'])} | {_f(b['duration_s'])} | "
                f"{_f(b['vms_mean_mm'])} | {_ratio(pub['mean_mm'], b['mean_mm'])} |"
            )
    lines.append("")

    pconv = paper["conveyor_rms_mm"]
    lines += [
        "## Table 2 — conveyor tracking (RMS ground-truth error over the second half, mm)",
        "",
        "| speed mm/s | gain | published (KF) | "
        + " | ".join(f"{n} KF | {n} no KF" for n in names)
        + " | published/paper | paper/improved |",
        "|---|---|---|" + "---|---|" * len(names) + "---|---|",
    ]
    speeds = sorted({s for n in names for s in ctrl[n].get("conveyor", {})}, key=float)
    for speed in speeds:
        gains = sorted(
            {g for n in names for g in ctrl[n].get("conveyor", {}).get(speed, {})},
            key=lambda g: (not g[0].isdigit(), g),
        )
        for gain in gains:
            published = pconv.get(speed, {}).get(gain)
            cells = []
            for n in names:
                c = ctrl[n].get("conveyor", {}).get(speed, {}).get(gain, {})
                cells += [_f(c.get("kf")), _f(c.get("no_kf"))]
            pap = ctrl.get("paper", {}).get("conveyor", {}).get(speed, {}).get(gain, {}).get("kf")
            imp = (
                ctrl.get("improved", {}).get("conveyor", {}).get(speed, {}).get(gain, {}).get("kf")
            )
            lines.append(
                f"| {speed} | {gain} | {_f(published)} | "
                + " | ".join(cells)
                + f" | {_ratio(published, pap)} | {_ratio(pap, imp)} |"
            )
    lines.append("")

    pf = paper["freehand"]
    lines += [
        "## Table 3 — freehand (RMS during motion / final error after the stop, mm)",
        "",
        "| path | published | "
        + " | ".join(
            n if k == "freehand" else f"{n} ({k.split('_', 1)[1]})"
            for n in names
            for k in ctrl[n]
            if k.startswith("freehand") and not k.endswith("_vms")
        )
        + " |",
        "|---|---|"
        + "---|"
        * sum(
            1 for n in names for k in ctrl[n] if k.startswith("freehand") and not k.endswith("_vms")
        ),
    ]
    paths = [
        p
        for p in ("circle", "square", "figure_eight", "lemniscate", "zig_zag", "decreasing_spiral")
        if any(p in ctrl[n].get("freehand", {}) for n in names)
    ]
    for path in paths:
        p = pf.get(path)
        cells = [f"{p['rms_mm']} / {p['final_mm']}" if p else "—"]
        for n in names:
            for key in [k for k in ctrl[n] if k.startswith("freehand") and not k.endswith("_vms")]:
                m = ctrl[n][key].get(path)
                cells.append(f"{_f(m['rms_mm'], 0)} / {_f(m['final_mm'], 0)}" if m else "—")
        lines.append(f"| {path} | " + " | ".join(cells) + " |")
    lines.append("")

    lines += [
        "## Cycle compute time (detection of both markers in both images + weighted "
        "re-estimation + law), ms",
        "",
        "CPU time of the cycle on one core (2 static, 3 conveyor and 2 freehand trials, run "
        "after the others in this process); in brackets, wall-clock time of the same "
        "cycles, which includes any preemption of the process (on a shared VM, steal time). "
        "Split: the median CPU time of finding both markers in every image, and the "
        "median and p99 of the rest of the cycle (target filter, view-parameter re-fit, "
        "law, planner).",
        "",
        f"| controller | median | p99 | detection, median | the rest, median / p99 "
        f"| period (published {paper['control_cycle_ms']}) |",
        "|---|---|---|---|---|---|",
    ]
    for n in names:
        c = ctrl[n]["cycle_ms"]
        lines.append(
            f"| {n} | {_f(c['median'], 0, 2)} ({_f(c.get('wall_median'), 0, 2)}) | "
            f"{_f(c['p99'], 0, 2)} ({_f(c.get('wall_p99'), 0, 2)}) | "
            f"{_f(c.get('detect_median'), 0, 2)} | "
            f"{_f(c.get('rest_median'), 0, 2)} / {_f(c.get('rest_p99'), 0, 2)} | "
            f"{report['period_ms']:.1f} |"
        )
    lines.append("")
    lines += _smoothness_table(ctrl)
    lines += [
        "## Vision measuring system beside ground truth (mean of the errors above, mm)",
        "",
        "| controller | static GT / VMS | conveyor (KF) GT / VMS | freehand GT / VMS |",
        "|---|---|---|---|",
    ]
    for n in names:
        c = ctrl[n]
        conv = [
            (g["kf"], c["conveyor_vms"][sp][k]["kf"])
            for sp, gains in c.get("conveyor", {}).items()
            for k, g in gains.items()
            if "kf" in g
        ]
        free = [
            (m["rms_mm"], c["freehand_vms"][p]["rms_mm"]) for p, m in c.get("freehand", {}).items()
        ]
        cells = [
            f"{_f(c['static']['mean_mm'], 0)} / {_f(c['static']['vms_mean_mm'], 0)}"
            if "static" in c
            else "—"
        ]
        for pairs in (conv, free):
            cells.append(
                f"{_f(float(np.mean([a for a, _ in pairs])), 0)} / "
                f"{_f(float(np.nanmean([b for _, b in pairs])), 0)}"
                if pairs
                else "—"
            )
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    lines.append("")
    if "ablation" in report:
        lines += [
            "",
            "## What each addition of `improved` buys (its own configuration with one switch "
            "reverted at a time, same seeds)",
            "",
            "| variant | static mean | conveyor 70 | conveyor 95 | conveyor 120 | "
            "freehand RMS mean / max | freehand final max | mean \\|Δq̇\\| static / "
            "conveyor / freehand, rad/s per cycle |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for name, a in report["ablation"].items():
            c = a["conveyor_rms_mm"]
            dq = a.get("dq_mean_rad_s", {})
            lines.append(
                f"| {name} | {_f(a['static_mean_mm'])} | {_f(c.get('70'))} | "
                f"{_f(c.get('95'))} | {_f(c.get('120'))} | "
                f"{_f(a['freehand_rms_mm']['mean'], 0)} / "
                f"{_f(a['freehand_rms_mm']['max'], 0)} | "
                f"{_f(a['freehand_final_mm']['max'])} | "
                + " / ".join(_f(dq.get(p), 0, 3) for p in ("static", "conveyor", "freehand"))
                + " |"
            )
    vms = paper["vision_measuring_system"]
    lines += [
        "",
        f"Vision measuring system (docs/math.md §6) errors are reported beside ground truth; "
        f"the paper validated its VMS at {vms['mean_mm']:.3f} ± {vms['std_mm']:.3f} mm.",
        "",
    ]
    return "\n".join(lines)
