"""The supervisor (csm_console.app.runtime.supervisor) as a pure class: no runtime, no thread."""

from __future__ import annotations

import numpy as np

from csm_console.app.runtime.supervisor import Supervisor
from csm_console.app.snapshot import StopReason
from csm_console.controller.control.rig import Observation
from csm_console.controller.control.safety import SafetyLimits
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    forward_kinematics,
    inverse_kinematics,
)

PERIOD = 0.048
GEOM = DeltaGeometry()
THETA = inverse_kinematics(np.array([0.0, 0.0, -400.0]), GEOM)
P = forward_kinematics(THETA, GEOM)


def supervisor(decel: float = 20.0) -> Supervisor:
    return Supervisor(2, PERIOD, GEOM, SafetyLimits(), decel)


def obs(t: float, frame_times: tuple[float, float]) -> Observation:
    frames = tuple(np.full((4, 4), 255, np.uint8) for _ in frame_times)
    return Observation(t=t, frames=frames, frame_times=frame_times, encoders=THETA)


def test_commands_pass_within_the_limits_and_are_ramped_in() -> None:
    sup = supervisor()
    q, disable = sup.command(np.array([0.1, 0.0, 0.0]), THETA, P)
    assert not disable and np.all(np.abs(q) <= 0.1 + 1e-12)
    big, _ = sup.command(np.array([50.0, 0.0, 0.0]), THETA, P)  # beyond the limits
    assert np.max(np.abs(big)) <= SafetyLimits().max_joint_speed + 1e-9
    assert np.max(np.abs(big - q)) <= SafetyLimits().max_joint_accel * PERIOD + 1e-9
    assert sup.limited


def test_a_stop_ramps_to_rest_then_disables_and_stays_latched() -> None:
    sup = supervisor(decel=10.0)
    q = np.zeros(3)
    for _ in range(40):  # up to speed
        q, _ = sup.command(np.array([1.0, -1.0, 0.5]), THETA, P)
    sup.latch_stop(StopReason("operator", "2026-01-01T00:00:00+00:00"))
    sup.latch_stop(StopReason("lease_expired", "later"))  # the first cause stays
    assert sup.stop_reason is not None and sup.stop_reason.kind == "operator"
    speeds, disabled = [], []
    for _ in range(100):
        q, d = sup.command(np.array([1.0, -1.0, 0.5]), THETA, P)  # the controller insists
        speeds.append(float(np.max(np.abs(q))))
        disabled.append(d)
    assert np.all(np.diff(speeds) <= 1e-12)  # never speeds up
    assert np.all(-np.diff(speeds) <= 10.0 * PERIOD + 1e-9)  # within the stop deceleration
    assert speeds[-1] == 0.0 and disabled.count(True) == 1  # at rest, disabled once
    assert sup.stopped and not sup.ramping
    sup.clear()
    assert not sup.stopped and sup.stop_reason is None and sup.fault is None


def test_a_non_finite_command_is_a_fault_and_is_not_sent() -> None:
    sup = supervisor()
    q, _ = sup.command(np.array([np.nan, 0.0, 0.0]), THETA, P)
    assert np.all(q == 0) and sup.fault is not None
    sup.set_fault("second")
    assert sup.fault.startswith("the controller produced")  # the first fault stays


def test_old_and_duplicate_frames_are_blanked() -> None:
    sup = supervisor()
    first = sup.fresh(obs(1.0, (0.99, 0.99)))
    assert sup.stale == () and first.frames[0].max() == 255
    # camera 0 repeats its frame (a duplicate), camera 1's is older than two periods
    again = sup.fresh(obs(1.0 + PERIOD, (0.99, 1.0 + PERIOD - 3 * PERIOD)))
    assert sup.stale == (0, 1)
    assert again.frames[0].max() == 0 and again.frames[1].max() == 0
    assert sup.fresh_at == [1.0, 1.0]


def test_the_step_of_the_sent_command_and_the_acceleration_limit_are_reported() -> None:
    sup = supervisor()
    limit = SafetyLimits().max_joint_accel * PERIOD
    assert sup.step_limit_rad_s == limit
    sup.command(np.array([0.1, -0.05, 0.0]), THETA, P)
    assert sup.step_rad_s == 0.1 and not sup.accel_limited  # the largest joint's change
    sup.command(np.array([0.1, 0.05, 0.0]), THETA, P)
    assert abs(sup.step_rad_s - 0.1) < 1e-12 and not sup.accel_limited
    # a jump beyond the acceleration limit is cut to it, and says so
    big, _ = sup.command(np.array([2.5, 0.05, 0.0]), THETA, P)
    assert sup.accel_limited and "acceleration limit" in sup.limited
    assert abs(sup.step_rad_s - limit) < 1e-9  # the step that was sent, not the one asked
    sup.command(big, THETA, P)
    assert sup.step_rad_s == 0.0 and not sup.accel_limited
