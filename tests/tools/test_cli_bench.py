"""``csm-console bench --quick``: runs the real protocol end to end and writes the JSON
report in the documented schema."""

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from csm_console.controller.study.bench import report_json
from csm_console.tools.cli import main

PATHS = {"circle", "square"}
# the first test includes the module's quick bench of three controllers (≈ 1 min alone
# on 2 cores; several times that when the machine is shared)
pytestmark = pytest.mark.timeout(600)


def _number(x):
    return isinstance(x, int | float) and math.isfinite(x)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    code = main(
        [
            "bench",
            "--quick",
            "--seed",
            "0",
            "--json",
            str(out / "r.json"),
            "--md",
            str(out / "r.md"),
            "--figures",
            str(out / "fig"),
            "--trials",
            str(out / "trials.parquet"),
        ]
    )
    assert code == 0
    return json.loads((out / "r.json").read_text()), (out / "r.md").read_text(), out


def test_report_matches_the_schema(report):
    doc, _, _ = report
    assert doc["profile"] == "paper" and doc["seed"] == 0 and _number(doc["wall_s"])
    ol = doc["robot"]["open_loop_error_mm"]
    assert 2.0 <= ol["mean"] <= 5.0 and ol["max"] >= ol["mean"]
    assert set(doc["controllers"]) == {"paper", "improved", "kinematic"}
    for name, block in doc["controllers"].items():
        static = block["static"]
        for key in ("mean_mm", "max_mm", "min_mm", "std_mm", "duration_s"):
            assert _number(static[key]), (name, key)
        assert static["min_mm"] <= static["mean_mm"] <= static["max_mm"]
        for speed in ("70", "120"):
            cell = block["conveyor"][speed]["3.1"]
            assert _number(cell["kf"]) and _number(cell["no_kf"]), (name, speed)
        assert set(block["freehand"]) == PATHS
        for path in PATHS:
            assert _number(block["freehand"][path]["rms_mm"])
            assert _number(block["freehand"][path]["final_mm"])
        cycle = block["cycle_ms"]
        assert _number(cycle["median"]) and _number(cycle["p99"])
        # the split: finding the markers, and the rest of the cycle (filter, law, planner)
        assert 0 < cycle["detect_median"] < cycle["median"], name
        assert 0 < cycle["rest_median"] < cycle["median"] <= cycle["p99"], name
        assert cycle["rest_p99"] >= cycle["rest_median"], name
    assert "own" in doc["controllers"]["improved"]["conveyor"]["70"]


def test_improved_beats_paper_in_the_same_run(report):
    doc, _, _ = report
    paper, improved = doc["controllers"]["paper"], doc["controllers"]["improved"]
    assert improved["static"]["mean_mm"] < paper["static"]["mean_mm"]
    for speed in ("70", "120"):
        assert improved["conveyor"][speed]["3.1"]["kf"] < paper["conveyor"][speed]["3.1"]["kf"]


def test_tables_and_figures_are_written(report):
    _, md, out = report
    assert "Table 1" in md and "Table 2" in md and "Table 3" in md
    assert "published" in md and "1.086" in md  # the paper's Table 1 mean beside ours
    assert "| controller | median | p99 | detection, median | the rest, median / p99 |" in md
    figures = sorted(p.name for p in (out / "fig").iterdir())
    assert "fig6_static_paper.png" in figures and "fig8_freehand_improved.png" in figures


def test_bad_options_fail_cleanly(capsys, tmp_path):
    assert main(["bench", "--controllers", "paper,magic"]) == 2
    assert "unknown controller" in capsys.readouterr().err
    rig = tmp_path / "rig.toml"
    rig.write_text("no_such_key = 1\n")
    assert main(["bench", "--quick", "--rig", str(rig)]) == 2
    assert "unknown rig parameter" in capsys.readouterr().err


def test_the_report_says_what_produced_it(report):
    doc, _, out = report
    prov = doc["provenance"]
    assert prov["command"][:3] == ["csm-console", "bench", "--quick"]
    commit = prov["git"]["commit"]
    assert commit == "not a git checkout" or len(commit) == 40
    assert prov["packages"]["numpy"] == np.__version__ and prov["packages"]["csm-console"]
    assert prov["python"]["version"].count(".") == 2 and prov["platform"]["system"]
    assert doc["rig_overrides"] == {}
    assert doc["rig"]["period_s"] == 0.048 and doc["rig"]["dynamics"]["max_accel"] > 0
    # strict JSON: Python's own parser refuses NaN when asked to
    json.loads((out / "r.json").read_text(), parse_constant=_refuse)


def _refuse(name):
    raise AssertionError(f"{name} in the report")


def test_every_trial_is_written_as_parquet(report):
    doc, _, out = report
    table = pq.read_table(out / "trials.parquet")
    trials = table.column("trial").to_pylist()
    n_trials = len(set(trials))
    assert n_trials >= 3 * 6  # each controller: 2 static, 2+ conveyor, 2 freehand
    assert set(table.column("controller").to_pylist()) == {"paper", "improved", "kinematic"}
    for column in ("t_s", "true_err_mm", "qdot0_rad_s", "e1_v_px", "state", "metric_rms_mm"):
        assert column in table.column_names
    meta = json.loads(table.schema.metadata[b"csm_bench_report"])
    assert meta["provenance"] == doc["provenance"]


def test_nan_is_written_as_null() -> None:
    text = report_json({"a": math.nan, "b": [1.0, math.inf], "c": np.float64("nan"), "d": 2})
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": None, "d": 2}
    assert "NaN" not in text and "Infinity" not in text


def test_rig_overrides_are_in_the_report(tmp_path):
    rig = tmp_path / "rig.toml"
    rig.write_text("[sim.dynamics]\nmax_accel = 10.0\n")
    code = main(
        ["bench", "--quick", "--controllers", "paper", "--rig", str(rig)]
        + ["--json", str(tmp_path / "r.json")]
    )
    assert code == 0
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["rig_overrides"] == {"dynamics": {"max_accel": 10.0}}
    assert doc["rig"]["dynamics"]["max_accel"] == 10.0
    assert "--rig" in doc["provenance"]["command"]
