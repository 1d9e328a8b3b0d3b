"""The benchmarks' commands: ``bench`` (the paper's experiments on the simulated rig),
``bench-console`` (the console with read-only viewers, or recording on and off),
``bench-faults`` (hostile clients) and ``bench-dynamixel`` (the bus time per cycle)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from csm_console.tools.cli.common import SubParsers, simulated_world

__all__ = [
    "add_bench",
    "add_bench_console",
    "add_bench_dynamixel",
    "add_bench_faults",
    "add_bench_page",
]


def add_bench(sub: SubParsers) -> None:
    """``bench``: the paper's experiments on the simulated rig."""
    from csm_console.controller.control.catalog import CONTROLLERS

    bench = sub.add_parser("bench", help="run the paper's experiments on the simulated rig")
    bench.add_argument("--quick", action="store_true", help="a reduced set of trials (CI)")
    bench.add_argument("--seed", type=int, default=0, help="draws the robot and every trial")
    bench.add_argument(
        "--profile",
        choices=("paper", "fast"),
        default="paper",
        help="realism profile: paper (48 ms) or fast (75 fps cameras)",
    )
    bench.add_argument(
        "--rig", metavar="FILE.toml", help="the simulated world of a rig file (docs/rig-files.md)"
    )
    bench.add_argument(
        "--controllers",
        default=",".join(CONTROLLERS.names()),
        help=f"comma-separated: {', '.join(CONTROLLERS.names())}",
    )
    bench.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    bench.add_argument(
        "--ablation",
        action="store_true",
        help="also run improved with each of its switches reverted in turn (25 trials each)",
    )
    bench.add_argument(
        "--corrupt",
        metavar="NAME:SEVERITY",
        help="corrupt every rendered frame as a real camera does (the vision benchmark's "
        "corruptions, docs/vision.md; e.g. motion_blur:2; needs albumentations)",
    )
    bench.add_argument(
        "--detector",
        choices=("fixed", "adaptive"),
        default="fixed",
        help="the marker detector: fixed thresholds (default) or adaptive "
        "(DetectorConfig.adaptive, docs/vision.md)",
    )
    bench.add_argument("--json", metavar="PATH", help="write the report as JSON")
    bench.add_argument("--md", metavar="PATH", help="write the tables as Markdown")
    bench.add_argument(
        "--trials", metavar="PATH", help="write every trial's per-cycle records as Parquet"
    )
    bench.add_argument("--figures", metavar="DIR", help="write figures like the paper's 6-8")
    bench.set_defaults(func=_bench)


def add_bench_console(sub: SubParsers) -> None:
    """``bench-console``: the console with N read-only viewers."""
    fan = sub.add_parser(
        "bench-console", help="measure the console with N read-only viewers connected"
    )
    fan.add_argument("--clients", type=int, default=10, help="read-only clients (default 10)")
    fan.add_argument("--seconds", type=float, default=20.0, help="length of each phase")
    fan.add_argument(
        "--record",
        action="store_true",
        help="instead: the loop with MCAP recording on vs off (no clients)",
    )
    fan.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    fan.set_defaults(func=_bench_console)


def add_bench_page(sub: SubParsers) -> None:
    """``bench-page``: the camera frames the console's page draws, in headless Chromium."""
    page = sub.add_parser(
        "bench-page",
        help="measure the camera frames the console's page draws a second (headless Chromium)",
    )
    page.add_argument("--seconds", type=float, default=20.0, help="length of the measurement")
    page.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    page.set_defaults(func=_bench_page)


def add_bench_faults(sub: SubParsers) -> None:
    """``bench-faults``: heartbeats and tracking under hostile clients."""
    faults = sub.add_parser(
        "bench-faults",
        help="the operator's heartbeats and the robot's tracking under hostile clients",
    )
    faults.add_argument("--seconds", type=float, default=10.0, help="length of each case")
    faults.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    faults.add_argument("--md", metavar="PATH", help="write the table as Markdown")
    faults.set_defaults(func=_bench_faults)


def add_bench_dynamixel(sub: SubParsers) -> None:
    """``bench-dynamixel``: its own options, parsed by the tool."""
    dxl_bench = sub.add_parser(
        "bench-dynamixel", help="measure the Dynamixel bus time per cycle", add_help=False
    )
    dxl_bench.set_defaults(func=_bench_dynamixel)


def _bench(args: argparse.Namespace) -> int:
    import cv2

    from csm_console.controller.control.catalog import CONTROLLERS
    from csm_console.controller.study.bench import (
        BenchOptions,
        report_json,
        run_bench,
        write_trials,
    )
    from csm_console.controller.study.bench_report import format_report, load_paper_results

    cv2.setNumThreads(1)
    controllers = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown or not controllers:
        print(
            f"csm-console bench: unknown controller(s) {unknown}; choose from "
            f"{', '.join(CONTROLLERS.names())}",
            file=sys.stderr,
        )
        return 2
    try:
        profile, overrides = simulated_world(args)
        if args.corrupt:
            overrides = {**(overrides or {}), "corruption": _corruption(args.corrupt)}
    except ValueError as exc:
        print(f"csm-console bench: {exc}", file=sys.stderr)
        return 2
    options = BenchOptions(
        controllers=controllers,
        profile=profile,
        seed=args.seed,
        quick=args.quick,
        rig_overrides=overrides,
        workers=args.workers,
        ablation=args.ablation,
        command=("csm-console", *args.argv),
        adaptive_detector=args.detector == "adaptive",
    )
    bar = _progress_bar()
    try:
        report, results = run_bench(options, progress=bar)
    except ValueError as exc:
        print(f"csm-console bench: {exc}", file=sys.stderr)
        return 2
    text = format_report(report, load_paper_results())
    print(text)
    if args.json:
        Path(args.json).write_text(report_json(report) + "\n")
    if args.trials:
        write_trials(results, Path(args.trials), report)
    if args.md:
        Path(args.md).write_text(text + "\n")
    if args.figures:
        from csm_console.controller.study.figures import write_figures

        for path in write_figures(results, Path(args.figures), report.get("ablation")):
            print(f"figure: {path}")
    return 0


def _corruption(text: str) -> list[Any]:
    """``NAME:SEVERITY`` as the rig override ``[name, severity]`` (checked by
    ``RigConfig``)."""
    name, sep, severity = text.partition(":")
    if not sep or not severity.strip().isdigit():
        raise ValueError(f"--corrupt takes NAME:SEVERITY (e.g. motion_blur:2); got {text!r}")
    return [name.strip(), int(severity)]


def _progress_bar() -> Callable[[int, int], None]:
    from tqdm import tqdm

    state: dict[str, Any] = {}

    def update(done: int, total: int) -> None:
        if "bar" not in state:
            state["bar"] = tqdm(
                total=total,
                unit="trial",
                file=sys.stderr,
                mininterval=0.5 if sys.stderr.isatty() else 15.0,
            )
        state["bar"].update(done - state["bar"].n)
        if done == total:
            state["bar"].close()

    return update


def _bench_console(args: argparse.Namespace) -> int:
    from csm_console.tools.bench_console import format_record_report, format_report, run, run_record

    if args.record:
        recorded = run_record(seconds=args.seconds)
        print(format_record_report(recorded))
        if args.json:
            out = {**vars(recorded), "p99_ratio": recorded.p99_ratio}
            Path(args.json).write_text(json.dumps(out, indent=2))
        return 0
    result = run(n_clients=args.clients, seconds=args.seconds)
    print(format_report(result))
    if args.json:
        Path(args.json).write_text(json.dumps(vars(result), indent=2))
    return 0


def _bench_page(args: argparse.Namespace) -> int:
    from csm_console.tools.bench_page import format_report, run

    if not args.seconds > 0:
        print(f"csm-console bench-page: --seconds must be > 0, got {args.seconds}", file=sys.stderr)
        return 2
    try:
        result = run(seconds=args.seconds)
    except RuntimeError as exc:
        print(f"csm-console bench-page: {exc}", file=sys.stderr)
        return 2
    print(format_report(result))
    if args.json:
        Path(args.json).write_text(json.dumps({**vars(result), "met": result.met}, indent=2))
    return 0 if result.met else 1


def _bench_faults(args: argparse.Namespace) -> int:
    from csm_console.tools.bench_faults import format_report, run, to_json

    results = run(seconds=args.seconds)
    table = format_report(results)
    print(table)
    if args.json:
        Path(args.json).write_text(to_json(results))
    if args.md:
        Path(args.md).write_text(table + "\n")
    return 0 if all(r.met for r in results) else 1


def _bench_dynamixel(args: argparse.Namespace) -> int:
    from csm_console.tools.bench_dynamixel import main as bench

    return bench(args.rest)
