"""The console's commands: ``serve`` (the operator console), ``replay`` (the console
read-only from an MCAP recording) and ``settings-reference`` (docs/settings.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from csm_console.tools.cli.common import SubParsers

__all__ = ["add_replay", "add_serve", "add_settings_reference"]


def add_serve(sub: SubParsers) -> None:
    """``serve``: the operator console."""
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


def add_settings_reference(sub: SubParsers) -> None:
    """``settings-reference``: print docs/settings.md."""
    ref = sub.add_parser(
        "settings-reference", help="print the settings reference (docs/settings.md) as Markdown"
    )
    ref.set_defaults(func=_settings_reference)


def add_replay(sub: SubParsers) -> None:
    """``replay``: the console read-only from a recording."""
    replay = sub.add_parser(
        "replay", help="serve the console read-only from an MCAP recording (no rig is opened)"
    )
    replay.add_argument("file", metavar="FILE.mcap", help="a trial's or free tracking's recording")
    replay.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    replay.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    replay.add_argument(
        "--viser-port",
        type=int,
        help="the 3D view's port (default: the viser_port setting, CSM_VISER_PORT; 8080)",
    )
    replay.add_argument("--no-viser", action="store_true", help="no 3D view")
    replay.add_argument(
        "--exit-unwatched",
        type=float,
        metavar="S",
        help="end once no page has watched for S seconds (the console's Replay button)",
    )
    replay.set_defaults(func=_replay)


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
    return _run_until_stopped(uvicorn.Server(server_config(create_app(settings), settings)))


def _run_until_stopped(server: Any) -> int:
    """Run a uvicorn ``server`` until it is stopped; the exit status: 130 after Ctrl-C
    (SIGINT), 0 otherwise.

    uvicorn shuts down gracefully on Ctrl-C, then raises the signal again, which asyncio
    turns into a ``KeyboardInterrupt`` traceback: the shutdown went well, so it is not
    printed. What the console built is left to the OS: the interpreter's final garbage
    collection of it took 1.5–4 s on a loaded machine, after the service had already
    stopped.
    """
    import gc

    try:
        server.run()
        code = 0
    except KeyboardInterrupt:
        code = 130
    sys.stdout.flush()
    gc.freeze()  # the interpreter's last collection skips what is frozen
    return code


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
    if args.exit_unwatched is not None and not args.exit_unwatched > 0:
        print(
            f"csm-console replay: --exit-unwatched must be > 0, got {args.exit_unwatched}",
            file=sys.stderr,
        )
        return 2
    viser_port = {} if args.viser_port is None else {"viser_port": args.viser_port}
    settings = Settings(
        host=args.host,
        port=args.port,
        viser=not args.no_viser,
        autoload_preplan=False,
        **viser_port,  # else the setting's (CSM_VISER_PORT)
    )
    try:
        app = create_replay_app(path, settings, exit_unwatched_s=args.exit_unwatched)
    except ValueError as exc:
        print(f"csm-console replay: {exc}", file=sys.stderr)
        return 2
    print(f"csm-console replay: http://{settings.host}:{settings.port} playing {path}", flush=True)
    return _run_until_stopped(uvicorn.Server(server_config(app, settings)))
