"""``csm-console draw-rigs``: rig files drawn within the robustness ranges."""

from __future__ import annotations

from pathlib import Path

from app.cli import main
from app.rigfile import load_rig_file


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
