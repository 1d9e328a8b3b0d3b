"""The vision commands: ``vision-bench`` (the marker detector and a baseline on rendered
frames under real cameras' corruptions; docs/vision.md) and ``markers`` (the printable
marker sheet)."""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
from pathlib import Path

from csm_console.tools.cli.common import SubParsers

__all__ = ["add_markers", "add_vision_bench"]

QUICK_FRAMES = 48


def add_vision_bench(sub: SubParsers) -> None:
    """``vision-bench``: the detector under corruptions (needs the vision-bench extra)."""
    bench = sub.add_parser(
        "vision-bench",
        help="benchmark the marker detector on corrupted frames (pip install "
        "'csm-console[vision-bench]'); writes docs/vision.md and its figure",
    )
    bench.add_argument("--seed", type=int, default=0, help="draws the frames and corruptions")
    bench.add_argument(
        "--quick",
        action="store_true",
        help=f"{QUICK_FRAMES} frames a cell instead of --frames (every cell still present)",
    )
    bench.add_argument("--frames", type=int, default=1000, help="frames per cell (default 1000)")
    bench.add_argument(
        "--corruptions", help="comma-separated corruptions to run (default: all)", default=""
    )
    bench.add_argument(
        "--workers", type=int, default=None, help="processes (default: cores, at most 8)"
    )
    bench.add_argument("--json", metavar="PATH", help="write the rows as JSON")
    bench.add_argument(
        "--md", metavar="PATH", default="docs/vision.md", help="the report (default docs/vision.md)"
    )
    bench.add_argument(
        "--figure",
        metavar="PATH",
        default="docs/figures/vision-bench-tiles.png",
        help="the example tiles (default docs/figures/vision-bench-tiles.png; '' for none)",
    )
    bench.set_defaults(func=_vision_bench)


def add_markers(sub: SubParsers) -> None:
    """``markers``: the disc and the ring at true scale, with a scale bar."""
    markers = sub.add_parser(
        "markers",
        help="write the printable markers (disc and ring at true scale, a scale bar): "
        "PDF, SVG or PNG by the file's suffix",
    )
    markers.add_argument(
        "--rig", metavar="RIG.toml", help="take the sizes from the rig file's [markers]"
    )
    markers.add_argument("--out", metavar="PATH", default="markers.pdf", help="default markers.pdf")
    markers.set_defaults(func=_markers)


def _markers(args: argparse.Namespace) -> int:
    from csm_console.tools.marker_sheet import MarkerSizes, write_marker_sheet

    title = "csm-console markers"
    sizes = MarkerSizes()
    try:
        if args.rig:
            from csm_console.app.rigfile import load_rig_file

            m = load_rig_file(Path(args.rig)).markers
            sizes = MarkerSizes(
                m.disc_diameter_mm, m.ring_outer_diameter_mm, m.ring_inner_diameter_mm
            )
            title = f"csm-console markers: {Path(args.rig).name}"
        write_marker_sheet(Path(args.out), sizes, title)
    except ValueError as exc:
        print(f"markers: {exc}", file=sys.stderr)
        return 2
    print(
        f"{args.out}: disc Ø {sizes.disc_diameter_mm:g} mm, ring Ø "
        f"{sizes.ring_outer_diameter_mm:g}/{sizes.ring_inner_diameter_mm:g} mm "
        "(print at 100 %; check the 100 mm scale bar)"
    )
    return 0


def _vision_bench(args: argparse.Namespace) -> int:
    from csm_console.controller.study.vision_bench import VisionBenchSpec, run_vision_bench
    from csm_console.controller.study.vision_report import format_markdown, summary, write_tiles

    names = tuple(n for n in args.corruptions.split(",") if n)
    try:
        spec = VisionBenchSpec(
            frames=QUICK_FRAMES if args.quick else args.frames, seed=args.seed, corruptions=names
        )
    except ValueError as exc:
        print(f"vision-bench: {exc}", file=sys.stderr)
        return 2
    workers = args.workers or min(os.cpu_count() or 1, 8)
    report = run_vision_bench(
        spec, workers, progress=lambda cell: print(f"  {cell}", file=sys.stderr, flush=True)
    )
    command = "csm-console " + shlex.join(a for a in args.argv if a)
    figure = None
    if args.figure:
        fig_path = Path(args.figure)
        fig_path.parent.mkdir(parents=True, exist_ok=True)
        write_tiles(report, fig_path)
        if args.md:
            figure = os.path.relpath(fig_path, Path(args.md).parent)
    if args.md:
        Path(args.md).parent.mkdir(parents=True, exist_ok=True)
        Path(args.md).write_text(format_markdown(report, command, figure))
    if args.json:
        Path(args.json).write_text(json.dumps(report["rows"], indent=1) + "\n")
    for name, s in summary(report).items():
        w = s["worst"]
        found = "—" if w["found_rate"] is None else f"{100 * w['found_rate']:.1f} %"
        false = "—" if w["false_rate"] is None else f"{100 * w['false_rate']:.1f} %"
        rms = "—" if w["rms_px"] is None else f"{w['rms_px']:.3f} px"
        print(
            f"{name}: {s['all']}/{s['cells']} cells meet every target "
            f"(found {s['found']}, RMS {s['rms']}, false {s['false']}); worst: "
            f"{w['corruption']} s{w['severity']} {w['marker']} (found {found}, "
            f"false {false}, RMS {rms})"
        )
    print(f"{len(report['rows'])} rows in {report['seconds']:.1f} s on {workers} workers")
    return 0
