"""The command filter: joint-limit and singularity margins, speed and acceleration."""

from __future__ import annotations

import numpy as np
import pytest

from csm_console.controller.control.safety import SafetyLimits, limit_command
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    condition_number,
    inverse_kinematics,
)
from csm_console.controller.math.limits import DriveLimits

GEOM = DeltaGeometry()
LIMITS = SafetyLimits()
DT = 0.048


def test_inside_the_margins_nothing_changes() -> None:
    theta = inverse_kinematics([0.0, 0.0, -350.0], GEOM)
    q, why = limit_command([0.3, -0.2, 0.1], [0.3, -0.2, 0.1], theta, GEOM, LIMITS, DT)
    assert np.allclose(q, [0.3, -0.2, 0.1]) and why == []


@pytest.mark.parametrize(
    ("gap", "expected"), [(0.30, 1.0), (0.25, 1.0), (0.185, 0.5), (0.12, 0.0), (0.05, 0.0)]
)
def test_towards_a_joint_limit_slows_then_stops(gap: float, expected: float) -> None:
    theta = np.array([LIMITS.joint_limits[1] - gap, 0.3, 0.3])
    q, why = limit_command([0.5, 0.0, 0.0], [0.5, 0.0, 0.0], theta, GEOM, LIMITS, DT)
    assert q[0] == pytest.approx(0.5 * expected, abs=1e-9)
    assert bool(why) == (expected < 1.0)
    # moving away from the limit is never slowed
    away, _ = limit_command([-0.5, 0.0, 0.0], [-0.5, 0.0, 0.0], theta, GEOM, LIMITS, DT)
    assert away[0] == pytest.approx(-0.5)


def test_near_a_singularity_only_motion_away_is_allowed() -> None:
    p = np.array([200.0, 0.0, -180.0])  # outside the box, near the workspace boundary
    theta = inverse_kinematics(p, GEOM)
    cond = condition_number(theta, p, GEOM)
    assert cond > LIMITS.cond_stop
    wide = SafetyLimits(drive=DriveLimits(joint_limits=(-3.0, 3.0)))  # the singularity alone
    outwards = np.array([-1.0, 0.0, 0.0])  # joint 0 further up: worse conditioned
    q, why = limit_command(outwards, outwards, theta, GEOM, wide, DT)
    assert np.allclose(q, 0.0) and why == [f"near a singularity (condition number {cond:.1f})"]
    inwards = -outwards
    q, why = limit_command(inwards, inwards, theta, GEOM, wide, DT)
    assert np.allclose(q, inwards) and why == []


def test_speed_and_acceleration_limits() -> None:
    theta = inverse_kinematics([0.0, 0.0, -350.0], GEOM)
    q, why = limit_command([6.0, 0.0, 0.0], [3.0, 0.0, 0.0], theta, GEOM, LIMITS, DT)
    assert q[0] == pytest.approx(3.0) and "speed limit" in why
    # from rest, a 3 rad/s request reaches at most a·dt in one cycle, in its direction
    q, why = limit_command([3.0, -1.5, 0.0], [0.0, 0.0, 0.0], theta, GEOM, LIMITS, DT)
    assert np.max(np.abs(q)) == pytest.approx(LIMITS.max_joint_accel * DT)
    assert q[1] == pytest.approx(-0.5 * q[0]) and "acceleration limit" in why


def test_bad_limits_are_refused() -> None:
    with pytest.raises(ValueError):
        SafetyLimits(limit_stop_margin=0.3, limit_slow_margin=0.2)
    with pytest.raises(ValueError):
        SafetyLimits(cond_slow=10.0, cond_stop=5.0)
    with pytest.raises(ValueError):
        DriveLimits(max_joint_accel=float("nan"))
    with pytest.raises(ValueError):
        DriveLimits(joint_limits=(1.0, -1.0))
    with pytest.raises(ValueError):
        SafetyLimits(drive=3.0)  # type: ignore[arg-type]


def test_the_filter_reads_the_drive_limits() -> None:
    drive = DriveLimits(max_joint_speed=1.5, max_joint_accel=12.0, joint_limits=(-1.0, 1.5))
    limits = SafetyLimits(drive=drive)
    assert (limits.max_joint_speed, limits.max_joint_accel) == (1.5, 12.0)
    assert limits.joint_limits == (-1.0, 1.5)
