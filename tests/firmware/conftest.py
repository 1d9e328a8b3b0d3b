"""The firmware's tests build it once per module: ``make -C firmware all harness pty``.
Without avr-gcc or simavr they are skipped, except under CI=true, where they fail
(.ci/run installs them). :class:`MCUWatch` tells the AVR rig's tests whether the
simulated MCU kept real time."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

FIRMWARE = Path(__file__).resolve().parents[2] / "firmware"


def _missing_tools() -> list[str]:
    missing = [tool for tool in ("make", "cc", "avr-gcc", "avr-objcopy") if not shutil.which(tool)]
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        missing.append("libsimavr-dev (/usr/include/simavr)")
    return missing


@pytest.fixture(scope="module", autouse=True)
def built() -> None:
    """``make -C firmware all harness pty`` once per module."""
    missing = _missing_tools()
    if missing:
        reason = f"the AVR toolchain or simavr is missing: {', '.join(missing)}"
        if os.environ.get("CI") == "true":
            pytest.fail(f"{reason} (CI must install gcc-avr avr-libc simavr libsimavr-dev)")
        pytest.skip(f"{reason} (apt-get install gcc-avr avr-libc simavr libsimavr-dev libelf-dev)")
    subprocess.run(
        ["make", "-C", str(FIRMWARE), "all", "harness", "pty"],
        check=True,
        capture_output=True,
        timeout=300,
    )


MAX_BEHIND = 0.1
"""The share of a test's time by which the simulated MCU may fall behind real time."""


class MCUWatch:
    """How far the simulated MCU of an AVR rig (its ``emulator.status()``) falls behind
    real time while a test runs: a firmware running at half speed moves the robot at half
    the commanded speed, and the host's link sees it stall. On a host too loaded for it
    :meth:`check` skips the test with what it measured, except under CI=true, where it
    fails (CI runs the firmware's tests with the host to themselves)."""

    def __init__(self, status: Callable[[], dict[str, Any]]) -> None:
        self._status = status
        self._behind0 = float(status()["behind_s"])
        self._t0 = time.monotonic()

    def share(self) -> float:
        """The share of the time since construction the MCU fell behind real time."""
        wall = max(time.monotonic() - self._t0, 1e-9)
        return (float(self._status()["behind_s"]) - self._behind0) / wall

    def check(self, what: str) -> None:
        """Skip (fail under CI=true) when the MCU fell behind by more than MAX_BEHIND."""
        share = self.share()
        if share <= MAX_BEHIND:
            return
        why = (
            f"the simulated MCU fell {100 * share:.0f} % behind real time during the test "
            f"(the host is too loaded for the AVR rig: load average "
            f"{os.getloadavg()[0]:.1f}); {what}"
        )
        if os.environ.get("CI") == "true":
            pytest.fail(why)
        pytest.skip(why)
