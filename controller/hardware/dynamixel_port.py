"""The ROBOTIS SDK's port on any pyserial URL: :class:`UrlPortHandler` opens a device,
a pty path or ``socket://host:port`` where the SDK's own ``PortHandler`` opens a device
path only, and waits for data in ``select`` instead of spinning (the driver,
:mod:`controller.hardware.dynamixel_robot`, re-exports it).
"""

from __future__ import annotations

import select
import time

import serial
from dynamixel_sdk import PortHandler

__all__ = ["UrlPortHandler"]


class UrlPortHandler(PortHandler):  # type: ignore[misc]  # the SDK has no type hints
    """The SDK's PortHandler opening any pyserial URL (a device, a pty path,
    ``socket://host:port``) instead of a device path only, and waiting for data instead
    of spinning."""

    is_open: bool
    _fd: int | None = None

    def setupPort(self, cflag_baud: int) -> bool:
        if self.is_open:
            self.closePort()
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
        return True

    def readPort(self, length: int) -> bytes:
        """As the SDK's, but wait up to 1 ms for data (in select, without the GIL) when
        none is there: the SDK polls this in a loop until its packet timeout, which
        otherwise spins a core and starves the process's other threads."""
        data: bytes = self.ser.read(length)
        if not data:
            if self._fd is not None:
                select.select([self._fd], [], [], 0.001)
            else:
                time.sleep(0.0002)
        return data
