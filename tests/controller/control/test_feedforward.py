"""The target's acceleration as improved feeds it forward, and the planner's limits for
a target whose motion is still, unknown or known to move."""

from __future__ import annotations

import math

import numpy as np
import pytest

from csm_console.controller.control.controllers import trusted_acceleration
from csm_console.controller.control.intercept import JointLimits
from csm_console.controller.control.plan_blend import STILL_RELEASE_FRAMES, PlanBlend
from csm_console.controller.control.tracking import TrackedTarget
from csm_console.controller.math.camera_space import csm_jacobian


def _two_cameras() -> list[np.ndarray]:
    """Two cameras 30° apart, 800 mm in front of a platform 400 mm below the base:
    they see x and z well and y, their depth, several times worse."""
    views = []
    for angle in (-15.0, 15.0):
        a = math.radians(angle)
        R = np.array(
            [[math.cos(a), math.sin(a), 0.0], [0.0, 0.0, -1.0], [-math.sin(a), math.cos(a), 0.0]]
        )
        t = np.array([0.0, -400.0, 800.0])
        K = np.array([[1200.0, 0.0, 320.0], [0.0, 1200.0, 240.0], [0.0, 0.0, 1.0]])
        views.append(K @ np.hstack([R, t[:, None]]))
    return views


def test_acceleration_noise_is_shrunk_along_the_axis_the_cameras_see_worst() -> None:
    Ps = _two_cameras()
    J = csm_jacobian(Ps, np.array([0.0, 0.0, -400.0]))
    J_pinv = np.linalg.pinv(J)
    sigma = np.full(4, 40.0)  # px/s² per image coordinate
    cov = (J_pinv * sigma**2) @ J_pinv.T
    lam, U = np.linalg.eigh(cov)
    worst = U[:, -1]  # the depth axis: the largest spread
    assert lam[-1] > 4 * lam[0]
    # a 1.5σ noise along the depth axis is fed forward in part, a 0.9σ one not at all
    for k, kept in ((1.5, True), (0.9, False)):
        a_img = J @ (k * math.sqrt(lam[-1]) * worst)
        a_x = J_pinv @ trusted_acceleration(a_img, sigma, J, shrink=True)
        expected = max(0.0, 1.0 - 1.0 / k**2)  # (F2): the positive-part gain
        assert np.linalg.norm(a_x) == pytest.approx(expected * k * math.sqrt(lam[-1]), rel=1e-6)
        assert (np.linalg.norm(a_x) > 0) == kept
    # a hand's turn, 20σ along the best-seen axis, goes through almost whole
    a_img = J @ (20 * math.sqrt(lam[0]) * U[:, 0])
    out = J_pinv @ trusted_acceleration(a_img, sigma, J, shrink=True)
    assert np.linalg.norm(out) == pytest.approx(20 * math.sqrt(lam[0]) * (1 - 1 / 400), rel=1e-6)
    # the image's part no 3D motion explains is not fed forward; without shrink or a
    # spread, the acceleration goes through as it is
    residual = np.linalg.svd(J)[0][:, 3]
    assert np.allclose(trusted_acceleration(1e3 * residual, sigma, J, shrink=True), 0.0, atol=1e-9)
    assert trusted_acceleration(a_img, sigma, J, shrink=False) is a_img
    assert trusted_acceleration(a_img, None, J, shrink=True) is a_img


def _target(moving: float, known: bool = True) -> TrackedTarget:
    z = np.zeros(4)
    return TrackedTarget(z, z, z, moving=moving, motion_known=known)


def test_the_planner_brakes_gently_until_the_motion_test_has_decided() -> None:
    full = JointLimits(2.0, 30.0, 600.0)
    still = JointLimits(2.0, 4.0, 80.0)
    blend = PlanBlend(None, full, still, (2.0, 20.0), servo=None, period_s=0.048)  # type: ignore[arg-type]
    blend.reset()
    # not yet known: the drives' whole acceleration, a still target's braking
    blend.follow_stillness(_target(1.0, known=False))
    assert blend._limits() == JointLimits(2.0, 30.0, 600.0, brake_accel=4.0)
    # the first decision holds at once either way
    blend.follow_stillness(_target(1.0))
    assert blend._limits() == full
    blend.reset()
    blend.follow_stillness(_target(0.0))
    assert blend._limits() == still
    # after it, a moment's motion does not swap the limits; a motion that lasts does
    for _ in range(STILL_RELEASE_FRAMES - 1):
        blend.follow_stillness(_target(1.0))
    assert blend._limits() == still
    blend.follow_stillness(_target(1.0))
    assert blend._limits() == full
    # a target lost for a frame changes nothing
    blend.follow_stillness(None)
    assert blend._limits() == full
