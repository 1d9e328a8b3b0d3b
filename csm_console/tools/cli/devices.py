"""The device emulators' commands: ``emulate-firmware`` (the robot's joint firmware)
and ``emulate-dynamixel`` (a Dynamixel Protocol 2.0 bus), each on a pty or a TCP port
with its scheduled faults. Each parses its own options, so it also runs on its own
(:func:`emulate_firmware`, :func:`emulate_dynamixel`)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any, Protocol

from csm_console.tools.cli.common import SubParsers

__all__ = ["add_emulate_dynamixel", "add_emulate_firmware", "emulate_dynamixel", "emulate_firmware"]


def add_emulate_firmware(sub: SubParsers) -> None:
    """``emulate-firmware``: its own options, parsed by :func:`emulate_firmware`."""
    emu = sub.add_parser(
        "emulate-firmware",
        help="emulate the robot's firmware on a pty or TCP port (--pty | --tcp PORT)",
        add_help=False,
    )
    emu.set_defaults(func=_emulate_firmware)


def add_emulate_dynamixel(sub: SubParsers) -> None:
    """``emulate-dynamixel``: its own options, parsed by :func:`emulate_dynamixel`."""
    dxl = sub.add_parser(
        "emulate-dynamixel",
        help="emulate three Dynamixel X servos (Protocol 2.0) on a pty or TCP port",
        add_help=False,
    )
    dxl.set_defaults(func=_emulate_dynamixel)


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
