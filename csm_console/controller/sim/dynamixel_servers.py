"""The Dynamixel bus emulator served on a pseudo-terminal (:func:`serve_pty`, what the
ROBOTIS SDK's ``PortHandler`` opens) or behind a TCP port (:func:`serve_tcp`), for
``csm-console emulate-dynamixel`` and the tests; the serving itself is
:mod:`csm_console.controller.sim.servers`."""

from __future__ import annotations

from csm_console.controller.sim import servers
from csm_console.controller.sim.dynamixel_bus import DynamixelBus

__all__ = ["PtyBus", "TcpBus", "serve_pty", "serve_tcp"]


class PtyBus(servers.PtyServer[DynamixelBus]):
    """A bus emulator on a pty: the host opens ``slave_path`` (e.g. ``PortHandler``)."""

    @property
    def bus(self) -> DynamixelBus:
        return self.device


def serve_pty(bus: DynamixelBus, link: str | None = None) -> PtyBus:
    """Attach ``bus`` to a fresh raw pty and start it (``link``: a symbolic link that
    names the pty, see :class:`csm_console.controller.sim.servers.PtyServer`)."""
    return PtyBus.serve(bus, link)


class TcpBus(servers.TcpServer[DynamixelBus]):
    """A bus emulator behind a TCP port, one client at a time (``socket://host:port``)."""

    thread_name = "dynamixel-tcp"

    @property
    def bus(self) -> DynamixelBus:
        return self.device


def serve_tcp(bus: DynamixelBus, port: int, host: str = "127.0.0.1") -> TcpBus:
    """Serve ``bus`` on ``host:port`` (0: a free port, see ``.port``/``.url``)."""
    return TcpBus(bus, port, host).start()
