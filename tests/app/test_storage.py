"""Storage that fails loudly: the trial store and the disk monitor on a real 2 MB tmpfs
(the disk filling), and a read-only file system (mounted where root can, else chmod)."""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from csm_console.app.storage import DiskMonitor
from csm_console.app.store import SampleRow, StoreUnavailableError, TrialStore
from tests.app.conftest import wait_for


def _mount(folder: Path, options: str) -> None:
    """Mount a tmpfs with ``options`` on ``folder`` (skip the test if that cannot be done)."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root (the test runs as an ordinary user)")
    folder.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")


def _umount(folder: Path) -> None:
    subprocess.run(["umount", "-l", str(folder)], check=False)


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    """A real 2 MB file system (tmpfs), the size the disk-full repro used."""
    folder = tmp_path / "tiny"
    _mount(folder, "size=2m")
    try:
        yield folder
    finally:
        _umount(folder)


@contextmanager
def read_only(folder: Path) -> Iterator[Path]:
    """``folder``, empty, made so that nothing can be written into it: a read-only tmpfs
    mounted on it where root can, else chmod 555 (for an ordinary user)."""
    if os.geteuid() == 0:
        _mount(folder, "ro,size=1m")
        try:
            yield folder
        finally:
            _umount(folder)
        return
    folder.mkdir(parents=True, exist_ok=True)
    folder.chmod(0o555)
    try:
        yield folder
    finally:
        folder.chmod(0o755)


def sample(k: int) -> SampleRow:
    return SampleRow(
        k=k,
        t=0.048 * k,
        state="tracking",
        s=[100.0 + k, 200.0, 300.0, 400.0],
        s_star=[101.0, 201.0, 301.0, 401.0],
        e=[1.0, 1.0, 1.0, 1.0],
        q=[0.1, 0.2, 0.3],
        q_dot=[0.01, 0.02, 0.03],
        err_true_mm=0.5,
        err_vms_mm=0.6,
        captured_at=1_765_800_000.0 + 0.048 * k,
    )


def fill(folder: Path, leave_bytes: int) -> Path:
    """A ballast file that leaves about ``leave_bytes`` free on ``folder``'s disk."""
    ballast = folder / "ballast"
    free = os.statvfs(folder).f_bavail * os.statvfs(folder).f_frsize
    with ballast.open("wb") as fh:
        fh.write(b"\0" * max(0, free - leave_bytes))
    return ballast


def test_a_full_disk_fails_the_trial_loudly_and_the_store_recovers(tiny_disk: Path) -> None:
    """The repro of the issue on a real 2 MB disk: the writer died on "database or disk
    is full", the trial stayed "running", a later trial was never written and DELETE
    waited 10 s. Now the trial is marked failed (its row and the store's health say
    why), the writer survives, a trial is refused while the disk is full, and once
    space is freed the store takes writes again and the failed trial's end is written."""
    store = TrialStore(tiny_disk / "trials.sqlite3", commit_interval_s=0.05)
    try:
        tid = store.create_trial("static", {"seed": 1}, {"controller": "improved"}, "rig")
        store.flush()
        ballast = fill(tiny_disk, 64 * 1024)
        for k in range(3000):  # about 1.5 MB of rows: more than the disk holds
            store.append(tid, sample(k))
            if store.failure(tid):
                break
            if k % 50 == 0:
                time.sleep(0.06)  # a commit in between, as the loop's cycles give
        why = wait_for(lambda: store.failure(tid), 5.0)
        assert "full" in why
        health = store.health()
        assert not health.ok and "full" in (health.error or "")
        assert health.failed_writes >= 1
        assert store._writer.is_alive()  # the writer survived the failed commit
        trial = store.get_trial(tid)
        assert trial is not None and trial["status"] == "failed"
        assert "could be stored" in trial["message"] and "full" in trial["message"]
        store.finish(tid, "failed", {"final_mm": 1.0}, 2.0, "storage failed")
        # a probe row may still fit after the rollback: the free space is what refuses
        # the next trial (the console checks both before its 202)
        disk = DiskMonitor(tiny_disk, warn_free_mb=1.0, refuse_free_mb=0.25, recordings_cap_mb=1)
        assert disk.level == "refuse" and "free some space" in (disk.refusal() or "")
        t0 = time.monotonic()
        other = store.create_trial("static", {"seed": 3}, {"controller": "improved"}, "rig")
        store.finish(other, "cancelled", {}, 0.0)
        try:
            store.delete(other)  # an answer either way, never a 10 s wait on a dead writer
        except StoreUnavailableError as exc:
            assert "full" in str(exc)
        assert time.monotonic() - t0 < 3.5

        ballast.unlink()
        store.check()  # space again: the store takes writes
        assert store.health().ok
        store.flush()
        fresh = TrialStore(tiny_disk / "trials.sqlite3")  # what a restart would read
        try:
            row = fresh.get_trial(tid)
            assert row is not None and row["status"] == "failed"  # written after the recovery
            assert row["message"] == "storage failed"
        finally:
            fresh.close()
        second = store.create_trial("static", {"seed": 2}, {"controller": "improved"}, "rig")
        for k in range(20):
            store.append(second, sample(k))
        store.finish(second, "complete", {"final_mm": 0.1}, 1.0)
        store.flush()
        got = store.get_trial(second)
        assert got is not None and got["status"] == "complete" and got["n_samples"] == 20
        assert store.failure(second) is None
        assert store.delete(tid) is True
    finally:
        store.close()


def test_the_writer_is_started_again_if_it_ends(tmp_path: Path) -> None:
    store = TrialStore(tmp_path / "t.sqlite3")
    try:
        store._ops.put(None)  # the writer ends, as it would after a crash of its own
        store._writer.join(5.0)
        assert not store._writer.is_alive()
        tid = store.create_trial("static", {}, {}, "rig")
        store.flush()
        assert store.get_trial(tid) is not None
        assert store.health().writer_restarts == 1
    finally:
        store.close()


def test_the_disk_monitor_levels_and_growth(tiny_disk: Path) -> None:
    monitor = DiskMonitor(tiny_disk, warn_free_mb=1.5, refuse_free_mb=0.5, recordings_cap_mb=1.0)
    assert monitor.level == "ok" and monitor.refusal() is None
    assert monitor.status()["growth_mb_per_min"] is None  # one sample: no rate yet
    (tiny_disk / "recordings").mkdir()
    (tiny_disk / "recordings" / "a.mcap").write_bytes(b"\0" * 800_000)
    monitor.sample()
    assert monitor.level == "warning" and monitor.refusal() is None
    monitor._samples[0] = type(monitor.last)(monitor.last.t - 30.0, 2_000_000, 0, 0)
    (tiny_disk / "recordings" / "b.mcap").write_bytes(b"\0" * 800_000)
    monitor.sample()
    assert monitor.level == "refuse"
    why = monitor.refusal()
    assert why is not None and "refusal threshold of 0.5 MB" in why
    st = monitor.status()
    assert st["level"] == "refuse" and st["recordings_mb"] == pytest.approx(1.6, abs=0.01)
    assert st["growth_mb_per_min"] == pytest.approx(3.2, rel=0.05)  # 1.6 MB in 30 s
    assert st["minutes_to_refusal"] == 0.0 and st["minutes_to_recordings_cap"] == 0.0
    with pytest.raises(ValueError):
        DiskMonitor(tiny_disk, warn_free_mb=1.0, refuse_free_mb=2.0, recordings_cap_mb=1.0)


# --- the console on a full disk ---------------------------------------------------------
POINT_MM = [20.0, 30.0, -380.0]


def _start_current_trial(c, duration_s: float):
    assert c.post("/api/target", json={"point_mm": POINT_MM}).status_code == 200
    return c.post("/api/trials", json={"protocol": "current", "duration_s": duration_s})


def _ended(c, trial_id: int) -> dict:
    st = c.get("/api/status").json()
    last = st["last_trial"]
    return st if st["trial"] is None and last and last["id"] == trial_id else {}


def test_recordings_filling_the_disk_end_the_trial_failed_and_refuse_the_next(
    tiny_disk: Path, sim_rig_and_preplan
) -> None:
    """A trial recorded onto a 2 MB disk: below the refusal threshold the recording is
    closed (it stays readable), the trial ends failed with why (status, its row), the
    next trial is refused with a 409 instead of a 202, and deleting the trial frees its
    recording, after which trials are accepted again."""
    from csm_console.app.main import create_app
    from tests.app.conftest import RIG_ID, console_settings, operator_client, save_preplan

    save_preplan(tiny_disk, sim_rig_and_preplan[2], RIG_ID)
    settings = console_settings(
        tiny_disk, storage_warn_free_mb=1.2, storage_refuse_free_mb=0.6, recordings_max_mb=100
    )
    with operator_client(create_app(settings)) as c:
        assert c.get("/api/status").json()["storage"]["level"] == "ok"
        r = _start_current_trial(c, 30.0)
        assert r.status_code == 202, r.text
        tid = r.json()["id"]
        st = wait_for(lambda: _ended(c, tid), 30.0)
        assert st["last_trial"]["status"] == "failed"
        assert "refusal threshold of 0.6 MB" in st["last_trial"]["message"]
        storage = st["storage"]
        assert storage["level"] == "refuse" and storage["free_mb"] < 0.6
        assert "trial_start" in st["refused"] and "free some space" in st["refused"]["trial_start"]
        trial = wait_for(lambda: (t := c.get(f"/api/trials/{tid}").json())["recording"] and t, 10)
        assert trial["status"] == "failed" and trial["n_samples"] > 0
        assert trial["recording_state"] == "complete"  # closed in time: it reads whole
        rec = c.get("/api/recording").json()
        assert "was stopped" in rec["error"] and rec["bytes_written"] > 0
        refused = _start_current_trial(c, 1.0)
        assert refused.status_code == 409 and "free some space" in refused.json()["detail"]

        r = c.delete(f"/api/trials/{tid}")
        assert r.status_code == 200 and "with its recording" in r.json()["detail"]
        assert not (tiny_disk / "recordings" / f"trial-{tid}.mcap").exists()
        assert c.get(f"/api/trials/{tid}.mcap").status_code == 404
        wait_for(lambda: c.get("/api/status").json()["storage"]["level"] != "refuse", 5.0)
        r = _start_current_trial(c, 0.5)
        assert r.status_code == 202, r.text
        again = r.json()["id"]
        wait_for(lambda: _ended(c, again), 20.0)
        assert c.get(f"/api/trials/{again}").json()["status"] == "complete"


def test_a_store_that_cannot_write_fails_the_trial_visibly(
    tiny_disk: Path, sim_rig_and_preplan
) -> None:
    """The trial store's own writes failing ("database or disk is full") with no
    threshold to catch it first: the running trial ends failed, the status carries the
    store's error, and no trial is accepted until a write commits again."""
    from csm_console.app.main import create_app
    from tests.app.conftest import RIG_ID, console_settings, operator_client, save_preplan

    save_preplan(tiny_disk, sim_rig_and_preplan[2], RIG_ID)
    settings = console_settings(
        tiny_disk, record_trials=False, storage_warn_free_mb=0.0, storage_refuse_free_mb=0.0
    )
    with operator_client(create_app(settings)) as c:
        r = _start_current_trial(c, 60.0)
        assert r.status_code == 202, r.text
        tid = r.json()["id"]
        wait_for(lambda: c.get(f"/api/trials/{tid}").json()["n_samples"] > 5, 10.0)
        ballast = fill(tiny_disk, 16 * 1024)
        st = wait_for(lambda: _ended(c, tid), 60.0)
        assert st["last_trial"]["status"] == "failed"
        assert "could not be written" in st["last_trial"]["message"]
        assert "full" in st["last_trial"]["message"]
        assert st["storage"]["store_failed_writes"] >= 1
        assert "full" in (st["storage"]["store_last_error"] or "")
        trial = c.get(f"/api/trials/{tid}").json()
        assert trial["status"] == "failed" and "full" in trial["message"]
        ballast.unlink()
        r = _start_current_trial(c, 0.5)  # the probe commits: the store takes writes again
        assert r.status_code == 202, r.text
        wait_for(lambda: _ended(c, r.json()["id"]), 20.0)
        assert c.get(f"/api/trials/{r.json()['id']}").json()["status"] == "complete"


def test_a_read_only_recordings_folder_is_a_visible_warning(
    data_dir: Path,
) -> None:
    """Only ``recordings/`` read-only: the trial is stored and completes, it offers no
    recording, and the status carries the recorder's error for the page's warning (it
    was only in the log)."""
    from csm_console.app.main import create_app
    from tests.app.conftest import console_settings, operator_client

    with (
        read_only(data_dir / "recordings"),
        operator_client(create_app(console_settings(data_dir))) as c,
    ):
        r = _start_current_trial(c, 0.5)
        assert r.status_code == 202, r.text
        tid = r.json()["id"]
        wait_for(lambda: _ended(c, tid), 20.0)
        trial = wait_for(
            lambda: (t := c.get(f"/api/trials/{tid}").json())["status"] != "running" and t, 5
        )
        assert trial["status"] == "complete" and trial["n_samples"] > 0
        assert trial["recording"] is False and trial["recording_state"] is None
        rec = c.get("/api/status").json()["recording"]
        assert f"trial-{tid}.mcap was not recorded" in rec["error"]
        assert "Read-only file system" in rec["error"] or "Permission denied" in rec["error"]
        assert rec["failed_files"] == 1 and rec["error_at"]


def test_free_tracking_is_not_recorded_on_a_full_disk(data_dir: Path) -> None:
    """The Record button on a disk below the refusal threshold: no file, the recorder's
    error says why, and the Record state goes back off (it said "recording")."""
    from csm_console.app.main import create_app
    from tests.app.conftest import console_settings, operator_client

    settings = console_settings(data_dir, storage_warn_free_mb=1e9, storage_refuse_free_mb=1e9)
    with operator_client(create_app(settings)) as c:
        assert c.post("/api/recording", json={"on": True}).status_code == 200
        rec = wait_for(lambda: (r := c.get("/api/recording").json())["error"] and r, 10.0)
        assert "was not recorded" in rec["error"] and "refusal threshold" in rec["error"]
        assert rec["free"] is False and rec["recording"] is None
        assert not list((data_dir / "recordings").glob("*.mcap"))
        refused = c.post("/api/trials", json={"protocol": "current", "duration_s": 1.0})
        assert refused.status_code == 409 and "free some space" in refused.json()["detail"]
