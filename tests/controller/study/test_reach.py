"""The reach bound: no controller gets closer to a moving target than the drives allow."""

import numpy as np
import pytest

from csm_console.controller.math.kinematics import DeltaGeometry, forward_kinematics
from csm_console.controller.math.limits import DriveLimits
from csm_console.controller.study.reach import (
    bang_bang_reach,
    closest_reachable_mm,
    scored_rms_bound,
)

GEOM = DeltaGeometry()
LIMITS = DriveLimits(max_joint_speed=2.0, max_joint_accel=20.0)


def test_bang_bang_reach_accelerates_then_cruises():
    assert bang_bang_reach(0.04, LIMITS, dead_s=0.05) == 0.0  # nothing acted yet
    assert bang_bang_reach(0.15, LIMITS, dead_s=0.05) == pytest.approx(0.5 * 20 * 0.1**2)
    # at 2 rad/s after 0.1 s of 20 rad/s²: 0.1 rad, then 2 rad/s
    assert bang_bang_reach(0.45, LIMITS, dead_s=0.05) == pytest.approx(0.1 + 2.0 * 0.3)


def test_closest_reachable_is_zero_inside_and_the_gap_outside():
    theta0 = np.array([0.3, 0.3, 0.3])
    p0 = forward_kinematics(theta0, GEOM)
    assert closest_reachable_mm(p0 + [5.0, 0, 0], theta0, 0.2, LIMITS, GEOM) < 1e-3
    # frozen joints: the distance is the offset itself
    far = closest_reachable_mm(p0 + [0, 0, -30.0], theta0, 0.0, LIMITS, GEOM)
    assert far == pytest.approx(30.0, abs=1e-6)
    # a little reach: closer, not there
    assert 0.0 < closest_reachable_mm(p0 + [0, 0, -30.0], theta0, 0.02, LIMITS, GEOM) < 30.0


def test_scored_rms_bound_of_a_target_out_of_reach_then_within_it():
    theta0 = np.array([0.3, 0.3, 0.3])
    start = forward_kinematics(theta0, GEOM)
    target = start + [0.0, 0.0, -60.0]
    times = np.arange(0.0, 1.0, 0.05)
    early = scored_rms_bound(times[:3], [target] * 3, start, LIMITS, GEOM, dead_s=0.05)
    late = scored_rms_bound(times[-5:], [target] * 5, start, LIMITS, GEOM, dead_s=0.05)
    assert early > 50.0 and late == pytest.approx(0.0, abs=1e-3)


@pytest.mark.timeout(300)  # three reach runs, one open-loop: 80-90 s on an idle 2-core machine
def test_reach_command_prints_the_slow_servo_bound(capsys):
    """The slow-servo variant (1.5 rad/s, 15 rad/s²) cannot reach a 120 mm/s belt before
    the scored half; the default rig can."""
    from pathlib import Path

    from csm_console.tools.cli import main

    rig = Path(__file__).parents[3] / "docs" / "rig-variants" / "slow-servo.toml"
    assert main(["reach", "--rig", str(rig), "--speeds", "70,120"]) == 0
    lines = capsys.readouterr().out.splitlines()
    bounds = {float(ln.split()[0]): float(ln.split()[2]) for ln in lines if "mm/s " in ln}
    assert bounds[70.0] == 0.0 and bounds[120.0] > 5.0
    assert main(["reach", "--speeds", "120"]) == 0
    assert "  0.00 mm" in capsys.readouterr().out
    # a drawn robot (its true geometry) and a trial's belt: another bound than the nominal
    args = ["reach", "--rig", str(rig), "--speeds", "120", "--robot", "2", "--noise-seed", "7"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "robot seed 2 as drawn, the belt of noise seed 7" in out
    drawn = float(next(ln for ln in out.splitlines() if "mm/s " in ln).split()[2])
    assert 5.0 < drawn < bounds[120.0] - 0.3  # 13.3 against 14.0 mm
    assert main(["reach", "--rig", str(rig), "--robot", "-1"]) == 2
    assert "--robot must be ≥ 0" in capsys.readouterr().err
    # with the open-loop optimum beside it (~30 s): between the bound and a few mm
    assert main(["reach", "--rig", str(rig), "--speeds", "95", "--open-loop"]) == 0
    row = next(ln for ln in capsys.readouterr().out.splitlines() if "mm/s " in ln)
    bound, best = float(row.split()[2]), float(row.split()[5])
    assert bound == 0.0 and 0.0 < best < 2.0
    assert main(["reach", "--speeds", "fast"]) == 2
    assert main(["reach", "--speeds", "-5"]) == 2
    assert "positive" in capsys.readouterr().err


def test_the_servo_lag_is_the_drive_models_flow():
    """With τ, the reach is the integral of ω̇ = clip((v − ω)/τ, ±a) from rest (Euler)."""
    tau, dt = 0.04, 1e-5
    w = d = 0.0
    for _ in range(int(0.3 / dt)):
        w += dt * min((2.0 - w) / tau, 20.0)
        d += dt * w
    assert bang_bang_reach(0.35, LIMITS, dead_s=0.05, tau_s=tau) == pytest.approx(d, rel=1e-3)
    assert bang_bang_reach(0.35, LIMITS, 0.05, tau) < bang_bang_reach(0.35, LIMITS, 0.05)


def test_best_open_loop_lies_above_the_bound_and_reaches_a_target_in_range():
    """A feasible trajectory's score can never beat the lower bound; for a target the
    drives reach before the scored cycles, the optimiser gets there."""
    from csm_console.controller.study.reach import best_open_loop_rms

    theta0 = np.array([0.3, 0.3, 0.3])
    start = forward_kinematics(theta0, GEOM)
    times = 0.05 * np.arange(16)
    target = np.tile(start + [0.0, 0.0, -60.0], (16, 1))
    for scored_from in (8, 2):  # from 0.4 s (in reach) and from 0.1 s (not yet)
        bound = scored_rms_bound(
            times[scored_from:], target[scored_from:], start, LIMITS, GEOM, dead_s=0.05
        )
        best = best_open_loop_rms(
            times, target, start, LIMITS, GEOM, 0.05, 0.04, scored_from=scored_from, max_iter=60
        )
        print(f"scored from {times[scored_from]:.2f} s: bound {bound:.2f}, best {best:.2f} mm")
        assert best >= bound - 1e-6
        assert best < (0.5 if scored_from == 8 else bound + 20.0)
    assert bound > 5.0  # the second case does bound something
    # a target out of the model's reach: no chase to start from, still a finite score
    away = np.tile(start + [0.0, 0.0, -2000.0], (16, 1))
    far = best_open_loop_rms(
        times, away, start, LIMITS, GEOM, 0.05, 0.04, scored_from=8, max_iter=5
    )
    assert 1000.0 < far < 2000.0
