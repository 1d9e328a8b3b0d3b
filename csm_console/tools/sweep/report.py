"""``csm-console sweep-report``: Markdown tables and figures of a sweep dataset.

Reads the Parquet dataset with pyarrow only (the same files open in pandas or polars),
keeps the newest row of each trial key, and aggregates over seeds (trial and robot
seeds) per cell: a cell is one rig × controller variant × protocol cell.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from csm_console.controller.study.trials import SMOOTHNESS_TARGET
from csm_console.tools.sweep.dataset import read_dataset
from csm_console.tools.sweep.figures import gain_heatmaps, matrix_heatmaps

__all__ = ["CellStats", "aggregate", "latest_rows", "write_report"]

# the ratio over the paper's method a conveyor cell must reach (the robustness target)
CONVEYOR_TARGET = 5.0

_METRIC_NAMES = {
    "static": "final error",
    "conveyor": "RMS error, 2nd half",
    "freehand": "RMS error, 2nd half of motion",
}


def latest_rows(directory: str | Path) -> tuple[list[dict[str, Any]], int]:
    """The newest row of every trial key (a ``--force`` re-run supersedes older ones) of
    the newest code version in the dataset, and how many trials of older versions were
    left out: a dataset that outlived a code change keeps its older rows (under other
    keys), and a report is of one version of the code."""
    table = read_dataset(directory)
    newest: dict[str, dict[str, Any]] = {}

    def when(row: dict[str, Any]) -> float:
        t = row.get("finished_at")
        return t.timestamp() if t is not None else -math.inf

    for row in table.to_pylist():
        old = newest.get(row["key"])
        if old is None or when(row) >= when(old):
            newest[row["key"]] = row
    rows = list(newest.values())
    if not rows:
        return [], 0
    version = max(rows, key=when).get("code_version")
    current = [r for r in rows if r.get("code_version") == version]
    return current, len(rows) - len(current)


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def variant_label(row: dict[str, Any]) -> str:
    """Controller label, gain (unless the protocol's default), filter and the
    controller-axis values of a row."""
    parts = [str(row["controller"])]
    if row.get("gain") is not None and not row.get("gain_default"):
        parts.append(f"k={row['gain']:g}")
    if row.get("kalman") is False:
        parts.append("no KF")
    parts += [
        f"{k[5:]}={_fmt(v)}"
        for k, v in sorted(row.items())
        if k.startswith("ctrl.") and v is not None
    ]
    return " ".join(parts)


@dataclass
class CellStats:
    """One cell's trials aggregated over seeds (errors in mm)."""

    rig: str
    variant: str
    controller: str
    base: str
    gain: float | None
    kalman: bool
    protocol: str
    cell: str
    speed: float | None
    order: tuple[int, float, str] = (0, 0.0, "")
    errors: list[float] = field(default_factory=list)
    vms: list[float] = field(default_factory=list)
    oscillation: list[float | None] = field(default_factory=list)
    bounds: list[float | None] = field(default_factory=list)
    smoothness: list[float | None] = field(default_factory=list)  # mean |Δq̇|, rad/s
    completed: int = 0
    failed: int = 0

    @property
    def n(self) -> int:
        return len(self.errors)

    def _arr(self, values: Iterable[float | None]) -> np.ndarray:
        a = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
        return a

    @property
    def mean(self) -> float:
        a = self._arr(self.errors)
        return float(np.mean(a)) if a.size else math.nan

    @property
    def std(self) -> float:
        a = self._arr(self.errors)
        return float(np.std(a)) if a.size else math.nan

    @property
    def sem(self) -> float:
        """Standard error of the mean over the seeds, mm (the sample's, n − 1)."""
        a = self._arr(self.errors)
        return float(np.std(a, ddof=1) / math.sqrt(a.size)) if a.size > 1 else math.nan

    @property
    def worst(self) -> float:
        a = self._arr(self.errors)
        return float(np.max(a)) if a.size else math.nan

    @property
    def vms_mean(self) -> float:
        a = self._arr(self.vms)
        return float(np.mean(a)) if a.size else math.nan

    @property
    def bound_mean(self) -> float:
        """Mean over the seeds of the conveyor trials' reach bounds, mm (NaN: none
        recorded; csm_console.tools.sweep.tasks.reach_bound_mm)."""
        a = self._arr(self.bounds)
        return float(np.mean(a)) if a.size else math.nan

    @property
    def smoothness_worst(self) -> float:
        """The worst seed's mean |Δq̇| per cycle, rad/s (NaN: not recorded)."""
        a = self._arr(self.smoothness)
        return float(np.max(a)) if a.size else math.nan

    @property
    def oscillation_worst(self) -> float:
        a = self._arr(self.oscillation)
        return float(np.max(a)) if a.size else math.nan


def _cell_order(row: dict[str, Any]) -> tuple[int, float, str]:
    order = {"static": 0, "conveyor": 1, "freehand": 2}[row["protocol"]]
    return (order, row.get("speed_mm_s") or row.get("target_index") or 0.0, row["cell"])


def aggregate(rows: Sequence[dict[str, Any]]) -> list[CellStats]:
    """Cells in a stable order: rig, protocol, cell, controller, gain."""
    cells: dict[tuple[str, str, str, str], CellStats] = {}
    for row in rows:
        variant = variant_label(row)
        key = (row["rig"], variant, row["protocol"], row["cell"])
        c = cells.get(key)
        if c is None:
            c = cells[key] = CellStats(
                rig=row["rig"],
                variant=variant,
                controller=row["controller"],
                base=row["controller_base"],
                gain=row.get("gain"),
                kalman=bool(row.get("kalman", True)),
                protocol=row["protocol"],
                cell=row["cell"],
                speed=row.get("speed_mm_s"),
                order=_cell_order(row),
            )
        if row["status"] != "ok":
            c.failed += 1
            continue
        c.errors.append(row["error_mm"])
        c.vms.append(row["vms_error_mm"])
        c.oscillation.append(row.get("oscillation_mm"))
        c.bounds.append(row.get("reach_bound_mm"))
        c.smoothness.append(row.get("dq_mean_rad_s"))
        c.completed += bool(row["completed"])
    return sorted(
        cells.values(),
        key=lambda c: (c.rig, c.order, c.controller, c.gain or 0.0, not c.kalman, c.variant),
    )


def _f(x: float | None, digits: int = 2) -> str:
    if x is None or not math.isfinite(x):
        return "—"
    return f"{x:.{digits}f}"


def _tables(rows: Sequence[dict[str, Any]], cells: Sequence[CellStats]) -> list[str]:
    ok = [r for r in rows if r["status"] == "ok"]
    failed = [r for r in rows if r["status"] != "ok"]
    sweeps = sorted({str(r["sweep"]) for r in rows})
    commits = sorted({str(r["git_commit"]) for r in rows})
    workers = sorted({str(r["worker"]) for r in ok})
    cpu = sum(r["cpu_s"] or 0.0 for r in ok)
    rigs = sorted({c.rig for c in cells})
    lines = [
        f"# Sweep report — {', '.join(sweeps)}",
        "",
        f"{len(rows)} trials ({len(ok)} ok, {len(failed)} failed) in {len(cells)} cells; "
        f"{cpu / 60:.1f} CPU-minutes on {len(workers)} worker processes; code "
        f"{', '.join(commits)}.",
        "",
        "Errors are ground truth, mm: a static trial's final error, a conveyor trial's RMS "
        "over its second half, a freehand trial's RMS over the second half of the motion; "
        "VMS is the vision measuring system's figure for the same. *Oscillation* is the "
        "largest swing of the error between two of its turning points (reversals under "
        "0.5 mm ignored): 0 for a monotone approach, even one followed by a slow drift of "
        "the lag; an overshoot or an oscillation shows as its amplitude. mean ± std and "
        "worst are over the seeds of each cell.",
        "",
    ]
    for protocol in ("static", "conveyor", "freehand"):
        mine = [c for c in cells if c.protocol == protocol]
        if not mine:
            continue
        rig_col = len(rigs) > 1
        bound_col = protocol == "conveyor" and any(math.isfinite(c.bound_mean) for c in mine)
        lines += [
            f"## {protocol} — {_METRIC_NAMES[protocol]}, mm",
            "",
            ("| rig " if rig_col else "")
            + "| cell | variant | n | mean ± std | worst | VMS mean | oscillation worst | "
            + ("reach bound | " if bound_col else "")
            + "completed |",
            ("|---" if rig_col else "") + "|---|---|---|---|---|---|---|---|" + "---|" * bound_col,
        ]
        for c in mine:
            lines.append(
                (f"| {c.rig} " if rig_col else "")
                + f"| {c.cell} | {c.variant} | {c.n}{f' (+{c.failed} failed)' if c.failed else ''}"
                f" | {_f(c.mean)} ± {_f(c.std)} | {_f(c.worst)} | {_f(c.vms_mean)} | "
                f"{_f(c.oscillation_worst)} | "
                + (f"{_f(c.bound_mean)} | " if bound_col else "")
                + f"{c.completed}/{c.n} |"
            )
        if bound_col:
            lines += [
                "",
                "*Reach bound*: the mean over the seeds of each trial's lower bound on its "
                "score — what no controller could beat with that robot as built, the rig's "
                "drives and that belt (csm_console/controller/study/reach.py).",
            ]
        lines.append("")
    lines += _matrix_table(cells)
    lines += _smoothness_table(cells)
    lines += _ablation_table(cells)
    lines += _variant_check(cells)
    lines += _ratio_tables(cells)
    lines += _gain_tables(cells)
    if failed:
        lines += [
            "## Failed trials",
            "",
            "| controller | cell | seed | error |",
            "|---|---|---|---|",
        ]
        for r in failed[:20]:
            err = str(r["error"] or "").strip().splitlines()
            lines.append(
                f"| {r['controller']} | {r['cell']} | {r['trial_seed']} | "
                f"{(err[-1] if err else '').replace('|', '/')[:160]} |"
            )
        if len(failed) > 20:
            lines.append(f"| … | | | {len(failed) - 20} more |")
        lines.append("")
    return lines


def _main_variant(cells: Sequence[CellStats], base: str) -> str | None:
    """The variant of controller ``base`` the matrix compares: its only one, or, among
    several, the one in its own configuration (labelled by the bare name)."""
    variants = {c.variant for c in cells if c.base == base}
    if len(variants) == 1:
        return next(iter(variants))
    return base if base in variants else None


def _matrix_table(cells: Sequence[CellStats]) -> list[str]:
    """The robustness matrix: rig × cell, paper / improved = ratio (means over the
    seeds), when the sweep has one variant of each (or, of several, one in its own
    configuration: :func:`_main_variant`). A conveyor cell whose trials recorded reach
    bounds also shows the best ratio any controller could have had there (the paper's
    error over the bound) when that is under CONVEYOR_TARGET; the summary gives each
    protocol's worst cell, and for the conveyor the worst among the cells that target
    can be met on."""
    paper, improved = _main_variant(cells, "paper"), _main_variant(cells, "improved")
    if paper is None or improved is None:
        return []
    cells = [c for c in cells if c.variant in (paper, improved)]
    by = {(c.rig, c.base, c.cell): c for c in cells}
    rigs = list(dict.fromkeys(c.rig for c in cells))
    cols = list(dict.fromkeys(c.cell for c in sorted(cells, key=lambda c: c.order)))
    lines = [
        f"## Robustness matrix — {paper} / {improved} = ratio (mean error over the seeds, mm)",
        "",
        "| rig | " + " | ".join(cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    worst: dict[str, tuple[float, str]] = {}
    beyond: list[str] = []
    for rig in rigs:
        out = []
        for col in cols:
            p, i = by.get((rig, "paper", col)), by.get((rig, "improved", col))
            if p is None or i is None or not (math.isfinite(p.mean) and math.isfinite(i.mean)):
                out.append("—")
                continue
            ratio = p.mean / i.mean if i.mean > 0 else math.inf
            where = f"{rig}, {col}: {p.mean:.2f} / {i.mean:.2f} mm"
            text = f"{p.mean:.2f} / {i.mean:.2f} = {ratio:.1f}×"
            bound = i.bound_mean
            possible = p.mean / bound if bound > 0 else math.inf
            if possible < CONVEYOR_TARGET:
                text += f" (≤ {possible:.1f}× possible)"
                beyond.append(f"{where}, reach bound {bound:.2f} mm: ≤ {possible:.1f}× possible")
            elif p.protocol == "conveyor" and math.isfinite(bound):  # a bound says so
                key = "conveyor, within reach"
                if key not in worst or ratio < worst[key][0]:
                    worst[key] = (ratio, where)
            out.append(text)
            if p.protocol not in worst or ratio < worst[p.protocol][0]:
                worst[p.protocol] = (ratio, where)
        lines.append(f"| {rig} | " + " | ".join(out) + " |")
    lines += ["", "Worst cell per protocol (lowest ratio):", ""]
    order = ("static", "conveyor", "conveyor, within reach", "freehand")
    lines += [f"- {k}: {worst[k][0]:.1f}× ({worst[k][1]})" for k in order if k in worst]
    if beyond:
        lines += [
            "",
            f"Conveyor cells that no controller can win by {CONVEYOR_TARGET:g}× (the "
            "paper's error over the trials' mean reach bound is less):",
            "",
            *[f"- {b}" for b in beyond],
        ]
    return [*lines, ""]


def _variant_check(cells: Sequence[CellStats]) -> list[str]:
    """improved in its own configuration against each of its other variants (e.g. with
    the loop identification switched off): every cell where it is worse, and whether by
    more than the seeds' spread (the difference of the means above two standard errors,
    √(se₁² + se₂²)) or within it."""
    main = _main_variant(cells, "improved")
    others = sorted({c.variant for c in cells if c.base == "improved"} - {main})
    if main is None or not others:
        return []
    by = {(c.rig, c.variant, c.cell): c for c in cells}
    lines: list[str] = []
    for other in others:
        pairs = [
            (c, by[(c.rig, other, c.cell)])
            for c in cells
            if c.variant == main
            and (c.rig, other, c.cell) in by
            and math.isfinite(c.mean)
            and math.isfinite(by[(c.rig, other, c.cell)].mean)
        ]
        worse = [(c, o) for c, o in pairs if c.mean > o.mean]
        beyond = [(c, o) for c, o in worse if _beyond_spread(c, o)]
        lines += [
            f"## {main} against {other}: worse in {len(worse)} of {len(pairs)} cells, "
            f"{len(beyond)} of them by more than the seeds' spread",
            "",
        ]
        if worse:
            lines += [
                f"| rig | cell | {main} | {other} | ratio | beyond the spread |",
                "|---|---|---|---|---|---|",
                *(
                    f"| {c.rig} | {c.cell} | {_f(c.mean)} ± {_f(c.sem)} | "
                    f"{_f(o.mean)} ± {_f(o.sem)} | {o.mean / c.mean:.2f}× | "
                    f"{'yes' if _beyond_spread(c, o) else 'no'} |"
                    for c, o in worse
                ),
                "",
            ]
    return lines


def _smoothness_table(cells: Sequence[CellStats]) -> list[str]:
    """Per protocol, each controller variant's worst cell of mean |Δq̇| and how many of
    its cells miss the protocol's target (SMOOTHNESS_TARGET)."""
    have = [c for c in cells if math.isfinite(c.smoothness_worst)]
    if not have:
        return []
    variants = list(dict.fromkeys(c.variant for c in have))
    lines = [
        "## The command's smoothness — worst seed's mean |Δq̇| per cycle, rad/s",
        "",
        "Per protocol and controller variant: the worst cell (its rig and cell) and how "
        "many cells miss the protocol's target (conveyor 0.03, freehand and static 0.05 "
        "rad/s per 48 ms cycle; docs/bench.md).",
        "",
        "| protocol | " + " | ".join(variants) + " |",
        "|---|" + "---|" * len(variants),
    ]
    for protocol in ("static", "conveyor", "freehand"):
        row = []
        for v in variants:
            mine = [c for c in have if c.variant == v and c.protocol == protocol]
            if not mine:
                row.append("—")
                continue
            worst = max(mine, key=lambda c: c.smoothness_worst)
            target = SMOOTHNESS_TARGET[protocol]
            missed = sum(c.smoothness_worst > target for c in mine)
            row.append(
                f"{worst.smoothness_worst:.3f} ({worst.rig}, {worst.cell}); "
                f"{missed}/{len(mine)} over"
            )
        lines.append(f"| {protocol} | " + " | ".join(row) + " |")
    lines.append("")
    return lines


def _ablation_table(cells: Sequence[CellStats]) -> list[str]:
    """improved with one part switched off (a variant of base "improved" other than the
    main one) against improved, cell by cell on each rig: the geometric mean of the
    error's and of the mean |Δq̇|'s ratios, and the cells where switching it off is
    better or worse by more than 10 % (and 0.02 mm)."""
    main = _main_variant(cells, "improved")
    if main is None:
        return []
    by = {(c.rig, c.protocol, c.cell, c.variant): c for c in cells}
    others = list(
        dict.fromkeys(c.variant for c in cells if c.base == "improved" and c.variant != main)
    )
    if not others:
        return []
    lines = [
        f"## Every part's place — {main} with one part switched off, against {main}",
        "",
        "Cell by cell on every rig: the geometric mean of the ratio of the errors and of "
        "the mean |Δq̇| (below 1: better without the part), and the cells where switching "
        "the part off changes the error by more than 10 % and 0.02 mm (the largest "
        "improvement named).",
        "",
        "| switched off | error × | mean \\|Δq̇\\| × | cells better without | cells worse "
        "without | largest improvement without |",
        "|---|---|---|---|---|---|",
    ]
    for v in others:
        pairs = [
            (c, by[(c.rig, c.protocol, c.cell, main)])
            for c in cells
            if c.variant == v and (c.rig, c.protocol, c.cell, main) in by
        ]
        pairs = [(o, m) for o, m in pairs if math.isfinite(o.mean) and math.isfinite(m.mean)]
        if not pairs:
            continue
        err = [math.log(max(o.mean, 1e-3) / max(m.mean, 1e-3)) for o, m in pairs]
        dq = [
            math.log(max(o.smoothness_worst, 1e-4) / max(m.smoothness_worst, 1e-4))
            for o, m in pairs
            if math.isfinite(o.smoothness_worst) and math.isfinite(m.smoothness_worst)
        ]
        better = [(o, m) for o, m in pairs if o.mean < 0.9 * m.mean and m.mean - o.mean > 0.02]
        worse = [(o, m) for o, m in pairs if o.mean > 1.1 * m.mean and o.mean - m.mean > 0.02]
        top = max(better, key=lambda om: om[1].mean - om[0].mean, default=None)
        lines.append(
            f"| {v} | {math.exp(float(np.mean(err))):.2f} | "
            + (f"{math.exp(float(np.mean(dq))):.2f}" if dq else "—")
            + f" | {len(better)} | {len(worse)} | "
            + (
                f"{top[0].rig}, {top[0].cell}: {top[1].mean:.2f} → {top[0].mean:.2f} mm"
                if top
                else "—"
            )
            + " |"
        )
    lines.append("")
    return lines


def _beyond_spread(a: CellStats, b: CellStats) -> bool:
    """a's mean error exceeds b's by more than two standard errors of the difference
    (False when either has a single seed: no spread to compare with)."""
    se = math.hypot(a.sem, b.sem)
    return math.isfinite(se) and a.mean - b.mean > 2.0 * se


def _ratio_tables(cells: Sequence[CellStats]) -> list[str]:
    """paper / improved mean error: at the same gain and filter, and each at its best."""
    same: dict[tuple[Any, ...], dict[str, list[CellStats]]] = defaultdict(lambda: defaultdict(list))
    best: dict[tuple[str, str, str], dict[str, CellStats]] = defaultdict(dict)
    order: dict[tuple[str, str, str], Any] = {}
    for c in cells:
        if c.base not in ("paper", "improved") or not math.isfinite(c.mean):
            continue
        same[(c.rig, c.protocol, c.cell, c.gain, c.kalman)][c.base].append(c)
        k = (c.rig, c.protocol, c.cell)
        order.setdefault(k, c.order)
        if c.base not in best[k] or c.mean < best[k][c.base].mean:
            best[k][c.base] = c
    pairs = [
        (k, v["paper"][0], v["improved"][0])
        for k, v in same.items()
        if len(v.get("paper", [])) == 1 and len(v.get("improved", [])) == 1
    ]
    lines: list[str] = []
    if pairs:
        lines += [
            "## paper / improved — same gain and filter (mean error ratio; > 1: improved is "
            "better)",
            "",
            "| rig | cell | gain | KF | paper | improved | ratio |",
            "|---|---|---|---|---|---|---|",
        ]
        for (rig, _, cell, gain, kf), p, i in pairs:
            lines.append(
                f"| {rig} | {cell} | {_f(gain, 1)} | {'on' if kf else 'off'} | {_f(p.mean)} | "
                f"{_f(i.mean)} | {p.mean / i.mean:.1f}× |"
            )
        lines.append("")
    both = [(k, v) for k, v in best.items() if "paper" in v and "improved" in v]
    if both:
        both.sort(key=lambda kv: (kv[0][0], order[kv[0]]))
        lines += [
            "## paper / improved — each at its best variant in the cell",
            "",
            "| rig | cell | paper (best variant) | improved (best variant) | ratio |",
            "|---|---|---|---|---|",
        ]
        for (rig, _, cell), v in both:
            p, i = v["paper"], v["improved"]
            lines.append(
                f"| {rig} | {cell} | {_f(p.mean)} ({p.variant}) | {_f(i.mean)} ({i.variant}) | "
                f"{p.mean / i.mean:.1f}× |"
            )
        lines.append("")
    return lines


def _gain_groups(cells: Sequence[CellStats]) -> dict[tuple[str, str, bool, str], list[CellStats]]:
    """Cells of one rig × controller (other variant parameters equal) × filter ×
    protocol that differ by gain; only groups with two gains or more."""
    groups: dict[tuple[str, str, bool, str], list[CellStats]] = defaultdict(list)
    for c in cells:
        if c.gain is None or f"k={c.gain:g}" not in c.variant.split():
            continue
        rest = c.variant.replace(f"k={c.gain:g}", "").replace("no KF", "").split()
        groups[(c.rig, " ".join(rest), c.kalman, c.protocol)].append(c)
    return {k: v for k, v in groups.items() if len({c.gain for c in v}) > 1}


def _gain_tables(cells: Sequence[CellStats]) -> list[str]:
    lines: list[str] = []
    for (rig, controller, kalman, protocol), group in _gain_groups(cells).items():
        gains = sorted({c.gain for c in group if c.gain is not None})
        cols = list(dict.fromkeys(c.cell for c in group))
        by = {(c.gain, c.cell): c for c in group}
        lines += [
            f"## Gain study — {controller}{'' if kalman else ' (no KF)'}, {protocol}, rig {rig}",
            "",
            "mean error (worst oscillation over the seeds), mm",
            "",
            "| k | " + " | ".join(cols) + " |",
            "|---|" + "---|" * len(cols),
        ]
        for g in gains:
            cells_txt = []
            for col in cols:
                c = by.get((g, col))
                cells_txt.append(f"{_f(c.mean)} ({_f(c.oscillation_worst)})" if c else "—")
            lines.append(f"| {g:g} | " + " | ".join(cells_txt) + " |")
        lines.append("")
    return lines


def _main_variants_only(cells: Sequence[CellStats]) -> list[CellStats]:
    """With several variants of a controller (an ablation), each controller's main one
    (:func:`_main_variant`): the matrix's maps keep one row per rig and controller
    readable, the ablation's table has the rest."""
    mains = {b: _main_variant(cells, b) for b in {c.base for c in cells}}
    several = any(len({c.variant for c in cells if c.base == b}) > 1 for b in mains)
    if several and all(mains.values()):
        return [c for c in cells if c.variant == mains[c.base]]
    return list(cells)


def write_report(dataset: Path, out: Path) -> list[Path]:
    """Write ``out/report.md`` and its figures; returns their paths.

    Raises:
        ValueError: the dataset has no rows.
    """
    rows, older = latest_rows(dataset)
    if not rows:
        raise ValueError(f"{dataset} holds no sweep rows (part-*.parquet)")
    out.mkdir(parents=True, exist_ok=True)
    cells = aggregate(rows)
    lines = _tables(rows, cells)
    if older:
        lines[1:1] = [
            "",
            f"({older} trials of older code versions in the dataset are left out: the "
            "report is of its newest version.)",
        ]
    figures = gain_heatmaps(_gain_groups(cells), out)
    figures += matrix_heatmaps(_main_variants_only(cells), out)
    if figures:
        lines += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figures] + [""]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return [report, *figures]
