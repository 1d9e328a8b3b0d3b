"""The firmware emulator served on a pseudo-terminal (:func:`serve_pty`) or behind a TCP
port (:func:`serve_tcp`), for the console's real pyserial path without hardware
(``csm-console emulate-firmware``); the serving itself is
:mod:`csm_console.controller.sim.servers`."""

from __future__ import annotations

from collections.abc import Callable

from csm_console.controller.sim import servers
from csm_console.controller.sim.firmware import FirmwareEmulator, default_emulator

__all__ = ["PtyServer", "TcpServer", "serve_pty", "serve_tcp"]


class PtyServer(servers.PtyServer[FirmwareEmulator]):
    """A firmware emulator on a pty (see :func:`serve_pty`)."""

    @property
    def emulator(self) -> FirmwareEmulator:
        return self.device


def serve_pty(
    emulator_factory: Callable[[], FirmwareEmulator], link: str | None = None
) -> PtyServer:
    """Start ``emulator_factory()`` on a fresh pty; the host opens ``.url`` (``link``, a
    symbolic link that names the pty, if given)."""
    return PtyServer.serve(emulator_factory(), link)


class TcpServer(servers.TcpServer[FirmwareEmulator]):
    """A firmware emulator behind a TCP port, one client at a time (``socket://``).

    The emulator (and its robot) outlive the connections, as the real firmware outlives
    a pulled cable: when a client goes away its watchdog trips, and the next client is
    accepted only once the previous one has gone.
    """

    thread_name = "firmware-tcp"

    @property
    def emulator(self) -> FirmwareEmulator:
        return self.device


def serve_tcp(
    port: int,
    emulator_factory: Callable[[], FirmwareEmulator] | None = None,
    host: str = "127.0.0.1",
) -> TcpServer:
    """Start an emulator (default: :func:`default_emulator`) behind ``host:port``
    (0 picks a free port: read ``.port``/``.url``)."""
    emulator = (emulator_factory or default_emulator)()
    return TcpServer(emulator, port, host).start()
