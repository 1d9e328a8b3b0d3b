"""The ``csm-console`` parser: the top-level options and, in the order of ``--help``,
each command group's subcommands; ``main`` dispatches to the chosen one."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from csm_console.tools.cli.bench import (
    add_bench,
    add_bench_console,
    add_bench_dynamixel,
    add_bench_faults,
    add_bench_page,
)
from csm_console.tools.cli.devices import add_emulate_dynamixel, add_emulate_firmware
from csm_console.tools.cli.serving import add_replay, add_serve, add_settings_reference
from csm_console.tools.cli.study import add_demo, add_draw_rigs, add_reach
from csm_console.tools.cli.sweep import add_sweep, add_sweep_report
from csm_console.tools.cli.vision import add_markers, add_vision_bench

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="csm-console",
        description="The operator console and controller of a Delta robot that tracks targets "
        "from uncalibrated cameras (camera-space manipulation), on a simulated rig or on "
        "hardware; its bench, sweeps and tools. Start the console with `csm-console serve`; "
        "every setting: docs/settings.md.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    add_demo(sub)
    add_bench(sub)
    add_sweep(sub)
    add_sweep_report(sub)
    add_serve(sub)
    add_settings_reference(sub)
    add_replay(sub)
    add_bench_console(sub)
    add_bench_faults(sub)
    add_bench_page(sub)
    add_emulate_firmware(sub)
    add_emulate_dynamixel(sub)
    add_reach(sub)
    add_draw_rigs(sub)
    add_bench_dynamixel(sub)
    add_vision_bench(sub)
    add_markers(sub)
    argv = list(sys.argv[1:] if argv is None else argv)
    args, rest = parser.parse_known_args(argv)
    args.argv = argv  # for the bench report's provenance
    if args.command in ("emulate-firmware", "emulate-dynamixel", "bench-dynamixel"):
        args.rest = rest
    elif rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    result: int = args.func(args)
    return result
