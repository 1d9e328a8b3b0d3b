"""``csm-console draw-rigs``: rig files drawn within the robustness ranges."""

from __future__ import annotations

from pathlib import Path

from csm_console.app.rigfile import load_rig_file
from csm_console.tools.cli import main


def test_draw_rigs_writes_loadable_files_and_never_overwrites(tmp_path: Path, capsys) -> None:
    out = tmp_path / "rigs"
    assert main(["draw-rigs", "--seed", "5", "--count", "3", "--out", str(out)]) == 0
    files = sorted(out.glob("drawn-*.toml"))
    assert [f.name for f in files] == ["drawn-1.toml", "drawn-2.toml", "drawn-3.toml"]
    first = [f.read_text() for f in files]
    assert len(set(first)) == 3 and "--seed 5, draw 1 of 3" in first[0]
    for f in files:
        load_rig_file(f)
    # the same seed draws the same rigs
    again = tmp_path / "again"
    assert main(["draw-rigs", "--seed", "5", "--count", "3", "--out", str(again)]) == 0
    assert [f.read_text() for f in sorted(again.glob("*.toml"))] == first
    capsys.readouterr()
    # bad input: a clear error, and nothing changes
    assert main(["draw-rigs", "--seed", "6", "--count", "3", "--out", str(out)]) == 2
    assert "would overwrite" in capsys.readouterr().err
    assert [f.read_text() for f in files] == first
    assert main(["draw-rigs", "--seed", "6", "--count", "0", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()


def test_a_sweeps_drawn_rigs_are_the_ones_draw_rigs_writes(tmp_path: Path) -> None:
    """``[rig] drawn = {seed, count}`` in a sweep spec draws the same rigs as
    ``csm-console draw-rigs`` with that seed writes, labelled drawn-1 … drawn-N."""
    from csm_console.controller.study.experiments import profile_config, with_overrides
    from csm_console.tools.sweep.spec import load_sweep_spec

    spec = tmp_path / "drawn.toml"
    spec.write_text(
        'name = "d"\n[rig]\ndrawn = { seed = 5, count = 3 }\n'
        '[[controllers]]\nname = "paper"\n[protocols.static]\ntargets = 1\n'
    )
    _, plan = load_sweep_spec(spec)
    assert [r.label for r in plan.rigs] == ["drawn-1", "drawn-2", "drawn-3"]
    out = tmp_path / "rigs"
    assert main(["draw-rigs", "--seed", "5", "--count", "3", "--out", str(out)]) == 0
    for rig in plan.rigs:
        _, _, overrides = load_rig_file(out / f"{rig.label}.toml").world_overrides()
        assert rig.config == with_overrides(profile_config("paper"), overrides)


def test_draw_rigs_narrows_the_read_noise_and_focal_ranges(tmp_path, capsys):
    import tomllib

    out = tmp_path / "noisy"
    args = ["draw-rigs", "--seed", "3", "--count", "4", "--out", str(out)]
    assert main([*args, "--read-noise", "3,5", "--focal-px", "1200,1400"]) == 0
    for path in sorted(out.glob("drawn-*.toml")):
        sim = tomllib.loads(path.read_text())["sim"]
        assert 3.0 <= sim["render"]["read_noise"] <= 5.0
        assert 1200.0 <= sim["focal_px"] <= 1400.0
        assert "--read-noise 3,5 --focal-px 1200,1400" in path.read_text().splitlines()[0]
    capsys.readouterr()
    for bad in (["--read-noise", "0.5,3"], ["--focal-px", "1400,1300"], ["--read-noise", "x"]):
        assert main([*args[:-1], str(tmp_path / "bad"), *bad]) == 2
        assert "--" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()  # bad input writes nothing
