"""Figures like the paper's Figs 6–8 from bench trials (matplotlib, written as PNG)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from controller.experiments import TrialResult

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
        f"Static positioning — {r.spec.controller}, k = {r.spec.gain:g}, "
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
        axes[0, col].set_title(f"{r.spec.speed:g} mm/s, k = {r.spec.gain:g}")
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


def _freehand(trials: Sequence[TrialResult], path: Path) -> None:
    fig, axes = plt.subplots(2, len(trials), figsize=(3.2 * len(trials), 6.4), squeeze=False)
    for col, r in enumerate(trials):
        ax = axes[0, col]
        ax.plot(r.target_mm[:, 0], r.target_mm[:, 1], label="target", lw=1)
        ax.plot(r.ee_mm[:, 0], r.ee_mm[:, 1], label="end-effector", lw=1)
        ax.set_aspect("equal")
        ax.set_title(str(r.spec.path).replace("_", " "))
        ax.set_xlabel("x (mm)")
        axes[1, col].plot(r.t, r.true_err_mm)
        axes[1, col].set_xlabel("time (s)")
        axes[1, col].grid(alpha=0.3)
    axes[0, 0].set_ylabel("y (mm)")
    axes[1, 0].set_ylabel("3D error (mm)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(
        f"Freehand trajectories — {trials[0].spec.controller}, k = {trials[0].spec.gain:g}"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(results: Sequence[TrialResult], directory: Path) -> list[Path]:
    """Fig 6 (static: camera-space error and joint velocities), Fig 7 (conveyor at each
    speed: camera-space and 3D error), Fig 8 (freehand trajectories and errors), one set
    per CSM controller. Returns the files written."""
    directory.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for name in sorted({r.spec.controller for r in results} - {"kinematic"}):
        gain = 2.3
        static = _pick(results, name, "static", gain=gain)
        if static is not None:
            written.append(directory / f"fig6_static_{name}.png")
            _static(static, written[-1])
        speeds = sorted(
            {
                r.spec.speed
                for r in results
                if r.spec.protocol == "conveyor" and r.spec.speed is not None
            }
        )
        conveyor = [
            c
            for c in (
                _pick(results, name, "conveyor", speed=v, kalman=True, gain_key="3.1")
                for v in speeds
            )
            if c is not None
        ]
        if conveyor:
            written.append(directory / f"fig7_conveyor_{name}.png")
            _conveyor(conveyor, written[-1])
        freehand = [
            r
            for r in results
            if r.spec.controller == name
            and r.spec.protocol == "freehand"
            and r.spec.gain_key == "2.7"
        ]
        if freehand:
            written.append(directory / f"fig8_freehand_{name}.png")
            _freehand(freehand, written[-1])
    return written
