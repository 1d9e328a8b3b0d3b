"""Figures like the paper's Figs 6–8 from bench trials (matplotlib, written as PNG)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from csm_console.controller.study.experiments import OWN, TrialResult

__all__ = ["write_figures"]

_COORDS = ("u¹", "v¹", "u²", "v²")


def _pick(
    results: Sequence[TrialResult], controller: str, protocol: str, **match: object
) -> TrialResult | None:
    for r in results:
        s = r.spec
        if (
            s.controller == controller
            and s.protocol == protocol
            and all(getattr(s, k) == v for k, v in match.items())
        ):
            return r
    return None


def _static(r: TrialResult, path: Path) -> None:
    fig, (ax_e, ax_q) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for j in range(r.e_vec.shape[1]):
        ax_e.plot(r.t, r.e_vec[:, j], label=_COORDS[j] if j < 4 else f"e{j}")
    ax_e.set_ylabel("camera-space error (px)")
    ax_e.legend(ncol=4, fontsize=8)
    ax_e.grid(alpha=0.3)
    for i in range(3):
        ax_q.plot(r.t, r.q_dot[:, i], label=f"q̇{i + 1}")
    ax_q.set_ylabel("joint velocity (rad/s)")
    ax_q.set_xlabel("time (s)")
    ax_q.legend(fontsize=8)
    ax_q.grid(alpha=0.3)
    fig.suptitle(
        f"Static positioning — {r.spec.controller}, "
        f"{'its own gains' if r.spec.gain_key == OWN else f'k = {r.spec.gain:g}'}, "
        f"final error {r.metrics['error_mm']:.2f} mm"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _conveyor(trials: Sequence[TrialResult], path: Path) -> None:
    fig, axes = plt.subplots(2, len(trials), figsize=(4 * len(trials), 6), squeeze=False)
    for col, r in enumerate(trials):
        for j in range(r.e_vec.shape[1]):
            axes[0, col].plot(r.t, r.e_vec[:, j], label=_COORDS[j] if j < 4 else f"e{j}")
        gain = "own gains" if r.spec.gain_key == OWN else f"k = {r.spec.gain:g}"
        axes[0, col].set_title(f"{r.spec.speed:g} mm/s, {gain}")
        axes[0, col].set_ylabel("camera-space error (px)")
        axes[0, col].grid(alpha=0.3)
        axes[1, col].plot(r.t, r.true_err_mm, label="ground truth")
        axes[1, col].plot(r.t, r.vms_err_mm, label="vision measuring system", alpha=0.7)
        axes[1, col].set_ylabel("3D error (mm)")
        axes[1, col].set_xlabel("time (s)")
        axes[1, col].grid(alpha=0.3)
    axes[0, 0].legend(ncol=2, fontsize=8)
    axes[1, 0].legend(fontsize=8)
    fig.suptitle(f"Conveyor tracking — {trials[0].spec.controller}, Kalman feedforward on")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _freehand(trials: Sequence[TrialResult], path: Path, title: str) -> None:
    """The paths in a grid as in the paper's Fig 8: target and end-effector in the
    path's plane, with the 3D error over time beneath each."""
    cols = 3
    rows = (len(trials) + cols - 1) // cols
    fig = plt.figure(figsize=(4.2 * cols, 5.0 * rows))
    grid = fig.add_gridspec(2 * rows, cols, height_ratios=[3, 1.2] * rows)
    for n, r in enumerate(trials):
        row, col = divmod(n, cols)
        ax = fig.add_subplot(grid[2 * row, col])
        ax.plot(r.target_mm[:, 0], r.target_mm[:, 1], label="target", lw=1)
        ax.plot(r.ee_mm[:, 0], r.ee_mm[:, 1], label="end-effector", lw=1)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(
            f"{str(r.spec.path).replace('_', ' ')}: RMS {r.metrics['rms_mm']:.2f} mm, "
            f"final {r.metrics['final_mm']:.2f} mm",
            fontsize=9,
        )
        ax.set_xlabel("x (mm)", fontsize=8)
        ax.set_ylabel("y (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if n == 0:
            ax.legend(fontsize=7)
        err = fig.add_subplot(grid[2 * row + 1, col])
        err.semilogy(r.t, np.maximum(r.true_err_mm, 1e-2), lw=1)
        err.set_xlabel("time (s)", fontsize=8)
        err.set_ylabel("3D error (mm)", fontsize=8)
        err.tick_params(labelsize=7)
        err.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _intercept(r: TrialResult, path: Path) -> None:
    """The approach to a moving target beside the intercept the planner predicted:
    the paths in x–z with the predicted meeting points, and the predicted meeting time
    cycle by cycle (ruckig's, or when the landing plans its gaps closed) against the
    time the error first fell below 5 mm."""
    assert r.plan_meet_t is not None and r.plan_meet_mm is not None
    fig, (ax_p, ax_t) = plt.subplots(1, 2, figsize=(12, 4.8))
    ax_p.plot(r.target_mm[:, 0], r.target_mm[:, 2], label="target (belt)", lw=1.5)
    ax_p.plot(r.ee_mm[:, 0], r.ee_mm[:, 2], ".-", label="end-effector", lw=1, ms=3)
    ok = np.isfinite(r.plan_meet_t)
    if ok.any():
        sc = ax_p.scatter(
            r.plan_meet_mm[ok, 0],
            r.plan_meet_mm[ok, 2],
            c=r.t[ok],
            cmap="viridis",
            s=18,
            marker="x",
            label="meeting point planned at t",
        )
        fig.colorbar(sc, ax=ax_p, label="t when planned (s)")
    ax_p.set_xlabel("x (mm)")
    ax_p.set_ylabel("z (mm)")
    ax_p.set_aspect("equal", adjustable="datalim")
    ax_p.grid(alpha=0.3)
    ax_p.legend(fontsize=8, loc="upper left")
    ax_p.set_title(f"Approach at {r.spec.speed:g} mm/s (RMS {r.metrics['rms_mm']:.2f} mm)")
    reached = np.flatnonzero(r.true_err_mm < 5.0)
    if ok.any():
        ax_t.plot(r.t[ok], r.plan_meet_t[ok], "-", color="C0", lw=1, alpha=0.5)
        landing = ok & (r.plan_landing if r.plan_landing is not None else False)
        for which, marker, color, label in (
            (ok & ~landing, "o", "C0", "planned meeting time (ruckig)"),
            (landing, "s", "C2", "landing: planned gaps closed by"),
        ):
            if which.any():
                ax_t.plot(r.t[which], r.plan_meet_t[which], marker, color=color, ms=4, label=label)
    if reached.size:
        ax_t.axhline(r.t[reached[0]], color="C3", ls="--", label="error < 5 mm (actual)")
    ax_t.set_xlabel("cycle time (s)")
    ax_t.set_ylabel("meeting time (s)")
    ax_t.grid(alpha=0.3)
    ax_t.legend(fontsize=8)
    ax_t.set_title("The plan, re-made every cycle")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _ablations(summary: dict[str, Any], path: Path) -> None:
    """improved with each switch reverted: one bar group per protocol cell."""
    names = list(summary)
    cells: list[tuple[str, Callable[[dict[str, Any]], float]]] = [
        ("static mean", lambda s: float(s["static_mean_mm"])),
        *[
            (f"conveyor {v}", lambda s, v=v: float(s["conveyor_rms_mm"][v]))
            for v in summary[names[0]]["conveyor_rms_mm"]
        ],
        ("freehand mean", lambda s: float(s["freehand_rms_mm"]["mean"])),
    ]
    fig, axes = plt.subplots(1, len(cells), figsize=(3.2 * len(cells), 0.35 * len(names) + 2))
    for ax, (label, get) in zip(axes, cells, strict=True):
        values = [get(summary[n]) for n in names]
        ax.barh(range(len(names)), values, color=["C2"] + ["C0"] * (len(names) - 1))
        ax.set_yticks(range(len(names)))
        ax.set_yticklabels(names if ax is axes[0] else [""] * len(names), fontsize=8)
        ax.invert_yaxis()
        ax.set_title(f"{label} (mm)", fontsize=9)
        ax.grid(alpha=0.3, axis="x")
        ax.tick_params(labelsize=7)
    fig.suptitle("improved with one switch reverted (first bar: all on)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_figures(
    results: Sequence[TrialResult],
    directory: Path,
    ablation: dict[str, Any] | None = None,
) -> list[Path]:
    """Fig 6 (static: camera-space error and joint velocities), Fig 7 (conveyor at each
    speed: camera-space and 3D error), Fig 8 (the six freehand paths in a grid), one set
    per CSM controller — the paper's method at its gains, improved in its own
    configuration — and for improved the approach beside its planned intercept; with
    ``ablation`` (the report's summary of the ablation study) a figure of it. Returns
    the files written."""
    directory.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    plain = [r for r in results if not r.spec.ablation]
    for name in sorted({r.spec.controller for r in plain} - {"kinematic"}):
        own = name == "improved"
        static = _pick(plain, name, "static", **({"gain_key": OWN} if own else {"gain": 2.3}))
        if static is not None:
            written.append(directory / f"fig6_static_{name}.png")
            _static(static, written[-1])
        speeds = sorted(
            {r.spec.speed for r in plain if r.spec.protocol == "conveyor" and r.spec.speed}
        )
        key = OWN if own else "3.1"
        conveyor = [
            c
            for c in (
                _pick(plain, name, "conveyor", speed=v, kalman=True, gain_key=key) for v in speeds
            )
            if c is not None
        ]
        if conveyor:
            written.append(directory / f"fig7_conveyor_{name}.png")
            _conveyor(conveyor, written[-1])
            if own:
                written.append(directory / "fig7_intercept_improved.png")
                _intercept(conveyor[-1], written[-1])
        key = OWN if own else "2.7"
        freehand = [
            r
            for r in plain
            if r.spec.controller == name
            and r.spec.protocol == "freehand"
            and r.spec.gain_key == key
        ]
        if freehand:
            written.append(directory / f"fig8_freehand_{name}.png")
            gain = "its own gains" if own else f"k = {freehand[0].spec.gain:g}"
            _freehand(freehand, written[-1], f"Freehand trajectories — {name}, {gain}")
    if ablation:
        written.append(directory / "ablation_improved.png")
        _ablations(ablation, written[-1])
    return written
