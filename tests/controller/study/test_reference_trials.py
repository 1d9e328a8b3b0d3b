"""Reference trials: each cycle's command and error, to the last bit.

A refactoring must not change what the robot does. These trials (paper and improved; a
static target, the conveyor at 70 and 120 mm/s and a freehand path, on the default rig
with seed 0) are run under the virtual clock and each one's q̇ and error streams are
compared with the digests in ``data/reference_trials.json``.

The digests are of the raw float64 bytes, so they hold on the machine and the pinned
packages they were written with (the file records both). Where either differs, the
floating-point results may differ in the last bits for reasons outside this code
(another SIMD path, another BLAS); there the streams are compared with the summary
figures the file also keeps, to 1e-9 relative.

Regenerate, only for a change that is meant to change behaviour, with
``CSM_WRITE_REFERENCE=1 pytest tests/controller/study/test_reference_trials.py``.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
from pathlib import Path

import numpy as np
import pytest

from csm_console.controller.study.experiments import run_trial
from csm_console.controller.study.trials import OWN, TrialSpec

DATA = Path(__file__).parent / "data" / "reference_trials.json"

SPECS = {
    f"{name} {kind}": spec
    for name in ("paper", "improved")
    for kind, spec in {
        "static": TrialSpec(
            name, "static", 11, 2.3, "2.3" if name == "paper" else OWN, target=(20.0, -15.0, -330.0)
        ),
        "conveyor 70": TrialSpec(name, "conveyor", 12, 3.1, "3.1", speed=70.0),
        "conveyor 120": TrialSpec(
            name, "conveyor", 13, 3.1, "3.1" if name == "paper" else OWN, speed=120.0
        ),
        "freehand zigzag": TrialSpec(
            name, "freehand", 14, 2.7, "2.7" if name == "paper" else OWN, path="zig_zag"
        ),
    }.items()
}


def _environment() -> dict[str, str]:
    import scipy

    return {
        "machine": platform.machine(),
        "processor": _cpu_model(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
    }


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype=np.float64).tobytes()).hexdigest()


def _record(result) -> dict[str, object]:  # type: ignore[no-untyped-def]
    streams = {"q_dot": result.q_dot, "e_vec": result.e_vec, "true_err_mm": result.true_err_mm}
    out: dict[str, object] = {"cycles": len(result.t)}
    for key, a in streams.items():
        finite = np.where(np.isfinite(a), a, 0.0)
        out[key] = {
            "sha256": _digest(a),
            "sum": float(np.sum(finite)),
            "sum_abs": float(np.sum(np.abs(finite))),
            "last": [float(x) for x in np.ravel(a[-1])],
        }
    return out


@pytest.fixture(scope="module")
def reference(sim_rig_and_preplan):  # type: ignore[no-untyped-def]
    config, robot, samples = sim_rig_and_preplan
    return {name: _record(run_trial(spec, config, robot, samples)) for name, spec in SPECS.items()}


@pytest.mark.timeout(600)
def test_reference_trials_are_unchanged(reference) -> None:  # type: ignore[no-untyped-def]
    if os.environ.get("CSM_WRITE_REFERENCE") == "1":
        DATA.write_text(
            json.dumps({"environment": _environment(), "trials": reference}, indent=1) + "\n"
        )
    saved = json.loads(DATA.read_text())
    assert set(saved["trials"]) == set(reference)
    exact = saved["environment"] == _environment()
    for name, want in saved["trials"].items():
        got = reference[name]
        assert got["cycles"] == want["cycles"], name
        for key in ("q_dot", "e_vec", "true_err_mm"):
            if exact:
                assert got[key]["sha256"] == want[key]["sha256"], f"{name}: {key} changed"
            else:
                for figure in ("sum", "sum_abs", "last"):
                    np.testing.assert_allclose(
                        got[key][figure],
                        want[key][figure],
                        rtol=1e-9,
                        atol=1e-12,
                        err_msg=f"{name}: {key} {figure}",
                    )
