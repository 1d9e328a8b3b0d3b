"""``csm-console sweep``: a bad spec exits non-zero naming the key before any work; a
dry run prints the counts and the estimate only; the example specs in docs/ are valid."""

from pathlib import Path

import pytest

from csm_console.tools.cli import main
from csm_console.tools.sweep.spec import load_sweep_spec

GOOD = """
name = "ok"
[seeds]
trial = {start = 0, stop = 2}
[rig.values]
camera_latency_s = [0.0, 0.024]
dynamics.max_speed = {start = 1.0, stop = 3.0, step = 1.0}
[[controllers]]
name = "paper"
gain = {start = 2.3, stop = 3.1, num = 3}
kalman = [true, false]
[[controllers]]
name = "improved"
overrides = { feedforward_lead_s = [0.0, 0.07], law.jacobian_mode = "exact" }
[protocols.static]
targets = 3
[protocols.conveyor]
speeds = [70, 120]
[protocols.freehand]
paths = ["circle"]
"""

BAD = [
    ("nmae = 'x'", "nmae", "Extra inputs"),
    ("[protocols.conveyor]\nsped = [1]", "protocols.conveyor.sped", "Extra inputs"),
    ("[[controllers]]\nname = 'paper'\nkalman = [true]\ngainn = 2", "controllers[1].gainn", ""),
    ("[[controllers]]\nname = 'best'", "controllers[1].name", "'paper', 'improved'"),
    ("[[controllers]]\nname = 'paper'\nlabel = 'p2'\ngain = nan", "controllers[1].gain", "nan"),
    (
        "[[controllers]]\nname = 'paper'\nlabel = 'p2'\ngain = []",
        "controllers[1].gain",
        "at least 1",
    ),
    (
        "[[controllers]]\nname = 'paper'\nlabel = 'p2'\noverrides = { law.kk = 1.0 }",
        "law.kk",
        "unknown field",
    ),
    (
        "[[controllers]]\nname = 'paper'\nlabel = 'p2'\noverrides = { feedforward_lead_s = nan }",
        "feedforward_lead_s",
        "NaN",
    ),
    (
        "[[controllers]]\nname = 'paper'\nlabel = 'p2'\noverrides = { refit_px = [] }",
        "refit_px",
        "empty axis",
    ),
    ("[rig.values]\ncamera_latency_s = [0.0, nan]", "rig.values.camera_latency_s[1]", "NaN"),
    ("[rig.values]\ncamera_latncy_s = [0.0]", "camera_latncy_s", "unknown rig parameter"),
    ("[rig.values]\ndynamics.max_sped = [1.0]", "dynamics.max_sped", "unknown rig parameter"),
    ("[rig.values]\nperiod_s = [-1.0]", "rig.values.period_s", "period_s must be positive"),
    ("[seeds]\ntrial = []", "seeds.trial", "at least 1"),
]

BASE = """
[[controllers]]
name = "paper"
[protocols.static]
targets = 1
"""


def test_good_spec_crosses_every_axis(tmp_path):
    path = tmp_path / "ok.toml"
    path.write_text(GOOD)
    _, plan = load_sweep_spec(path)
    assert len(plan.rigs) == 2 * 3 and len(plan.trial_seeds) == 3
    assert len(plan.controllers) == 3 * 2 + 2
    assert [c.label for c in plan.cells] == [
        "target 0", "target 1", "target 2", "70 mm/s", "120 mm/s", "circle"
    ]  # fmt: skip
    assert {c.gain for c in plan.controllers if c.base == "paper"} == {2.3, 2.7, 3.1}
    assert plan.rigs[-1].config.dynamics.max_speed == 3.0
    assert plan.n_trials == 6 * 8 * 6 * 3


@pytest.mark.parametrize(("extra", "key", "why"), BAD, ids=[b[1] for b in BAD])
def test_bad_spec_exits_naming_the_key_before_any_work(tmp_path, capsys, extra, key, why):
    # a table header in `extra` must come after the base's top-level keys
    text = extra + "\n" + BASE if extra.startswith("nmae") else BASE + "\n" + extra
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "ds"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert key in err and why in err, err
    assert not out.exists()


def test_dry_run_prints_counts_and_estimate_only(tmp_path, capsys):
    path = tmp_path / "ok.toml"
    path.write_text(GOOD)
    out = tmp_path / "ds"
    assert main(["sweep", str(path), "--out", str(out), "--dry-run", "--workers", "2"]) == 0
    text = capsys.readouterr().out
    assert "864 trials" in text and "estimate:" in text and "on 2 workers" in text
    assert not out.exists()


@pytest.mark.parametrize(
    "path", sorted((Path(__file__).parents[3] / "docs" / "sweeps").glob("*.toml")), ids=str
)
def test_example_specs_are_valid(path):
    _, plan = load_sweep_spec(path)
    assert plan.n_trials > 0
