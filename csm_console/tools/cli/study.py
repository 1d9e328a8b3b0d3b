"""The studies' small commands: ``demo`` (the toy servo of eq. 26), ``reach`` (the
lowest score any controller can reach on a rig's conveyor cells) and ``draw-rigs``
(simulated rig files drawn within the robustness ranges)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

import numpy as np

from csm_console.controller.math.control_law import ControlLawConfig
from csm_console.controller.math.kinematics import DeltaGeometry
from csm_console.controller.study.demo import toy_servo
from csm_console.tools.cli.common import SubParsers, simulated_world

__all__ = ["add_demo", "add_draw_rigs", "add_reach"]


def add_demo(sub: SubParsers) -> None:
    """``demo``: servo a toy rig to random targets."""
    demo = sub.add_parser("demo", help="servo a toy rig to random targets and print the result")
    demo.add_argument("--targets", type=int, default=5, help="number of random targets")
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(func=_demo)


def add_reach(sub: SubParsers) -> None:
    """``reach``: the lower bound on a rig's conveyor cells."""
    reach = sub.add_parser(
        "reach", help="the lowest score any controller can reach on a rig's conveyor cells"
    )
    reach.add_argument("--rig", metavar="FILE.toml", help="a simulated rig file")
    reach.add_argument("--profile", choices=("paper", "fast"), default="paper")
    reach.add_argument("--speeds", default="70,95,120", help="belt speeds, mm/s")
    reach.add_argument(
        "--open-loop",
        action="store_true",
        help="also find the best per-cycle joint commands knowing the belt in advance "
        "(an achievable score: the optimum lies between the two; ~1 min a speed)",
    )
    reach.add_argument(
        "--robot",
        type=int,
        metavar="SEED",
        help="a robot drawn with the rig's errors, as a bench or sweep draws robot seed "
        "SEED (default: the nominal robot)",
    )
    reach.add_argument(
        "--noise-seed",
        type=int,
        metavar="SEED",
        help="the belt's ripple phase of the conveyor trials whose scene this seeds (a "
        "sweep row's noise_seed; default: phase 0)",
    )
    reach.set_defaults(func=_reach)


def add_draw_rigs(sub: SubParsers) -> None:
    """``draw-rigs``: rig files drawn within the robustness ranges."""
    draw = sub.add_parser(
        "draw-rigs",
        help="write simulated rig files drawn at random within the robustness ranges",
    )
    draw.add_argument("--seed", type=int, required=True, help="numpy seed of the draw")
    draw.add_argument("--count", type=int, default=8, help="how many rigs (default 8)")
    draw.add_argument("--out", required=True, help="directory for the rig files")
    draw.add_argument("--prefix", default="drawn", help="file names PREFIX-1.toml, …")
    draw.add_argument("--profile", choices=("paper", "fast"), default="paper")
    draw.add_argument(
        "--read-noise", help="LOW,HIGH grey levels: a narrower read-noise range (within 1–5)"
    )
    draw.add_argument(
        "--focal-px", help="LOW,HIGH px: a narrower focal-length range (within 1200–1800)"
    )
    draw.set_defaults(func=_draw_rigs)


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


def _draw_rigs(args: argparse.Namespace) -> int:
    """Write ``--count`` rig files drawn at random within the robustness ranges
    (csm_console.controller.sim.variants) to ``--out``; nothing is written if any file exists."""
    from csm_console.app.rigfile import load_rig_file
    from csm_console.controller.sim.variants import ROBUSTNESS_RANGES, draw_variants, variant_toml
    from csm_console.controller.study.experiments import profile_config

    out = Path(args.out)
    paths = [out / f"{args.prefix}-{i}.toml" for i in range(1, args.count + 1)]
    problem = None
    ranges = ROBUSTNESS_RANGES
    for flag, field_name in (("read_noise", "read_noise"), ("focal_px", "focal_px")):
        text = getattr(args, flag)
        if text is None or problem:
            continue
        full = getattr(ROBUSTNESS_RANGES, field_name)
        try:
            lo, hi = (float(v) for v in text.split(","))
        except ValueError:
            problem = f"--{flag.replace('_', '-')} must be LOW,HIGH; got {text!r}"
            continue
        if not full[0] <= lo < hi <= full[1]:
            problem = (
                f"--{flag.replace('_', '-')} must lie within the robustness range "
                f"{full[0]:g}–{full[1]:g}; got {text!r}"
            )
            continue
        changes: dict[str, Any] = {field_name: (lo, hi)}
        ranges = dataclasses.replace(ranges, **changes)
    if problem is None and args.count < 1:
        problem = f"--count must be at least 1; got {args.count}"
    elif problem is None and out.exists() and not out.is_dir():
        problem = f"{out} is not a directory"
    elif problem is None and (existing := [str(p) for p in paths if p.exists()]):
        problem = f"would overwrite {', '.join(existing)}: choose another --out or --prefix"
    if problem:
        print(f"csm-console draw-rigs: {problem}", file=sys.stderr)
        return 2
    base = profile_config(args.profile)
    out.mkdir(parents=True, exist_ok=True)
    drawn = draw_variants(args.seed, args.count, base, ranges)
    narrowed = "".join(
        f" --{flag.replace('_', '-')} {getattr(args, flag)}"
        for flag in ("read_noise", "focal_px")
        if getattr(args, flag) is not None
    )
    for i, (path, sim) in enumerate(zip(paths, drawn, strict=True), start=1):
        path.write_text(
            variant_toml(
                sim,
                f"Drawn at random within the robustness ranges (csm-console draw-rigs "
                f"--seed {args.seed}{narrowed}, draw {i} of {args.count}, "
                f"profile {args.profile}).",
            )
        )
        load_rig_file(path)  # the file must load as any rig file does
        d = sim["dynamics"]
        print(
            f"{path}: τ {1e3 * d['tau_s']:.0f} ms, {d['max_speed']:g} rad/s, "
            f"{d['max_accel']:g} rad/s², latency {1e3 * sim['camera_latency_s']:.0f} ms, "
            f"errors ×{sim['errors']['length_mm'] / base.errors.length_mm:.2f}, "
            f"noise {sim['render']['read_noise']:g}, k1 {sim['k1']:g}, "
            f"f {sim['focal_px']:g} px, cameras {sim['camera_offsets']}"
        )
    return 0


def _reach(args: argparse.Namespace) -> int:
    """Print the lower bound on each conveyor cell's score and, with ``--open-loop``, the
    best open-loop trajectory's (csm_console.controller.study.reach), for the nominal robot or, with
    ``--robot``, a robot drawn as a bench or a sweep draws it, and a belt with the
    ripple phase of the trial whose scene is seeded by ``--noise-seed`` (a sweep row's
    ``noise_seed``): then the bound is the one that row records (``reach_bound_mm``)."""
    from csm_console.controller.sim.rig import SimRig
    from csm_console.controller.sim.scenes import ConveyorScene, Scene
    from csm_console.controller.study.experiments import (
        open_loop_best_mm,
        profile_config,
        reach_bound_mm,
        with_overrides,
    )
    from csm_console.controller.study.trials import TrialSpec, scene_for

    try:
        profile, overrides = simulated_world(args)
        speeds = [float(v) for v in args.speeds.split(",") if v.strip()]
        if not speeds or not all(v > 0 for v in speeds):
            raise ValueError(f"--speeds must be positive mm/s; got {args.speeds!r}")
        for name in ("robot", "noise_seed"):
            value = getattr(args, name)
            if value is not None and value < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be ≥ 0; got {value}")
    except ValueError as exc:
        print(f"csm-console reach: {exc}", file=sys.stderr)
        return 2
    config = profile_config(profile)
    if overrides:
        config = with_overrides(config, overrides)
    limits = config.drive_limits
    geometry, robot_text = config.nominal, "the nominal robot"
    if args.robot is not None:
        geometry = SimRig.draw_robot(config, args.robot).geometry
        robot_text = f"robot seed {args.robot} as drawn"
    belt_text = (
        "a belt without its ripple phase"
        if args.noise_seed is None
        else f"the belt of noise seed {args.noise_seed}"
    )
    print(
        f"rig: {args.rig or profile}; drives {limits.max_joint_speed:g} rad/s, "
        f"{limits.max_joint_accel:g} rad/s², servo τ {1e3 * config.dynamics.tau_s:.0f} ms; "
        f"dead time {1e3 * config.dead_time_s:.0f} ms; from home; {robot_text}, {belt_text}"
    )
    header = "conveyor speed  lower bound on the RMS over the scored half (any controller)"
    if args.open_loop:
        header += "  |  best open-loop commands, the belt known in advance"
    print(header)
    for speed in speeds:
        scene: Scene = ConveyorScene(speed=speed)
        if args.noise_seed is not None:
            spec = TrialSpec("paper", "conveyor", args.noise_seed, 3.1, "3.1", speed=speed)
            scene = scene_for(spec)[0]
        n = int(scene.duration_s / config.period_s) + 1
        cycles = config.period_s * np.arange(n)
        # the scored half, its truth taken mid-exposure (as a trial's)
        times = cycles[n // 2 :] + 0.5 * config.exposure_s
        bound = reach_bound_mm(config, geometry, times, scene.target_at(times))
        line = f"{speed:7.0f} mm/s  {bound:6.2f} mm"
        if args.open_loop:
            best = open_loop_best_mm(
                config, geometry, cycles, scene.target_at(cycles), scored_from=n // 2
            )
            line += f"  |  {best:6.2f} mm"
        print(line)
    return 0
