"""The saved pre-plans of a rig (csm_console.app.runtime.preplans), without a runtime."""

from __future__ import annotations

import dataclasses
from datetime import UTC, datetime
from pathlib import Path

import pytest

from csm_console.app.runtime.preplans import PreplanStore
from csm_console.controller.math.validation import InputError


def test_save_list_load_and_refusals(tmp_path: Path, sim_rig_and_preplan) -> None:
    samples = dataclasses.replace(sim_rig_and_preplan[2], rig_id="rig-a")
    cams = tuple(samples.camera_ids)
    store = PreplanStore(tmp_path / "preplans", "rig-a", cams)
    assert store.names() == []
    old = store.save(samples, datetime(2026, 1, 1, tzinfo=UTC))
    new = store.save(samples, datetime(2026, 2, 1, tzinfo=UTC))
    assert store.names() == [new, old] == ["rig-a-20260201T000000.json", old]
    assert len(store.load(new).X) == len(samples.X)
    other = PreplanStore(tmp_path / "preplans", "rig-b", cams)
    assert other.names() == []  # another rig's files are not listed
    for bad in ("../x.json", "rig-b-1.json", old.replace(".json", "")):
        with pytest.raises(InputError):
            store.load(bad)
    (tmp_path / "preplans" / "rig-a-20270101T000000.json").write_text("{not json")
    with pytest.raises(InputError, match="cannot be used"):
        store.load("rig-a-20270101T000000.json")


def test_a_rig_whose_id_extends_this_ones_keeps_its_files(
    data_dir: Path, sim_rig_and_preplan
) -> None:
    """The default rig (``sim-paper-seed0``) beside the three-camera one
    (``sim-paper-seed0-3cams``) in one data folder: the start-up autoload and "Load
    saved" take this rig's newest pre-plan, never the other rig's newer one (which they
    took, then refused)."""
    from csm_console.app.runtime import Runtime
    from tests.app.conftest import RIG_ID, console_settings, save_preplan

    folder = data_dir / "preplans"
    (own,) = [f.name for f in folder.iterdir()]
    newer = dataclasses.replace(sim_rig_and_preplan[2], rig_id=f"{RIG_ID}-3cams")
    newer.save(folder / f"{RIG_ID}-3cams-20261225T010000.json")
    save_preplan(data_dir, sim_rig_and_preplan[2], "sim-paper-seed1")  # another robot
    assert PreplanStore(folder, RIG_ID, tuple(newer.camera_ids)).names() == [own]
    rt = Runtime(console_settings(data_dir))
    try:
        assert rt.samples is not None and rt.preplan.name == own
        assert rt.preplan.saved() == [own]
        assert rt.preplan.load(None) == own
    finally:
        rt.close()


def test_a_copy_with_a_suffix_is_still_this_rigs(tmp_path: Path, sim_rig_and_preplan) -> None:
    samples = dataclasses.replace(sim_rig_and_preplan[2], rig_id="rig-a")
    store = PreplanStore(tmp_path, "rig-a", tuple(samples.camera_ids))
    samples.save(tmp_path / "rig-a-20260101T000000-old.json")
    samples.save(tmp_path / "rig-a-x-20260101T000000.json")  # rig "rig-a-x"'s
    assert store.names() == ["rig-a-20260101T000000-old.json"]
