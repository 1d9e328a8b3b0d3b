"""``csm-console`` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from controller.control_law import ControlLawConfig
from controller.demo import toy_servo
from controller.kinematics import DeltaGeometry

__all__ = ["main"]


def _demo(args: argparse.Namespace) -> int:
    geom = DeltaGeometry()
    rng = np.random.default_rng(args.seed)
    lo, hi = geom.workspace_bounds()
    start = np.asarray(geom.workspace_center)
    print(
        "Closed-loop toy of eq (26): nominal = true kinematics, noise-free projection "
        "through the simulated rig's distorted cameras, no latency, k = 2.3, 48 ms period."
    )
    print(f"{'target (mm)':>28}  {'exact J_csm':>12}  {'paper J_csm':>12}  {'final mm':>8}")
    for _ in range(args.targets):
        target = rng.uniform(lo + 10.0, hi - 10.0)
        runs = {
            mode: toy_servo(start, target, ControlLawConfig(k=2.3, jacobian_mode=mode))
            for mode in ("exact", "paper")
        }
        cells = [
            f"{r.cycles} cycles" if r.cycles is not None else "no conv." for r in runs.values()
        ]
        print(
            f"{np.array2string(target, precision=1):>28}  {cells[0]:>12}  {cells[1]:>12}  "
            f"{runs['exact'].error_mm[-1]:8.3f}"
        )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="csm-console", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="servo a toy rig to random targets and print the result")
    demo.add_argument("--targets", type=int, default=5, help="number of random targets")
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(func=_demo)
    args = parser.parse_args(argv)
    result: int = args.func(args)
    return result


if __name__ == "__main__":
    sys.exit(main())
