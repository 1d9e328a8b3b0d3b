"""Shared test configuration: hypothesis profiles (CI runs more examples, no deadlines
on these noisy 2-core machines)."""

import os

from hypothesis import HealthCheck, settings

settings.register_profile("dev", max_examples=100, deadline=None)
settings.register_profile(
    "ci",
    max_examples=300,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("ci" if os.environ.get("CI") == "true" else "dev")


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def sim_rig_and_preplan():
    """The default rig, the robot drawn with seed 0 and its pre-plan, executed once per
    test session on the simulated robot (about 10 s)."""
    from csm_console.controller.sim.rig import SimRig
    from csm_console.controller.study.experiments import profile_config, run_preplan

    config = profile_config("paper")
    robot = SimRig.draw_robot(config, 0)
    samples, _ = run_preplan(config, robot, 0, rig_id="sim-seed0")
    return config, robot, samples
