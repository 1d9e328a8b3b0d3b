"""The ROBOTIS SDK's port on any pyserial URL: :class:`UrlPortHandler` opens a device,
a pty path or ``socket://host:port`` where the SDK's own ``PortHandler`` opens a device
path only, waits for data in ``select`` instead of spinning, and never raises in the
middle of a transfer (the driver, :mod:`csm_console.controller.hardware.dynamixel_robot`, re-exports
it).

Why it must not raise: the SDK sets ``port.is_using`` when it sends an instruction and
clears it when the status packet is in or its wait has timed out. An exception between
the two (pyserial's ``SerialException`` when the peer of a ``socket://`` port dies, EIO
on a pty whose other side closed, an unplugged USB adapter) leaves the flag set, and
every later packet answers "[TxRxResult] Port is in use!". Here a failed read or write
is recorded in :attr:`UrlPortHandler.error` instead, the read returns nothing and the
packet's wait ends at once, so the SDK finishes the transfer as a timeout (or a failed
send) and its flag is cleared; the driver sees :attr:`~UrlPortHandler.error` and
reopens the port.
"""

from __future__ import annotations

import select
import socket
import time

import serial
from dynamixel_sdk import PortHandler
from serial.urlhandler import protocol_socket

__all__ = ["UrlPortHandler"]


def _no_delay(port: serial.SerialBase) -> None:
    """Send each packet at once on a ``socket://`` port (TCP_NODELAY). Without it, an
    instruction written while the previous one is unacknowledged waits for its ACK
    (Nagle), which the peer delays up to 40 ms when the previous packet needs no status
    packet (a SYNC WRITE) — longer than the SDK waits for the answer."""
    if isinstance(port, protocol_socket.Serial) and port._socket is not None:
        port._socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


class UrlPortHandler(PortHandler):  # type: ignore[misc]  # the SDK has no type hints
    """The SDK's PortHandler opening any pyserial URL (a device, a pty path,
    ``socket://host:port``) instead of a device path only, waiting for data instead of
    spinning, and recording a failed read or write in :attr:`error` instead of raising.

    Attributes:
        error: the first error of the port since it was opened (``"read failed: …"``),
            or None while it works. Once set, every read returns nothing and every
            packet's wait ends at once: the port is dead until it is opened again.
    """

    is_open: bool
    _fd: int | None = None
    error: str | None = None

    def setupPort(self, cflag_baud: int) -> bool:
        if self.is_open:
            self.closePort()
        self.error = None
        self.is_using = False
        self.ser = serial.serial_for_url(
            self.port_name, baudrate=self.baudrate, bytesize=serial.EIGHTBITS, timeout=0
        )
        self.is_open = True
        self.ser.reset_input_buffer()
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        try:
            self._fd: int | None = self.ser.fileno()
        except (AttributeError, OSError, ValueError):  # socket:// and loop:// ports
            self._fd = None
        _no_delay(self.ser)
        return True

    def closePort(self) -> None:
        """Close the port; a dead port that fails to close is closed all the same."""
        try:
            if self.ser is not None:
                self.ser.close()
        except (OSError, AttributeError):  # pyserial's SerialException is an OSError
            pass
        self.is_open = False
        self.is_using = False

    def _failed(self, what: str, exc: Exception) -> None:
        if self.error is None:
            self.error = f"{what}: {type(exc).__name__}: {exc}"

    def clearPort(self) -> None:
        try:
            self.ser.reset_input_buffer()
        except (OSError, AttributeError) as exc:
            self._failed("clearing the input", exc)

    def readPort(self, length: int) -> bytes:
        """As the SDK's, but wait up to 1 ms for data (in select, without the GIL) when
        none is there: the SDK polls this in a loop until its packet timeout, which
        otherwise spins a core and starves the process's other threads. Nothing once
        the port has failed."""
        if self.error is not None:
            return b""
        try:
            data: bytes = self.ser.read(length)
        except (OSError, AttributeError, TypeError) as exc:  # SerialException included
            self._failed("reading", exc)
            return b""
        if not data:
            if self._fd is not None:
                try:
                    select.select([self._fd], [], [], 0.001)
                except (OSError, ValueError) as exc:
                    self._failed("waiting for data", exc)
            else:
                time.sleep(0.0002)
        return data

    def writePort(self, packet: list[int]) -> int:
        """As the SDK's; 0 bytes written (a failed send) once the port has failed."""
        if self.error is not None:
            return 0
        try:
            written: int | None = self.ser.write(packet)
        except (OSError, AttributeError, TypeError) as exc:
            self._failed("writing", exc)
            return 0
        return written or 0

    def isPacketTimeout(self) -> bool:
        """As the SDK's; at once when the port has failed (nothing more will come)."""
        if self.error is not None:
            return True
        timed_out: bool = super().isPacketTimeout()
        return timed_out
