"""The firmware's tests build it once per module: ``make -C firmware all harness pty``.
Without avr-gcc or simavr they are skipped, except under CI=true, where they fail
(.ci/run installs them)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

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
