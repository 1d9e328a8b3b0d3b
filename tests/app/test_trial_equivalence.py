"""One trial model: the same trial spec run by the bench (``run_trial``) and by the
console's runtime (virtual clock, on the calling thread) gives the same metrics.

The two runs are not bit-identical: the console's cameras carry their own image noise
(one noise stream for the console's whole life, not one per trial), its supervisor
filters every command, and it reaches the start pose through the nominal model (the
bench's robot is built at the true home). The tolerances below hold those apart."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from csm_console.app.runtime import Runtime
from csm_console.app.schemas import TrialRequest
from csm_console.controller.math.kinematics import forward_kinematics
from csm_console.controller.study.experiments import OWN, TrialSpec, run_trial, static_targets
from tests.app.conftest import console_settings

SEED = 7
AWAY_MM = np.array([-60.0, 50.0, -420.0])  # where an operator left the robot


def _cases(geom) -> list[tuple[str, dict, dict]]:
    target = tuple(float(v) for v in static_targets(geom, 1, 0)[0])
    return [
        ("static", {"target": target}, {"target_mm": target}),
        ("conveyor", {"speed": 120.0}, {"speed_mm_s": 120.0}),
        ("freehand", {"path": "circle"}, {"path": "circle"}),
    ]


def console_trial(data_dir: Path, controller: str, protocol: str, request: dict) -> dict:
    """One console trial under a virtual clock, started away from the start pose."""
    rt = Runtime(console_settings(data_dir, controller=controller, gain=2.3))
    try:
        rt.targets.set_point(AWAY_MM)
        rt.motion.start_tracking()
        rt.run_virtual(lambda: False, max_s=3.0)
        rt.motion.stop_tracking()
        rt.run_virtual(lambda: not rt.motion.ramping, max_s=2.0)
        assert rt.snapshot is not None
        away = forward_kinematics(rt.snapshot.theta, rt.geom)
        assert np.linalg.norm(away - rt.trials.start_pose()) > 30.0  # the trial must move home
        trial_id = rt.trials.start(TrialRequest(protocol=protocol, seed=SEED, **request))
        phases = []
        rt.add_listener(lambda s: phases.append(None if s.trial is None else s.trial.phase))
        rt.run_virtual(lambda: rt.trials.running is None)
        rt.store.flush()
        trial = rt.store.get_trial(trial_id)
        assert trial is not None and trial["status"] == "complete", trial
        assert phases[0] == "homing" and "running" in phases, phases[:3]
        metrics: dict = trial["metrics"]
        return metrics
    finally:
        rt.close()


@pytest.mark.parametrize("controller", ["improved", "paper"])
def test_console_trial_scores_like_the_bench(
    controller: str, data_dir: Path, sim_rig_and_preplan
) -> None:
    config, robot, samples = sim_rig_and_preplan
    for protocol, spec_kw, request in _cases(config.nominal):
        gain, key = (0.0, OWN) if controller == "improved" else (2.3, "2.3")
        spec = TrialSpec(controller, protocol, SEED, gain, key, **spec_kw)
        bench = run_trial(spec, config, robot, samples).metrics
        console = console_trial(data_dir, controller, protocol, request)
        print(f"\n{controller} {protocol}: bench {bench}\n  console {console}")
        if protocol == "static":
            assert console["completed"] == bench["completed"] == 1.0
            assert abs(console["duration_s"] - bench["duration_s"]) <= 3 * config.period_s
            assert abs(console["final_mm"] - bench["error_mm"]) < 0.2
        else:
            for key_ in ("rms_mm", "vms_rms_mm"):
                assert math.isclose(console[key_], bench[key_], rel_tol=0.15, abs_tol=0.1), key_


# The rigs of more than two cameras: the three-camera rig file, and with a fourth camera
# above the two in front (one on the robot's left, the mirror of the third, would see
# the end-effector's disc edge on and lose it: every cycle "lost"). Each camera count
# has its own rig id (and pre-plan): the console takes the rig file, the bench the same
# file's world.
RIG_3CAMS = Path(__file__).resolve().parents[2] / "docs" / "rig-sim-3cams.toml"
FOURTH_CAMERA = (0.0, -1300.0, 900.0)
SEEDS_N = (7, 8, 9)  # the trial seeds of the N-camera comparison


def replace_cameras(config, n: int):
    """``config`` with its first ``n`` cameras only."""
    return dataclasses.replace(config, camera_offsets=config.camera_offsets[:n])


def _rig_file(tmp: Path, n_cameras: int) -> Path:
    if n_cameras == 3:
        return RIG_3CAMS
    text = RIG_3CAMS.read_text().replace(
        "  [1350.0, -300.0, 650.0],\n",
        "  [1350.0, -300.0, 650.0],\n  [" + ", ".join(map(str, FOURTH_CAMERA)) + "],\n",
    )
    path = tmp / "rig-sim-4cams.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("n_cameras", [3, 4])
def test_console_trial_scores_like_the_bench_with_more_cameras(
    n_cameras: int, tmp_path: Path
) -> None:
    """The console's trial path and the bench's on a rig of three or four cameras: the
    same pre-plan, the same conveyor trial at 120 mm/s, the same score; and no worse than
    the bench's with the rig's first two cameras alone (the console's trial is the
    operator's, the bench's the reference: a console that fused its cameras otherwise
    than the bench's trial model would part from it here)."""
    from csm_console.app.rigfile import load_rig_file
    from csm_console.app.rigs import sim_world_config
    from csm_console.app.settings import Settings
    from csm_console.controller.sim.rig import SimRig
    from csm_console.controller.study.experiments import run_preplan
    from tests.app.conftest import save_preplan

    rig_file = _rig_file(tmp_path, n_cameras)
    config, robot_seed, _ = sim_world_config(load_rig_file(rig_file), Settings(viser=False))
    assert len(config.camera_offsets) == n_cameras
    rig_id = f"sim-paper-seed{robot_seed}-{n_cameras}cams"
    robot = SimRig.draw_robot(config, robot_seed)
    samples, _ = run_preplan(config, robot, robot_seed + 1, rig_id=rig_id)
    data_dir = tmp_path / "data"
    save_preplan(data_dir, samples, rig_id)
    two = replace_cameras(config, 2)
    two_samples, _ = run_preplan(two, robot, robot_seed + 1, rig_id="two")
    scores: dict[str, list[float]] = {"bench": [], "console": [], "two": [], "vms": []}
    for seed in SEEDS_N:
        spec = TrialSpec("improved", "conveyor", seed, 0.0, OWN, speed=120.0)
        scores["bench"].append(run_trial(spec, config, robot, samples).metrics["rms_mm"])
        scores["two"].append(run_trial(spec, two, robot, two_samples).metrics["rms_mm"])
        rt = Runtime(console_settings(data_dir, rig_file=rig_file, controller="improved"))
        try:
            assert rt.n_cameras == n_cameras and rt.samples is not None
            request = TrialRequest(protocol="conveyor", seed=seed, speed_mm_s=120.0)
            trial_id = rt.trials.start(request)
            rt.run_virtual(lambda rt=rt: rt.trials.running is None)
            rt.store.flush()
            trial = rt.store.get_trial(trial_id)
        finally:
            rt.close()
        assert trial is not None and trial["status"] == "complete", trial
        scores["console"].append(trial["metrics"]["rms_mm"])
        scores["vms"].append(trial["metrics"]["vms_rms_mm"])
    mean = {k: sum(v) / len(v) for k, v in scores.items()}
    print(f"\n{n_cameras} cameras, seeds {SEEDS_N}: {scores}")
    # one trial's score moves with its image noise (the console's is its own stream):
    # the mean over the seeds is compared
    assert math.isclose(mean["console"], mean["bench"], rel_tol=0.15, abs_tol=0.1), mean
    assert math.isclose(mean["vms"], mean["console"], rel_tol=0.05, abs_tol=0.05), mean
    assert mean["console"] <= 1.2 * mean["two"] + 0.1, mean
