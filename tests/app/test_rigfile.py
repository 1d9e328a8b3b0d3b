"""Rig files: the shipped examples parse, and bad ones are refused with the key named."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from csm_console.app.rigfile import load_rig_file
from csm_console.app.rigs import sim_world_config
from csm_console.app.settings import Settings
from csm_console.controller.study.experiments import profile_config, with_overrides

DOCS = Path(__file__).resolve().parents[2] / "docs"


def test_the_shipped_rig_files_are_valid() -> None:
    real = load_rig_file(DOCS / "rig-real.toml")
    assert real.rig.kind == "hardware" and [c.id for c in real.cameras] == ["left", "right"]
    assert real.robot.port == "/dev/ttyUSB0" and real.geometry.L2 == 400.0
    emulator = load_rig_file(DOCS / "rig-emulator.toml")
    assert emulator.rig.kind == "emulator" and emulator.sim["robot_seed"] == 0
    avr = load_rig_file(DOCS / "rig-avr.toml")
    assert avr.rig.kind == "emulator" and avr.robot.kind == "avr"
    assert avr.robot.endstop_angles_rad == (1.70, 1.70, 1.70)  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[rig]\nkind = "mars"\n', "kind"),
        ('[rig]\nkind = "hardware"\n', "port"),
        ('[rig]\nkind = "hardware"\n[robot]\nport = "/dev/ttyUSB0"\n', "two [[cameras]]"),
        ("[geometry]\nL1 = nan\n", "L1"),
        ("[geometry]\nL1 = -3\n", "L1"),
        ("[robot]\nlink_timeout_s = inf\n", "link_timeout_s"),
        ('[rig]\nid = "../x"\n', "id"),
        ("[unknown]\nx = 1\n", "unknown"),
        ('[[cameras]]\nid = "a"\nsource = 0\n', "hardware"),
        ("not toml ][", "cannot read"),
        ("[sim.dynamics]\nmax_speed = nan\n", "sim.dynamics.max_speed"),
        ("[dynamics]\nmax_speed = 2.0\n", "go under [sim]"),
        ("[robot]\nendstop_angles_rad = [1.7, 1.8, 1.7]\n", "endstop_angles_rad"),
        ("[robot]\nendstop_angles_rad = [1.7, nan, 1.7]\n", "endstop_angles_rad"),
        ('[robot]\nkind = "avr"\nwatchdog_s = 0.2\n', "watchdog_s"),
    ],
)
def test_bad_rig_files(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=None) as info:
        load_rig_file(path)
    assert message in str(info.value)


def _world(path: Path):
    profile, _, overrides = load_rig_file(path).world_overrides()
    return with_overrides(profile_config(profile or "paper"), overrides)


def test_the_documented_sim_table_is_a_rig_file(tmp_path: Path) -> None:
    """docs/rig-files.md's [sim] example is a real rig file."""
    text = (DOCS / "rig-files.md").read_text()
    start = text.index("```toml") + len("```toml")
    path = tmp_path / "rig.toml"
    path.write_text(text[start : text.index("```", start)])
    config = _world(path)
    assert tuple(config.home()) == (120.0, 0.0, -225.0)
    assert config.dynamics.tau_s == 0.040 and config.render.ring_level == 150.0


@pytest.mark.parametrize(
    "path", sorted((DOCS / "rig-variants").glob("*.toml")), ids=lambda p: p.stem
)
def test_documented_rig_variants_apply(path: Path) -> None:
    """docs/honest-rig.md's variants are rig files: each one changes the default world."""
    assert _world(path) != profile_config("paper")


def test_console_and_bench_read_one_world(tmp_path: Path) -> None:
    """The console's simulated world and the bench's are the same for one file:
    [sim] keys, [geometry] over the nominal model, [markers], [rig] period."""
    path = tmp_path / "rig.toml"
    path.write_text(
        "[rig]\nperiod_s = 0.04\n[geometry]\nL2 = 410.0\n[markers]\ndisc_diameter_mm = 9.0\n"
        '[sim]\nprofile = "fast"\nrobot_seed = 4\nk1 = 0.0\n[sim.dynamics]\ntau_s = 0.05\n'
    )
    bench = _world(path)
    console, seed, profile = sim_world_config(
        load_rig_file(path),
        Settings(rig_file=path, _env_file=None),  # type: ignore[call-arg]
    )
    assert console == bench and (seed, profile) == (4, "fast")
    assert bench.period_s == 0.04 and bench.nominal.L2 == 410.0 and bench.k1 == 0.0
    assert bench.disc.outer_diameter_mm == 9.0 and bench.dynamics.tau_s == 0.05
    # what it leaves alone is the profile's
    fast = profile_config("fast")
    assert bench.nominal.L1 == fast.nominal.L1 and bench.ring == fast.ring
    assert tomllib.loads(path.read_text())["sim"]["robot_seed"] == 4


def test_the_console_refuses_a_world_it_cannot_run(capsys: pytest.CaptureFixture[str]) -> None:
    """docs/rig-mujoco.toml selects the MuJoCo world, which the bench runs and the console
    does not: `serve` says so and exits 2 (it ran the project's own world in its place),
    and build_rig refuses it too, whoever calls it."""
    from csm_console.app.rigs import build_rig
    from csm_console.tools.cli import main

    rig = Path(__file__).parents[2] / "docs" / "rig-mujoco.toml"
    assert main(["serve", "--rig", str(rig), "--port", "8765"]) == 2
    assert "engine = 'mujoco'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="bench"):
        build_rig(Settings(rig_file=rig, _env_file=None))  # type: ignore[call-arg]
