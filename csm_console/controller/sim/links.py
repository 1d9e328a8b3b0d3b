"""Byte links for the emulators: a pty's master fd, a TCP socket or a pyserial port,
behind one small interface (:class:`Link`), and :func:`open_pty` to make a pty.

The firmware emulator (:mod:`csm_console.controller.sim.firmware`) and the Dynamixel bus emulator
(:mod:`csm_console.controller.sim.dynamixel_bus`) speak over these.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import time
from typing import Protocol

__all__ = ["Link", "SerialLike", "Stream", "as_link", "open_pty"]


class SerialLike(Protocol):
    """The part of a pyserial port the emulator uses."""

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = ...) -> bytes: ...

    def write(self, data: bytes, /) -> int | None: ...

    def close(self) -> None: ...


class Link(Protocol):
    def read(self, timeout: float) -> bytes | None:
        """Bytes available within ``timeout`` s (b"" if none); None once the peer is gone
        for good (EOF or error)."""
        ...

    def write(self, data: bytes) -> bool:
        """Send ``data``; False if it was dropped (peer absent or too slow)."""
        ...

    def close(self) -> None: ...


class _FdLink:
    """A raw file descriptor (a pty master): EIO means no slave is open — wait."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        os.set_blocking(fd, False)

    def read(self, timeout: float) -> bytes | None:
        try:
            ready, _, _ = select.select([self.fd], [], [], timeout)
        except (OSError, ValueError):
            return None
        if not ready:
            return b""
        try:
            data = os.read(self.fd, 4096)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:  # pty without an open slave: nobody listening yet
                time.sleep(timeout)
                return b""
            return None
        return data if data else None

    def write(self, data: bytes) -> bool:
        try:
            return os.write(self.fd, data) == len(data)
        except OSError:  # EAGAIN (buffer full, slave not reading) or EIO (no slave)
            return False

    def close(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


class _SocketLink:
    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        sock.setblocking(False)

    def read(self, timeout: float) -> bytes | None:
        try:
            ready, _, _ = select.select([self.sock], [], [], timeout)
            if not ready:
                return b""
            data = self.sock.recv(4096)
        except BlockingIOError:
            return b""
        except (OSError, ValueError):
            return None
        return data if data else None

    def write(self, data: bytes) -> bool:
        try:
            return self.sock.send(data) == len(data)
        except BlockingIOError:
            return False
        except OSError:
            return False

    def close(self) -> None:
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()


class _SerialLink:
    def __init__(self, port: SerialLike) -> None:
        self.port = port

    def read(self, timeout: float) -> bytes | None:
        try:
            n = self.port.in_waiting
            if n:
                return bytes(self.port.read(n))
        except Exception:  # pyserial raises SerialException, OSError, ...
            return None
        time.sleep(timeout)
        return b""

    def write(self, data: bytes) -> bool:
        try:
            self.port.write(data)
        except Exception:
            return False
        return True

    def close(self) -> None:
        try:
            self.port.close()
        except Exception:
            pass


Stream = int | socket.socket | SerialLike
"""What the emulator can talk over: a raw fd, a connected socket, or a pyserial port."""


def as_link(stream: Stream) -> Link:
    if isinstance(stream, int):
        return _FdLink(stream)
    if isinstance(stream, socket.socket):
        return _SocketLink(stream)
    return _SerialLink(stream)


def open_pty() -> tuple[int, str]:
    """A pseudo-terminal in raw mode: (master fd for the firmware, slave path for the
    host, e.g. ``/dev/pts/3`` — open it with ``serial.serial_for_url``)."""
    import tty  # POSIX only: imported where the pty is made, not with the module

    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    os.close(slave)  # the host opens it by path; until then the master reads EIO
    return master, path
