"""Fault reactions of the console's runtime, each injected on the simulated rig or the
firmware emulator (real-time loop thread). Each prints its measured time to a safe state
(``pytest -s``)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from csm_console.app.rigs import build_rig
from csm_console.app.runtime import Runtime
from csm_console.app.schemas import TrialRequest
from csm_console.app.snapshot import Snapshot
from csm_console.controller.sim.faults import FaultyRig
from tests.app.conftest import console_settings, save_preplan, wait_for

POINT_MM = np.array([20.0, 30.0, -380.0])
FAR_MM = np.array([-90.0, 80.0, -430.0])
RIG_EMULATOR = Path(__file__).resolve().parents[2] / "docs" / "rig-emulator.toml"


class Rec:
    """The runtime, its faulty rig, every snapshot."""

    def __init__(self, runtime: Runtime, rig: FaultyRig | None) -> None:
        self.runtime = runtime
        self.rig = rig
        self.snaps: list[Snapshot] = []
        runtime.add_listener(self.snaps.append)

    def last(self) -> Snapshot:
        return wait_for(lambda: self.snaps and self.snaps[-1], 5.0)

    def until(self, predicate, timeout: float) -> Snapshot:
        return wait_for(lambda: self.snaps and predicate(s := self.snaps[-1]) and s, timeout)

    def max_e(self) -> float:
        es = [v.e for v in self.last().cameras]
        return np.inf if any(e is None for e in es) else max(np.linalg.norm(e) for e in es)


@pytest.fixture
def rec(data_dir: Path) -> Iterator[Rec]:
    settings = console_settings(data_dir)
    setup = build_rig(settings)
    sim = setup.rig
    rig = FaultyRig(sim, lambda t: sim.true_image_points(sim.target_at(t))[:, 0])
    setup.rig = rig
    runtime = Runtime(settings, setup)
    r = Rec(runtime, rig)
    runtime.start()
    r.last()
    yield r
    runtime.close()


def _no_jumps(snaps: list[Snapshot], runtime: Runtime) -> None:
    """No command beyond the speed limit, no change beyond the acceleration limit."""
    limits = runtime.setup.safety
    q = np.array([s.q_dot for s in snaps])
    assert np.all(np.isfinite(q))
    assert np.max(np.abs(q)) <= limits.max_joint_speed + 1e-9
    dq = np.max(np.abs(np.diff(q, axis=0)), axis=1)
    assert np.max(dq) <= limits.max_joint_accel * runtime.period_s + 1e-9


def _move_towards_far_target(rec: Rec, speed: float = 0.5) -> None:
    rt = rec.runtime
    rt.call(lambda: rt.targets.set_point(FAR_MM))
    rt.call(rt.motion.start_tracking)
    rec.until(lambda s: np.max(np.abs(s.q_dot)) > speed, 10.0)


def test_target_hidden_for_500_ms_coasts_then_resumes_smoothly(rec: Rec) -> None:
    rt, rig = rec.runtime, rec.rig
    assert rig is not None
    rt.call(lambda: rt.trials.start(TrialRequest(protocol="conveyor", speed_mm_s=40.0)))
    rec.until(lambda s: s.state == "tracking", 10.0)
    time.sleep(1.0)
    before = rec.max_e()
    rig.faults.occluded = {1}
    t_hidden = rec.last().t
    time.sleep(0.5)
    rig.faults.occluded = set()
    t_back = rec.last().t
    time.sleep(1.8)
    rt.call(rt.trials.cancel)  # the belt (6 s) is still running
    hidden = [s for s in rec.snaps if t_hidden + 0.1 <= s.t <= t_back]
    assert hidden and all(s.state == "lost" for s in hidden), {s.state for s in hidden}
    assert "camera 1" in hidden[-1].message
    after = [s for s in rec.snaps if t_back + 1.0 <= s.t <= t_back + 1.7]
    # tracking again (a cycle may still report a marker hidden: the disc rides on the ring;
    # and the belt carries the ring past the disc halted at rest, which can hide it in a
    # camera for a few more cycles after it reappears)
    tracking = np.mean([s.state == "tracking" for s in after])
    assert tracking >= 0.8, [(round(s.t - t_back, 2), s.state, s.message) for s in after]
    print(f"\nerror before {before:.2f} px, 1.5 s after the target reappeared {rec.max_e():.2f} px")
    _no_jumps(rec.snaps, rt)


def test_30_percent_dropped_frames(rec: Rec) -> None:
    rt, rig = rec.runtime, rec.rig
    assert rig is not None
    rig.faults.drop_rate = 0.3
    rt.call(lambda: rt.targets.set_point(POINT_MM))
    start = len(rec.snaps)
    rt.call(rt.motion.start_tracking)
    wait_for(lambda: rec.max_e() < 1.0, 20.0)
    run = rec.snaps[start:]
    for c in range(2):
        stale = np.mean([not s.cameras[c].fresh for s in run])
        assert 0.15 < stale < 0.45, stale  # the drops were seen and not used
    _no_jumps(run, rt)


def test_camera_disconnect_stops_the_robot_and_reconnects(rec: Rec) -> None:
    rt, rig = rec.runtime, rec.rig
    assert rig is not None
    _move_towards_far_target(rec)
    t0 = rt.rig.t
    rig.faults.cameras_down = {0}
    zero = rec.until(lambda s: not np.any(s.q_dot), 2.0)
    robot = rt.world.robot  # type: ignore[union-attr]
    wait_for(lambda: np.max(np.abs(robot.omega)) < 0.01, 2.0)
    t_rest = rt.rig.t - t0
    snap = rec.last()
    assert snap.state == "fault" and "camera sim-cam0 (0) is down" in snap.message
    print(
        f"\ncamera down → zero command {1e3 * (zero.t - t0):.0f} ms, "
        f"joints below 0.01 rad/s {1e3 * t_rest:.0f} ms"
    )
    assert zero.t - t0 < 0.2
    # reconnected: the operator resets (nothing moves) and starts again
    rig.faults.cameras_down = set()
    rt.call(rt.motion.reset)
    snap = rec.until(lambda s: s.state == "idle", 2.0)
    assert not np.any(snap.q_dot)
    rt.call(rt.motion.start_tracking)
    rec.until(lambda s: np.max(np.abs(s.q_dot)) > 0.1, 5.0)
    _no_jumps(rec.snaps, rt)


def test_nan_encoders_are_a_fault_and_nothing_non_finite_is_sent(rec: Rec) -> None:
    rt, rig = rec.runtime, rec.rig
    assert rig is not None
    _move_towards_far_target(rec)
    t0 = rt.rig.t
    rig.faults.nan_encoders = True
    snap = rec.until(lambda s: s.state in ("stopping", "fault"), 1.0)
    zero = rec.until(lambda s: s.state == "fault" and not np.any(s.q_dot), 2.0)
    assert "encoder" in (snap.fault or "")
    print(
        f"\nNaN encoders → fault {1e3 * (snap.t - t0):.0f} ms, "
        f"zero command {1e3 * (zero.t - t0):.0f} ms"
    )
    rig.faults.nan_encoders = False
    rt.call(rt.motion.reset)
    rec.until(lambda s: s.state == "idle", 2.0)
    _no_jumps(rec.snaps, rt)


def test_serial_link_loss_faults_and_nothing_moves_until_started(
    tmp_path: Path, sim_rig_and_preplan
) -> None:
    data = tmp_path / "data"
    save_preplan(data, sim_rig_and_preplan[2], "emulator-paper-seed0")
    settings = console_settings(data, rig_file=RIG_EMULATOR)
    runtime = Runtime(settings)
    rec = Rec(runtime, None)
    runtime.start()
    try:
        rec.until(lambda s: s.state == "idle", 10.0)
        runtime.call(lambda: runtime.targets.set_point(FAR_MM))
        runtime.call(runtime.motion.start_tracking)
        rec.until(lambda s: np.max(np.abs(s.q_dot)) > 0.5, 10.0)
        emulator = runtime.rig.emulator  # type: ignore[attr-defined]
        t0 = runtime.rig.t
        emulator.restart(downtime_s=0.5)  # the firmware resets: silent for 0.5 s
        fault = rec.until(lambda s: s.state in ("fault", "stopping"), 2.0)
        wait_for(lambda: np.max(np.abs(emulator.robot.omega)) < 0.01, 2.0)
        t_rest = runtime.rig.t - t0
        rec.until(lambda s: runtime.rig.robot.connected, 5.0)  # type: ignore[attr-defined]
        print(
            f"\nserial silent → console fault {1e3 * (fault.t - t0):.0f} ms, "
            f"joints below 0.01 rad/s {1e3 * t_rest:.0f} ms"
        )
        assert fault.t - t0 < 0.3  # the 100 ms link timeout + a cycle, with slack for load
        # reconnected: nothing moves, reset does not enable, only a start does
        time.sleep(0.5)
        assert np.max(np.abs(emulator.robot.omega)) < 1e-3
        assert not runtime.rig.robot.enabled  # type: ignore[attr-defined]
        runtime.call(runtime.motion.reset)
        time.sleep(0.5)
        assert not runtime.rig.robot.enabled  # type: ignore[attr-defined]
        assert np.max(np.abs(emulator.robot.omega)) < 1e-3
        runtime.call(runtime.motion.start_tracking)
        wait_for(lambda: np.max(np.abs(emulator.robot.omega)) > 0.05, 5.0)
    finally:
        runtime.close()


def test_stop_is_a_ramp_then_disabled_and_reset_does_not_move(rec: Rec) -> None:
    rt = rec.runtime
    _move_towards_far_target(rec, speed=1.0)
    t0 = rt.rig.t
    rt.call(rt.motion.stop)
    zero = rec.until(lambda s: s.state == "stopped", 2.0)
    robot = rt.world.robot  # type: ignore[union-attr]
    wait_for(lambda: np.max(np.abs(robot.omega)) < 0.01, 2.0)
    print(
        f"\nstop → zero command {1e3 * (zero.t - t0):.0f} ms, "
        f"joints below 0.01 rad/s {1e3 * (rt.rig.t - t0):.0f} ms"
    )
    rt.call(rt.motion.reset)
    time.sleep(0.5)
    assert np.max(np.abs(robot.omega)) < 0.01 and not rt.motion.tracking
    _no_jumps(rec.snaps, rt)


def test_status_never_shows_a_fault_beside_a_preplan_still_running(data_dir: Path) -> None:
    """A failed pre-plan fit ends the pre-plan, then faults; the last snapshot may be a
    cycle older than both. ``status()`` reads the pre-plan live (as it reads the fault),
    so a status with the fault never says the pre-plan is still running."""
    from dataclasses import replace

    from csm_console.app.snapshot import PreplanProgress

    settings = console_settings(data_dir)
    runtime = Runtime(settings, build_rig(settings))
    snaps: list[Snapshot] = []
    runtime.add_listener(snaps.append)
    runtime.start()
    try:
        wait_for(lambda: snaps, 10.0)
    finally:
        runtime.close()
    # the loop's last snapshot was taken mid-pre-plan; the pre-plan has since ended on
    # a failed fit
    runtime._snapshot = replace(snaps[-1], preplan=PreplanProgress(True, 3, 10, 0))
    runtime.preplan.runner = None
    runtime.motion.fault = "pre-plan failed: the pre-plan recorded no samples"
    st = runtime.status()
    assert st.fault is not None and not st.preplan.running
    assert not st.preplan.fitting
