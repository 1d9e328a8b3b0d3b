"""A simulated rig's pre-plan faster than real time, said on screen; never on an
emulator or hardware (their robot moves in real time)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from csm_console.app.runtime import Runtime
from csm_console.app.runtime.preplan_part import preplan_rate
from csm_console.controller.control.clocks import PacedClock
from tests.app.conftest import console_settings, wait_for


def test_the_paced_clock() -> None:
    clock = PacedClock()
    clock.pace(10.0)
    t0, wall0 = clock.now(), time.monotonic()
    for k in range(1, 21):  # 1 s of cycles on time, as a virtual clock's
        clock.sleep_until(t0 + 0.05 * k)
        assert clock.now() == pytest.approx(t0 + 0.05 * k)
    wall = time.monotonic() - wall0
    assert 0.09 <= wall < 0.5, wall  # 1 s at 10× real time
    clock.pace(1.0)  # real time again, from the virtual time reached
    assert clock.now() == pytest.approx(t0 + 1.0, abs=0.01)
    time.sleep(0.05)
    assert clock.now() == pytest.approx(t0 + 1.05, abs=0.03)
    with pytest.raises(ValueError):
        clock.pace(0.5)


def test_only_the_simulated_rig_is_sped_up() -> None:
    assert preplan_rate("sim", 4.0) == 4.0
    assert preplan_rate("emulator", 4.0) == 1.0
    assert preplan_rate("hardware", 4.0) == 1.0


def test_the_simulated_preplan_runs_faster_than_real_time(tmp_path: Path) -> None:
    rt = Runtime(console_settings(tmp_path / "data", preplan_speedup_sim=4.0))
    messages: list[str] = []
    rt.add_listener(lambda s: messages.append(s.message) if s.state == "preplan" else None)
    rt.start()
    try:
        wait_for(lambda: rt.snapshot is not None, 10.0)
        rt.call(lambda: rt.preplan.start(125.0, 75.0))
        t0, wall0 = rt.rig.t, time.monotonic()
        wait_for(lambda: rt.snapshot is not None and rt.snapshot.preplan.running, 5.0)
        wait_for(lambda: rt.samples is not None, 120.0, interval=0.2)
        rig_s, wall_s = rt.rig.t - t0, time.monotonic() - wall0
        print(f"\npre-plan: {rig_s:.1f} s of rig time in {wall_s:.1f} s")
        assert rig_s > 2.0 * wall_s, (rig_s, wall_s)
        assert any("× real time: the simulated rig" in m for m in messages), messages[-3:]
        assert rt.clock.rate == 1.0  # real time again once it ended
        t1, wall1 = rt.rig.t, time.monotonic()
        time.sleep(1.0)
        assert rt.rig.t - t1 == pytest.approx(time.monotonic() - wall1, abs=0.3)
    finally:
        rt.close()
