"""The rig interfaces: which rig offers which capability, told by isinstance."""

from __future__ import annotations

import numpy as np

from csm_console.controller.control.rig import (
    CameraHealth,
    Closeable,
    DriveFaults,
    DriveLimits,
    Drives,
    HasDriveLimits,
    ReportsStatus,
    SimulatedWorld,
)
from csm_console.controller.sim.faults import FaultyRig
from csm_console.controller.sim.rig import RigConfig, SimRig
from csm_console.controller.sim.robot import JointDynamics


def _sim(config: RigConfig | None = None) -> SimRig:
    config = config or RigConfig()
    return SimRig(config, true_robot=SimRig.draw_robot(config, 0), noise_seed=1)


def test_the_simulated_rig_is_a_world_without_hardware() -> None:
    sim = _sim()
    assert isinstance(sim, SimulatedWorld) and isinstance(sim, HasDriveLimits)
    for capability in (CameraHealth, Drives, DriveFaults, Closeable, ReportsStatus):
        assert not isinstance(sim, capability)


def test_the_drive_limits_come_from_the_simulated_dynamics() -> None:
    dyn = JointDynamics(max_speed=1.7, max_accel=22.0, joint_limits=(-1.2, 1.6))
    sim = _sim(RigConfig(dynamics=dyn))
    assert sim.drive_limits == DriveLimits(1.7, 22.0, (-1.2, 1.6))


def test_a_faulty_rig_offers_its_own_health_not_the_world() -> None:
    sim = _sim()
    rig = FaultyRig(sim, lambda t: np.zeros((2, 2)))
    assert isinstance(rig, CameraHealth) and isinstance(rig, Closeable)
    assert not isinstance(rig, SimulatedWorld)  # the world is the wrapped rig
    assert rig.drive_limits == sim.drive_limits
    rig.faults.cameras_down.add(1)
    rig.advance_to(0.2)
    rig.capture(0.1)
    assert rig.camera_health() == (True, False)
