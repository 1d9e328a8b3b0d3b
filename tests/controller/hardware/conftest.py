"""Shared helpers of the hardware-path tests."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator

import pytest


def wait_for(pred: Callable[[], bool], timeout: float, step: float = 0.002) -> float | None:
    """Poll ``pred`` until true; the seconds it took, or None on timeout (the tests
    measure these times, so this does not raise)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return time.monotonic() - t0
        time.sleep(step)
    return None


class EmulatorProcess:
    """``csm-console emulate-… ARGS`` as a child process; ``url`` is what it printed
    first (its pty, link or ``socket://`` URL)."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "csm_console.tools.cli", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stdout is not None and self.proc.stderr is not None
        self.url = self.proc.stdout.readline().strip()
        if not self.url:
            raise AssertionError(f"the emulator printed no URL: {self.proc.stderr.read()}")

    @property
    def port(self) -> int:
        """The TCP port of a ``socket://`` URL."""
        return int(self.url.rsplit(":", 1)[1])

    def kill(self) -> None:
        """SIGKILL: nothing of the emulator's own shutdown runs."""
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=5)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=5)


@pytest.fixture
def emulators() -> Iterator[list[EmulatorProcess]]:
    """The emulator processes a test starts (append them), stopped at its end."""
    started: list[EmulatorProcess] = []
    yield started
    for emu in started:
        emu.close()
