"""The firmware's tests build it once per module: ``make -C firmware all harness pty``.
Without avr-gcc or simavr they are skipped, except under CI=true, where they fail
(.ci/run installs them). :class:`MCUWatch` tells the AVR rig's tests whether the
simulated MCU kept real time."""

from __future__ import annotations

import itertools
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


WATCHDOG_S = 0.1
"""The firmware's command watchdog, s (fw_config.h)."""


class MCUWatch:
    """Whether a host kept an AVR rig in real time while a test ran: how far the
    simulated MCU (its ``emulator.status()``) fell behind real time — a firmware running
    at half speed moves the robot at half the commanded speed — and the longest the
    console's loop left the firmware without a command or heartbeat (``robot``'s, wrapped
    here) — longer than the watchdog and the driver's bridge of a late loop
    (``watchdog_bridge_s``), and the firmware stops the robot, as it must. On a
    host too loaded for either :meth:`check` skips the test with what it measured, except
    under CI=true, where it fails (CI runs the firmware's tests with the host to
    themselves)."""

    def __init__(self, status: Callable[[], dict[str, Any]], robot: Any) -> None:
        self._status = status
        self._behind0 = float(status()["behind_s"])
        self._t0 = time.monotonic()
        self.longest_silence_s = WATCHDOG_S + float(getattr(robot, "watchdog_bridge_s", 0.0))
        self.sent: list[float] = []
        for name in ("command", "heartbeat"):
            setattr(robot, name, self._stamped(getattr(robot, name)))

    def _stamped(self, send: Callable[..., bool]) -> Callable[..., bool]:
        def wrapped(*args: Any) -> bool:
            self.sent.append(time.monotonic())
            return send(*args)

        return wrapped

    def worst_gap(self) -> float:
        """The longest time between two commands or heartbeats, s."""
        return max((b - a for a, b in itertools.pairwise(self.sent)), default=0.0)

    def share(self) -> float:
        """The share of the time since construction the MCU fell behind real time."""
        wall = max(time.monotonic() - self._t0, 1e-9)
        return (float(self._status()["behind_s"]) - self._behind0) / wall

    def check(self, what: str) -> None:
        """Skip (fail under CI=true) when the MCU fell behind by more than MAX_BEHIND or
        the loop left the firmware longer than its watchdog and the driver's bridge."""
        share, gap = self.share(), self.worst_gap()
        if share <= MAX_BEHIND and gap <= self.longest_silence_s:
            return
        why = (
            f"the simulated MCU fell {100 * share:.0f} % behind real time and the console's "
            f"loop left it {1e3 * gap:.0f} ms without a command (its watchdog and the "
            f"driver's bridge: {1e3 * self.longest_silence_s:.0f} ms) during the test: the "
            "host is too loaded for the AVR "
            f"rig (load average {os.getloadavg()[0]:.1f}); {what}"
        )
        if os.environ.get("CI") == "true":
            pytest.fail(why)
        pytest.skip(why)
