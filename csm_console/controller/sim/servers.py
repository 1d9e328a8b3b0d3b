"""Serve an emulated device on a pseudo-terminal or behind a TCP port.

The firmware emulator (:mod:`csm_console.controller.sim.firmware`) and the Dynamixel bus emulator
(:mod:`csm_console.controller.sim.dynamixel_bus`) are both a :class:`Device`: a thread that talks
over one byte link at a time. :meth:`PtyServer.serve` attaches one to a fresh raw pty (the
host opens ``slave_path``); :class:`TcpServer` accepts one TCP client at a time
(``socket://host:port``), the device outliving its connections as hardware outlives a
pulled cable. Both can cut the host's link on purpose (``drop_link``: the ``drop-link``
fault of :mod:`csm_console.controller.sim.device_faults`). A pty may be named by a fixed symbolic
link (``link``), which follows the pty when it is made again — the path a host keeps
reopening, as a USB adapter keeps its ``/dev/serial/by-id`` name.
:mod:`csm_console.controller.sim.firmware_servers` and
:mod:`csm_console.controller.sim.dynamixel_servers` name these for each device.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from dataclasses import dataclass
from typing import Generic, Protocol, Self, TypeVar

from csm_console.controller.sim.links import Stream, open_pty

__all__ = ["Device", "PtyServer", "TcpServer"]


class Device(Protocol):
    """What a server needs of an emulator: a link to attach and a thread to run."""

    def attach(self, stream: Stream) -> None: ...

    def detach(self) -> None: ...

    def wait_link_gone(self, timeout: float | None = None) -> bool: ...

    def start(self) -> object: ...

    def close(self) -> None: ...


D = TypeVar("D", bound=Device)


def _point_link(link: str, target: str) -> None:
    """Make the symbolic link ``link`` name ``target`` (replacing what it named, at once:
    a host reopening ``link`` never finds it missing half-way)."""
    tmp = f"{link}.{os.getpid()}.tmp"
    if os.path.lexists(tmp):
        os.unlink(tmp)
    os.symlink(target, tmp)
    os.replace(tmp, link)


@dataclass
class PtyServer(Generic[D]):
    """A device on a pty (see :meth:`serve`).

    Attributes:
        link: a symbolic link naming the pty's slave, kept pointing at the current pty
            (None: the host opens ``slave_path``, which changes when the pty is made
            again).
    """

    device: D
    master_fd: int
    slave_path: str
    link: str | None = None

    @property
    def url(self) -> str:
        """What to pass to ``serial.serial_for_url``: the link if there is one."""
        return self.link or self.slave_path

    @classmethod
    def serve(cls, device: D, link: str | None = None) -> Self:
        """Attach ``device`` to a fresh raw pty and start it; the host opens ``.url``
        (``link``, a symbolic link made or replaced here, if given)."""
        master, path = open_pty()
        if link is not None:
            _point_link(link, path)
        device.attach(master)
        device.start()
        return cls(device, master, path, link)

    def drop_link(self, down_s: float) -> str:
        """Close the pty (the host's reads fail), and after ``down_s`` s make a new one,
        at the same ``link``. Returns what it did."""
        self.device.detach()
        if down_s > 0:
            time.sleep(down_s)
        master, path = open_pty()
        if self.link is not None:
            _point_link(self.link, path)
        self.device.attach(master)
        self.master_fd, self.slave_path = master, path
        where = f"{self.link} → {path}" if self.link else f"{path} (a new path: --link keeps one)"
        return f"pty closed, a new one after {down_s:.2f} s at {where}"

    def close(self) -> None:
        """Stop the device and close the master: the slave path disappears (and the
        link, if it still names this pty)."""
        self.device.close()
        if self.link is not None and os.path.islink(self.link):
            if os.readlink(self.link) == self.slave_path:
                os.unlink(self.link)


class TcpServer(Generic[D]):
    """A device behind a TCP port, one client at a time (``socket://host:port``).

    The device outlives the connections: when a client goes away its link is gone (the
    device's watchdog trips), and the next client is accepted only once the previous one
    has gone. ``port`` 0 picks a free port (read ``.port``/``.url``).
    """

    thread_name = "device-tcp"

    def __init__(self, device: D, port: int = 0, host: str = "127.0.0.1") -> None:
        self.device = device
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind((host, port))
        self._sock.listen(1)
        self._sock.settimeout(0.05)
        self.host = host
        self.port: int = self._sock.getsockname()[1]
        self.clients = 0
        self._refuse_until = 0.0  # monotonic, s: connections closed at once until then
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=self.thread_name, daemon=True)

    @property
    def url(self) -> str:
        """What to pass to ``serial.serial_for_url``."""
        return f"socket://{self.host}:{self.port}"

    def start(self) -> Self:
        """Start the device and accept clients (returns self)."""
        self.device.start()
        self._thread.start()
        return self

    def _serve(self) -> None:
        while not self._halt.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            if time.monotonic() < self._refuse_until:  # the link is cut (drop_link)
                conn.close()
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.clients += 1
            self.device.attach(conn)
            while not self._halt.is_set() and not self.device.wait_link_gone(0.05):
                pass

    def drop_client(self) -> None:
        """Close the current connection (a pulled cable); the next client is accepted."""
        self.device.detach()

    def drop_link(self, down_s: float) -> str:
        """Close the current connection, and close new ones at once for ``down_s`` s (a
        cable pulled for that long). Returns what it did."""
        self._refuse_until = time.monotonic() + down_s
        self.device.detach()
        return f"TCP connection closed, new ones refused for {down_s:.2f} s"

    def close(self) -> None:
        """Stop accepting, close the client and stop the device."""
        self._halt.set()
        self._sock.close()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.device.close()
