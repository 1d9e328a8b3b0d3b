"""Shared helpers of the hardware-path tests."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_for(pred: Callable[[], bool], timeout: float, step: float = 0.002) -> float | None:
    """Poll ``pred`` until true; the seconds it took, or None on timeout (the tests
    measure these times, so this does not raise)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return time.monotonic() - t0
        time.sleep(step)
    return None
