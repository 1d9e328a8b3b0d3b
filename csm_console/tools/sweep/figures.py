"""The sweep report's figures (:mod:`csm_console.tools.sweep.report` writes them beside its
tables): the gain studies' heatmaps and the robustness matrix's two, of the error and of
the command's smoothness.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from csm_console.controller.study.trials import SMOOTHNESS_TARGET

if TYPE_CHECKING:
    from csm_console.tools.sweep.report import CellStats

__all__ = ["gain_heatmaps", "matrix_heatmaps"]


def _slug(text: str) -> str:
    out = "".join(ch if ch.isalnum() else "-" for ch in text.lower())
    while "--" in out:
        out = out.replace("--", "-")
    return out.strip("-")


def gain_heatmaps(
    groups: dict[tuple[str, str, bool, str], list[CellStats]], out: Path
) -> list[Path]:
    """Per gain group (rig, controller, Kalman switch, protocol): mean error and worst
    oscillation vs gain (rows) × cell (columns)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for (rig, controller, kalman, protocol), group in groups.items():
        gains = sorted({c.gain for c in group if c.gain is not None})
        cols = list(dict.fromkeys(c.cell for c in group))
        by = {(c.gain, c.cell): c for c in group}
        err = np.array([[by[(g, k)].mean if (g, k) in by else np.nan for k in cols] for g in gains])
        reb = np.array(
            [
                [by[(g, k)].oscillation_worst if (g, k) in by else np.nan for k in cols]
                for g in gains
            ]
        )
        width = max(7.0, 2.0 + 1.5 * len(cols))
        fig, axes = plt.subplots(
            1, 2, figsize=(width, 1.6 + 0.42 * len(gains)), squeeze=False, layout="constrained"
        )
        for ax, data, title, cmap, floor in (
            (axes[0, 0], err, "mean error, mm", "viridis", None),
            (axes[0, 1], reb, "worst oscillation over the seeds, mm", "magma", 1.0),
        ):
            finite = data[np.isfinite(data)]
            lo = 0.0 if floor is not None else (float(finite.min()) if finite.size else 0.0)
            hi = float(finite.max()) if finite.size else 1.0
            hi = max(hi, floor) if floor is not None else max(hi, lo + 1e-6)
            im = ax.imshow(data, aspect="auto", cmap=cmap, origin="lower", vmin=lo, vmax=hi)
            ax.set_xticks(range(len(cols)), cols, rotation=30 if len(cols) > 4 else 0)
            ax.set_yticks(range(len(gains)), [f"{g:g}" for g in gains])
            ax.set_ylabel("gain k")
            ax.set_xlabel("speed" if protocol == "conveyor" else "cell")
            ax.set_title(title, fontsize=10)
            mid = (lo + hi) / 2
            for (i, j), v in np.ndenumerate(data):
                if math.isfinite(v):
                    ax.text(
                        j,
                        i,
                        f"{v:.1f}" if v >= 10 else f"{v:.2f}",
                        ha="center",
                        va="center",
                        fontsize=8,
                        color="black" if v > mid else "white",
                    )
            fig.colorbar(im, ax=ax, shrink=0.9)
        fig.suptitle(
            f"{controller}{'' if kalman else ' (no KF)'} — {protocol}, rig {rig}: error vs "
            f"gain × {'speed' if protocol == 'conveyor' else 'cell'}",
            fontsize=11,
        )
        path = (
            out
            / f"heatmap-{_slug(controller)}{'' if kalman else '-nokf'}-{protocol}-{_slug(rig)}.png"
        )
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def matrix_heatmaps(cells: Sequence[CellStats], out: Path) -> list[Path]:
    """The matrix's two heatmaps, variant (rig × controller variant) × cell: the worst
    error over the seeds relative to the best variant in that cell (robustness.png),
    and the worst seed's mean |Δq̇| per cycle against the protocol's smoothness target
    (smoothness.png, where the rows record it)."""
    smooth = any(math.isfinite(c.smoothness_worst) for c in cells)
    maps = [
        ("robustness.png", _worst, "Robustness: worst error over the seeds, mm", True),
        (
            "smoothness.png",
            _smoothness,
            "Smoothness: worst seed's mean |Δq̇| per cycle, rad/s",
            False,
        ),
    ][: 2 if smooth else 1]
    paths = [
        _matrix_figure(cells, out / name, value, title, relative=rel)
        for name, value, title, rel in maps
    ]
    return [p for p in paths if p is not None]


def _worst(c: CellStats) -> float:
    return c.worst


def _smoothness(c: CellStats) -> float:
    return c.smoothness_worst


def _matrix_figure(
    cells: Sequence[CellStats],
    path: Path,
    value: Callable[[CellStats], float],
    title: str,
    *,
    relative: bool,
) -> Path | None:
    """One variant × cell heatmap of ``value``; the colour is the value over the best
    variant's in its cell (``relative``) or over the protocol's smoothness target, the
    text the value itself."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.colors as mcolors
    import matplotlib.pyplot as plt

    rigs = sorted({c.rig for c in cells})
    rows = list(dict.fromkeys((c.rig, c.variant) for c in cells))
    cols = list(dict.fromkeys((c.protocol, c.cell) for c in sorted(cells, key=lambda c: c.order)))
    if len(rows) < 2 and len(cols) < 2:
        return None
    by = {(c.rig, c.variant, c.protocol, c.cell): c for c in cells}
    values = np.array(
        [[value(by[(*r, *k)]) if (*r, *k) in by else np.nan for k in cols] for r in rows]
    )
    if relative:
        scale = np.nanmin(np.where(np.isfinite(values), values, np.nan), axis=0, keepdims=True)
        scale = np.maximum(scale, 1e-3)
        label = "× the best variant in the cell"
    else:
        scale = np.array([[SMOOTHNESS_TARGET.get(p, 0.05) for p, _ in cols]])
        label = "× the protocol's target"
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = values / scale
    labels = [f"{v} — {r}" if len(rigs) > 1 else v for r, v in rows]
    fig, ax = plt.subplots(
        figsize=(max(6.0, 3.5 + 0.85 * len(cols)), max(2.5, 1.4 + 0.36 * len(rows))),
        layout="constrained",
    )
    finite = rel[np.isfinite(rel)]
    vmin = 1.0 if relative else min(0.1, float(finite.min())) if finite.size else 0.1
    vmax = max(2.0, float(finite.max())) if finite.size else 2.0
    im = ax.imshow(rel, aspect="auto", cmap="RdYlGn_r", norm=mcolors.LogNorm(vmin=vmin, vmax=vmax))
    ax.set_xticks(
        range(len(cols)),
        [f"{p[:4]}. {c}" if p != "static" else c for p, c in cols],
        rotation=35,
        ha="right",
    )
    ax.set_yticks(range(len(rows)), labels, fontsize=8 if len(rows) > 12 else 9)
    for (i, j), v in np.ndenumerate(values):
        if math.isfinite(v):
            text = f"{v:.1f}" if v >= 10 else f"{v:.2f}" if relative or v >= 0.1 else f"{v:.3f}"
            ax.text(j, i, text, ha="center", va="center", fontsize=7 if len(cols) > 10 else 8)
    bar = fig.colorbar(im, ax=ax, label=label)
    ticks = [t for t in (0.1, 0.2, 0.5, 1, 1.5, 2, 3, 5, 10, 20, 50, 100) if vmin <= t <= vmax]
    bar.set_ticks(ticks, labels=[f"{t:g}×" for t in ticks])
    bar.minorticks_off()
    ax.set_title(title, fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
