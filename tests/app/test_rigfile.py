"""Rig files: the shipped examples parse, and bad ones are refused with the key named."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.rigfile import load_rig_file

DOCS = Path(__file__).resolve().parents[2] / "docs"


def test_the_shipped_rig_files_are_valid() -> None:
    real = load_rig_file(DOCS / "rig-real.toml")
    assert real.rig.kind == "hardware" and [c.id for c in real.cameras] == ["left", "right"]
    assert real.robot.port == "/dev/ttyUSB0" and real.geometry.L2 == 400.0
    emulator = load_rig_file(DOCS / "rig-emulator.toml")
    assert emulator.rig.kind == "emulator" and emulator.sim["robot_seed"] == 0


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
    ],
)
def test_bad_rig_files(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=None) as info:
        load_rig_file(path)
    assert message in str(info.value)
