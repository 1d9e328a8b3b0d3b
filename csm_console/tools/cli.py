"""``csm-console`` command line.

One parser, and per subcommand one function that checks its options and calls into
``controller`` or ``app`` (each imports what it needs when it runs, so that
``csm-console --help`` stays fast). Its length is the sum of the subcommands' options;
none of them holds logic of its own.
"""

from __future__ import annotations

import os

# One BLAS / OpenCV thread per process: the bench spreads trials over processes, and
# the per-cycle compute time is specified on one core.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, Protocol  # noqa: E402

import numpy as np  # noqa: E402

from csm_console.controller.math.control_law import ControlLawConfig  # noqa: E402
from csm_console.controller.math.kinematics import DeltaGeometry  # noqa: E402
from csm_console.controller.study.demo import toy_servo  # noqa: E402

__all__ = ["emulate_dynamixel", "emulate_firmware", "main"]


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


def _simulated_world(args: argparse.Namespace) -> tuple[str, dict[str, Any] | None]:
    """The realism profile and the ``--rig`` file's world overrides (None without one).
    Raises ValueError for a bad or a hardware rig file."""
    if not args.rig:
        return args.profile, None
    from csm_console.app.rigfile import load_rig_file

    rigfile = load_rig_file(Path(args.rig))
    if rigfile.rig.kind == "hardware":
        raise ValueError(f"{args.rig} is a hardware rig: this command runs simulated ones")
    file_profile, _, overrides = rigfile.world_overrides()
    return file_profile or args.profile, overrides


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
        profile, overrides = _simulated_world(args)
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


def _bench(args: argparse.Namespace) -> int:
    import cv2

    from csm_console.controller.study.bench import (
        BenchOptions,
        report_json,
        run_bench,
        write_trials,
    )
    from csm_console.controller.study.bench_report import format_report, load_paper_results
    from csm_console.controller.study.experiments import CONTROLLERS

    cv2.setNumThreads(1)
    controllers = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown or not controllers:
        print(
            f"csm-console bench: unknown controller(s) {unknown}; choose from "
            f"{', '.join(CONTROLLERS)}",
            file=sys.stderr,
        )
        return 2
    try:
        profile, overrides = _simulated_world(args)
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


def _sweep(args: argparse.Namespace) -> int:
    from csm_console.tools.sweep import (
        DaskBackend,
        LocalBackend,
        estimate_seconds,
        pending_trials,
        run_sweep,
    )
    from csm_console.tools.sweep.spec import SweepSpecError, describe, load_sweep_spec

    try:
        spec, plan = load_sweep_spec(args.spec)
    except SweepSpecError as exc:
        print(f"csm-console sweep: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path("sweeps") / spec.name
    cache = Path(args.preplan_cache) if args.preplan_cache else out / "_preplans"
    todo = pending_trials(plan, out, force=args.force)
    preplans = {t.preplan for t in todo}
    uncached = [k for k in preplans if not (cache / f"{k}.json").exists()]
    workers = args.dask_local or args.workers or os.cpu_count() or 1
    print(
        f"sweep {spec.name}: {plan.n_cells} cells × {len(plan.robot_seeds)} robot seeds × "
        f"{len(plan.trial_seeds)} trial seeds = {plan.n_trials} trials; "
        f"{plan.n_trials - len(todo)} already in {out}, {len(todo)} to run; "
        f"pre-plans: {len(preplans) - len(uncached)} cached, {len(uncached)} to run"
    )
    for line in describe(plan):
        print(f"  {line}")
    seconds = estimate_seconds(plan, todo, len(uncached), 1 if args.scheduler else workers)
    where = "per worker of the cluster" if args.scheduler else f"on {workers} workers"
    print(f"estimate: {_duration(seconds)} {where}", flush=True)
    if args.dry_run:
        return 0
    if not todo:
        return 0
    try:
        if args.scheduler:
            backend: Any = DaskBackend(address=args.scheduler)
        elif args.dask_local:
            backend = DaskBackend(n_workers=args.dask_local)
        else:
            backend = LocalBackend(workers)
    except (OSError, ValueError, TimeoutError) as exc:
        print(f"csm-console sweep: cannot start the executor: {exc}", file=sys.stderr)
        return 2
    link = getattr(backend, "dashboard", None)
    if link and not args.quiet:
        print(f"Dask dashboard: {link}", flush=True)
    bar = None if args.quiet else _sweep_progress()
    try:
        summary = run_sweep(
            plan,
            out,
            backend,
            force=args.force,
            preplan_cache=cache,
            progress=bar,
            flush_s=args.flush_s,
        )
    finally:
        backend.close()
    print(
        f"sweep {spec.name}: ran {summary.ran} trials ({summary.failed} failed, "
        f"{summary.retried} tasks retried) in {_duration(summary.wall_s)} on {backend.name}; "
        f"skipped {summary.skipped} already done; pre-plans run {summary.preplans_run}, "
        f"cached {summary.preplans_cached}; dataset {out}"
    )
    return 1 if summary.failed else 0


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be ≥ 1; got {value}")
    return value


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"~{seconds:.0f} s"
    if seconds < 5400:
        return f"~{seconds / 60:.0f} min"
    return f"~{seconds / 3600:.1f} h"


def _sweep_progress() -> Callable[[Any], None]:
    from tqdm import tqdm

    state: dict[str, Any] = {}

    def update(p: Any) -> None:
        if "bar" not in state:
            state["bar"] = tqdm(
                total=p.total,
                unit="trial",
                desc="sweep",
                file=sys.stderr,
                mininterval=0.5 if sys.stderr.isatty() else 15.0,
            )
        bar = state["bar"]
        bar.set_postfix(failed=p.failed, refresh=False)
        bar.update(p.done - bar.n)
        if p.done >= p.total:
            bar.close()

    return update


def _sweep_report(args: argparse.Namespace) -> int:
    from csm_console.tools.sweep.report import write_report

    out = Path(args.out) if args.out else Path(args.dataset) / "_report"
    try:
        paths = write_report(Path(args.dataset), out)
    except ValueError as exc:
        print(f"csm-console sweep-report: {exc}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0


def _serve(args: argparse.Namespace) -> int:
    import logging

    import uvicorn
    from pydantic import ValidationError

    from csm_console.app.main import create_app
    from csm_console.app.server import server_config
    from csm_console.app.settings import load_settings

    overrides = {
        k: v
        for k, v in (
            ("host", args.host),
            ("port", args.port),
            ("data_dir", args.data_dir),
            ("rig_file", args.rig),
            ("viser_port", args.viser_port),
        )
        if v is not None
    }
    try:
        settings = load_settings(Path(args.config) if args.config else None, **overrides)
    except (FileNotFoundError, ValidationError) as exc:
        print(f"csm-console serve: {exc}", file=sys.stderr)
        return 2
    if settings.rig_file is not None:
        from csm_console.app.rigfile import load_rig_file
        from csm_console.app.rigs import require_console_engine, sim_world_config

        try:
            rigfile = load_rig_file(settings.rig_file)
            if rigfile.rig.kind != "hardware":
                require_console_engine(sim_world_config(rigfile, settings)[0])
        except ValueError as exc:
            print(f"csm-console serve: {exc}", file=sys.stderr)
            return 2
    if not settings.is_loopback and not (
        settings.operator_token and settings.operator_token.get_secret_value()
    ):
        print(
            f"csm-console serve: binding {settings.host} exposes the robot to the network; "
            "set operator_token (CSM_OPERATOR_TOKEN) first",
            file=sys.stderr,
        )
        return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    rig = settings.rig_file or "the simulated rig"
    print(f"csm-console: http://{settings.host}:{settings.port} on {rig}", flush=True)
    uvicorn.Server(server_config(create_app(settings), settings)).run()
    return 0


def _settings_reference(args: argparse.Namespace) -> int:
    from csm_console.tools.settings_reference import reference

    sys.stdout.write(reference())
    return 0


def _replay(args: argparse.Namespace) -> int:
    import uvicorn

    from csm_console.app.server import server_config
    from csm_console.app.settings import Settings
    from csm_console.tools.replay import create_replay_app

    path = Path(args.file)
    if not path.is_file():
        print(f"csm-console replay: no such file: {path}", file=sys.stderr)
        return 2
    settings = Settings(
        host=args.host,
        port=args.port,
        viser=not args.no_viser,
        viser_port=args.viser_port,
        autoload_preplan=False,
    )
    try:
        app = create_replay_app(path, settings)
    except ValueError as exc:
        print(f"csm-console replay: {exc}", file=sys.stderr)
        return 2
    print(f"csm-console replay: http://{settings.host}:{settings.port} playing {path}", flush=True)
    uvicorn.Server(server_config(app, settings)).run()
    return 0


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


class _Server(Protocol):
    """An emulator's server (:mod:`csm_console.controller.sim.servers`)."""

    @property
    def url(self) -> str: ...

    @property
    def device(self) -> Any: ...

    def drop_link(self, down_s: float) -> str: ...

    def close(self) -> None: ...


def _fault_option(
    parser: argparse.ArgumentParser, kinds: Any, examples: str, servo_ids: Sequence[int] = ()
) -> None:
    """``--fault KIND[:ARG]@TIME[+DURATION]`` (repeatable) and ``--link PATH`` of an
    emulator, its fault kinds listed in its ``--help``
    (:mod:`csm_console.controller.sim.device_faults`)."""
    from csm_console.controller.sim.device_faults import describe_faults, parse_fault

    def fault(text: str) -> Any:
        try:
            return parse_fault(text, kinds, servo_ids)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parser.add_argument(
        "--fault",
        action="append",
        default=[],
        type=fault,
        metavar="KIND[:ARG]@TIME[+DURATION]",
        help="inject a fault TIME after the start (repeatable; the kinds are listed below)",
    )
    parser.add_argument(
        "--link",
        metavar="PATH",
        help="with --pty: a symbolic link naming the pty, made again with it (drop-link), "
        "so that a host keeps one path to reopen",
    )
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = (
        describe_faults(kinds)
        + f"\n\nfor example: {examples}"
        + "\nrehearsing each fault: docs/hardware-dynamixel.md, docs/serial-protocol.md"
    )


def _serve_until_stopped(server: _Server, what: str, faults: Any = (), kinds: Any = None) -> int:
    """Print the URL of an emulator's server on stdout, apply its scheduled ``faults``
    (logged on stderr), serve until SIGTERM or Ctrl-C, then close it. Returns the exit
    status (0)."""
    import logging
    import signal
    import threading

    from csm_console.controller.sim.device_faults import FaultSchedule

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    print(server.url, flush=True)
    schedule = FaultSchedule(server, faults, kinds or {}).start()
    done = threading.Event()

    def _quit(signum: int, frame: object) -> None:
        done.set()

    previous = signal.signal(signal.SIGTERM, _quit)
    try:
        while not done.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        schedule.close()
        server.close()
    print(f"{what} stopped", file=sys.stderr)
    return 0


def emulate_firmware(argv: Sequence[str] | None = None) -> int:
    """``csm-console emulate-firmware (--pty [--link PATH] | --tcp PORT) [--seed N]
    [--fault F]…``: serve the default simulated robot until interrupted. Prints the URL
    to open on stdout."""
    from csm_console.controller.sim.device_faults import FIRMWARE_FAULTS
    from csm_console.controller.sim.firmware import (
        FirmwareConfig,
        FirmwareEmulator,
        default_emulator,
    )
    from csm_console.controller.sim.firmware_servers import (
        PtyServer,
        TcpServer,
        serve_pty,
        serve_tcp,
    )

    parser = argparse.ArgumentParser(
        prog="csm-console emulate-firmware",
        description="Emulate the robot's joint firmware on a pty or a TCP port.",
    )
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--pty", action="store_true", help="serve on a new pseudo-terminal")
    where.add_argument("--tcp", type=int, metavar="PORT", help="serve on 127.0.0.1:PORT")
    parser.add_argument("--host", default="127.0.0.1", help="TCP bind address")
    parser.add_argument("--seed", type=int, default=0, help="draws the simulated robot")
    parser.add_argument("--telemetry-hz", type=float, default=250.0)
    parser.add_argument("--watchdog-ms", type=float, default=100.0)
    _fault_option(parser, FIRMWARE_FAULTS, "--fault restart@6s+0.5s --fault drop-link@10s+2s")
    args = parser.parse_args(None if argv is None else list(argv))
    if args.link and not args.pty:
        parser.error("--link names a pty: use it with --pty")
    config = FirmwareConfig(
        telemetry_hz=args.telemetry_hz,
        watchdog_s=args.watchdog_ms / 1000.0,
        command_timeout_s=args.watchdog_ms / 1000.0,
    )

    def factory() -> FirmwareEmulator:
        return default_emulator(args.seed, config)

    server: PtyServer | TcpServer
    if args.pty:
        server = serve_pty(factory, args.link)
    else:
        server = serve_tcp(args.tcp, factory, args.host)
    return _serve_until_stopped(server, "firmware emulator", args.fault, FIRMWARE_FAULTS)


def _emulate_firmware(args: argparse.Namespace) -> int:
    return emulate_firmware(args.rest)


def emulate_dynamixel(argv: Sequence[str] | None = None) -> int:
    """``csm-console emulate-dynamixel (--pty [--link PATH] | --tcp PORT) [--baud B]
    [--seed N] [--fault F]…``: three emulated servos (IDs 1, 2, 3) on the default
    simulated robot, until interrupted. Prints the port to open on stdout."""
    from csm_console.controller.sim.device_faults import DYNAMIXEL_FAULTS
    from csm_console.controller.sim.dynamixel_bus import DEFAULT_JOINTS, BusConfig, default_bus
    from csm_console.controller.sim.dynamixel_servers import PtyBus, TcpBus, serve_pty, serve_tcp

    parser = argparse.ArgumentParser(
        prog="csm-console emulate-dynamixel",
        description="Emulate a Dynamixel Protocol 2.0 bus of three X-series servos.",
    )
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--pty", action="store_true", help="serve on a new pseudo-terminal")
    where.add_argument("--tcp", type=int, metavar="PORT", help="serve on 127.0.0.1:PORT")
    parser.add_argument("--host", default="127.0.0.1", help="TCP bind address")
    parser.add_argument("--baud", type=int, default=1_000_000, help="emulated line rate")
    parser.add_argument("--seed", type=int, default=0, help="draws the simulated robot")
    _fault_option(
        parser,
        DYNAMIXEL_FAULTS,
        "--fault overload:3@5s --fault silent@2s+1s --fault corrupt-status@4s",
        [j.id for j in DEFAULT_JOINTS],
    )
    args = parser.parse_args(None if argv is None else list(argv))
    if args.link and not args.pty:
        parser.error("--link names a pty: use it with --pty")
    bus = default_bus(args.seed, config=BusConfig(baudrate=args.baud))
    server: PtyBus | TcpBus
    if args.pty:
        server = serve_pty(bus, args.link)
    else:
        server = serve_tcp(bus, args.tcp, args.host)
    return _serve_until_stopped(server, "dynamixel bus emulator", args.fault, DYNAMIXEL_FAULTS)


def _emulate_dynamixel(args: argparse.Namespace) -> int:
    return emulate_dynamixel(args.rest)


def _bench_dynamixel(args: argparse.Namespace) -> int:
    from csm_console.tools.bench_dynamixel import main as bench

    return bench(args.rest)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="csm-console",
        description="The operator console and controller of a Delta robot that tracks targets "
        "from uncalibrated cameras (camera-space manipulation), on a simulated rig or on "
        "hardware; its bench, sweeps and tools. Start the console with `csm-console serve`; "
        "every setting: docs/settings.md.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="servo a toy rig to random targets and print the result")
    demo.add_argument("--targets", type=int, default=5, help="number of random targets")
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(func=_demo)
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
        default="paper,improved,kinematic",
        help="comma-separated: paper, improved, kinematic",
    )
    bench.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    bench.add_argument(
        "--ablation",
        action="store_true",
        help="also run improved with each of its switches reverted in turn (25 trials each)",
    )
    bench.add_argument("--json", metavar="PATH", help="write the report as JSON")
    bench.add_argument("--md", metavar="PATH", help="write the tables as Markdown")
    bench.add_argument(
        "--trials", metavar="PATH", help="write every trial's per-cycle records as Parquet"
    )
    bench.add_argument("--figures", metavar="DIR", help="write figures like the paper's 6-8")
    bench.set_defaults(func=_bench)
    sweep = sub.add_parser("sweep", help="run a parameter study from a spec file (docs/sweeps.md)")
    sweep.add_argument("spec", metavar="SWEEP.toml", help="the sweep spec")
    sweep.add_argument("--out", metavar="DIR", help="Parquet dataset (default sweeps/NAME)")
    where = sweep.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_positive_int, help="local processes (default: cores)")
    where.add_argument(
        "--dask-local", type=_positive_int, metavar="N", help="a Dask LocalCluster of N processes"
    )
    where.add_argument("--scheduler", metavar="tcp://HOST:8786", help="an existing Dask cluster")
    sweep.add_argument("--dry-run", action="store_true", help="print the counts and estimate")
    sweep.add_argument("--force", action="store_true", help="re-run trials already done")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.add_argument(
        "--preplan-cache", metavar="DIR", help="cached pre-plans (default DATASET/_preplans)"
    )
    sweep.add_argument(
        "--flush-s",
        type=float,
        default=5.0,
        help="write finished rows at most this often, s (default 5; 0 = every task)",
    )
    sweep.set_defaults(func=_sweep)
    report = sub.add_parser("sweep-report", help="tables and figures of a sweep dataset")
    report.add_argument("dataset", metavar="DATASET", help="the sweep's Parquet directory")
    report.add_argument("--out", metavar="DIR", help="where to write (default DATASET/_report)")
    report.set_defaults(func=_sweep_report)
    serve = sub.add_parser(
        "serve",
        help="run the operator console (simulated rig by default)",
        description="Run the operator console. Every setting, its CSM_ environment variable "
        "and its default: docs/settings.md (csm-console settings-reference prints it).",
    )
    serve.add_argument(
        "--config", metavar="FILE.toml", help="settings file (every setting: docs/settings.md)"
    )
    serve.add_argument("--host", help="bind address (default 127.0.0.1)")
    serve.add_argument("--port", type=int, help="port (default 8000)")
    serve.add_argument("--data-dir", help="trial database and saved pre-plans (default ./data)")
    serve.add_argument(
        "--rig", metavar="RIG.toml", help="rig file (default: the simulated rig; README)"
    )
    serve.add_argument(
        "--viser-port", type=int, help="the 3D view's port (default 8080; moves if taken)"
    )
    serve.set_defaults(func=_serve)
    ref = sub.add_parser(
        "settings-reference", help="print the settings reference (docs/settings.md) as Markdown"
    )
    ref.set_defaults(func=_settings_reference)
    replay = sub.add_parser(
        "replay", help="serve the console read-only from an MCAP recording (no rig is opened)"
    )
    replay.add_argument("file", metavar="FILE.mcap", help="a trial's or free tracking's recording")
    replay.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    replay.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    replay.add_argument("--viser-port", type=int, default=8080, help="the 3D view's port")
    replay.add_argument("--no-viser", action="store_true", help="no 3D view")
    replay.set_defaults(func=_replay)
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
    faults = sub.add_parser(
        "bench-faults",
        help="the operator's heartbeats and the robot's tracking under hostile clients",
    )
    faults.add_argument("--seconds", type=float, default=10.0, help="length of each case")
    faults.add_argument("--json", metavar="PATH", help="write the figures as JSON")
    faults.add_argument("--md", metavar="PATH", help="write the table as Markdown")
    faults.set_defaults(func=_bench_faults)
    emu = sub.add_parser(
        "emulate-firmware",
        help="emulate the robot's firmware on a pty or TCP port (--pty | --tcp PORT)",
        add_help=False,
    )
    emu.set_defaults(func=_emulate_firmware)
    dxl = sub.add_parser(
        "emulate-dynamixel",
        help="emulate three Dynamixel X servos (Protocol 2.0) on a pty or TCP port",
        add_help=False,
    )
    dxl.set_defaults(func=_emulate_dynamixel)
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
    dxl_bench = sub.add_parser(
        "bench-dynamixel", help="measure the Dynamixel bus time per cycle", add_help=False
    )
    dxl_bench.set_defaults(func=_bench_dynamixel)
    argv = list(sys.argv[1:] if argv is None else argv)
    args, rest = parser.parse_known_args(argv)
    args.argv = argv  # for the bench report's provenance
    if args.command in ("emulate-firmware", "emulate-dynamixel", "bench-dynamixel"):
        args.rest = rest
    elif rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    result: int = args.func(args)
    return result


if __name__ == "__main__":
    sys.exit(main())
