"""A console killed (kill -9) in the middle of a recorded trial: the trial is kept, marked
incomplete, and loses at most the last second of samples; its MCAP recording reads up
to about the last second, plays in ``csm-console replay``, is repaired when the console
starts again and replays from the Replay button; and a replay server started by a
console that is killed ends with it."""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import pytest
from mcap.reader import make_reader

from csm_console.app.mcap_files import inspect
from csm_console.app.store import TrialStore
from csm_console.tools.replay import Recording
from tests.app.conftest import console_settings, operator_client, save_preplan, wait_for

ROOT = Path(__file__).resolve().parents[2]
PERIOD_S = 0.048


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _request(url: str, body: dict | None = None, headers: dict | None = None) -> dict:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(
        url,
        data,
        {"content-type": "application/json", **(headers or {})},
        method="GET" if body is None else "POST",
    )
    with urllib.request.urlopen(req, timeout=5) as r:
        out: dict = json.loads(r.read())
    return out


def _serving(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=1):
            return True
    except OSError:
        return False


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # a zombie (not reaped by its dead parent yet) has ended too
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] == "Z"
    except OSError:
        return True


@dataclass(frozen=True)
class Crash:
    data: Path
    trial_id: int
    elapsed_s: float  # the trial's time when the console was killed, s
    recording: Path
    recording_bytes: int  # the MCAP's size at the kill


@pytest.fixture(scope="module")
def crash(tmp_path_factory: pytest.TempPathFactory, sim_rig_and_preplan) -> Crash:
    """A real ``csm-console serve`` recording a freehand trial, killed with SIGKILL
    after about 3 s of it."""
    data = tmp_path_factory.mktemp("crash") / "data"
    save_preplan(data, sim_rig_and_preplan[2], "sim-paper-seed0")
    port = _free_port()
    env = {**os.environ, "CSM_VISER": "false"}
    cmd = [
        sys.executable,
        "-m",
        "csm_console.tools.cli",
        "serve",
        "--port",
        str(port),
        "--data-dir",
        str(data),
    ]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    try:

        def up() -> bool:
            try:
                return _request(f"{base}/api/status")["state"] == "idle"
            except OSError:
                return False

        wait_for(up, 30.0, 0.2)
        lease = _request(f"{base}/api/session/lease", {"name": "crash test"})["lease"]
        headers = {"X-CSM-Lease": lease}
        trial = _request(f"{base}/api/trials", {"protocol": "freehand", "path": "circle"}, headers)
        for _ in range(6):  # 3 s of trial, the lease kept alive
            time.sleep(0.5)
            _request(f"{base}/api/session/heartbeat", {}, headers)
        running = _request(f"{base}/api/trials/{trial['id']}")
        assert running["status"] == "running"
        t_kill = time.monotonic()
        elapsed = _request(f"{base}/api/status")["trial"]["elapsed_s"]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        elapsed += time.monotonic() - t_kill
    finally:
        if proc.poll() is None:
            proc.kill()
    path = data / "recordings" / f"trial-{trial['id']}.mcap"
    return Crash(data, trial["id"], elapsed, path, path.stat().st_size)


def test_killed_mid_trial(crash: Crash) -> None:
    store = TrialStore(crash.data / "trials.sqlite3")
    try:
        record = store.get_trial(crash.trial_id)
        assert record is not None and record["status"] == "incomplete"
        lost_s = crash.elapsed_s - record["n_samples"] * PERIOD_S
        print(
            f"\nkilled after {crash.elapsed_s:.2f} s of trial: {record['n_samples']} samples "
            f"kept, ≈ {lost_s:.2f} s lost"
        )
        assert lost_s <= 1.0
    finally:
        store.close()


def test_the_cut_recording_reads_up_to_about_the_last_second(crash: Crash) -> None:
    """The killed console's MCAP has no summary (``make_reader`` fails on it, as the
    issue found), but a stream reader gets every chunk flushed, about once a second:
    the recording loses at most about a second (plus the recorder's queue)."""
    data = crash.recording.read_bytes()[: crash.recording_bytes]
    with pytest.raises(Exception):  # noqa: B017 (RecordLengthLimitExceeded, EndOfFile, …)
        list(make_reader(io.BytesIO(data)).iter_messages())
    assert inspect(crash.recording) == "truncated"
    rec = Recording.load(crash.recording)
    assert rec.truncated is not None
    # the trial's time in the last cycle read (the recording starts with the homing move)
    recorded_s = rec.telemetry[-1]["trial"]["elapsed_s"] + PERIOD_S
    lost_s = crash.elapsed_s - recorded_s
    print(f"\nrecording: {recorded_s:.2f} s of {crash.elapsed_s:.2f} s, ≈ {lost_s:.2f} s lost")
    assert len(rec.t) >= 20 and lost_s <= 1.5


def test_replay_plays_the_cut_recording(crash: Crash) -> None:
    """``csm-console replay`` of the file as the crash left it serves it (it crashed
    with a traceback)."""
    port = _free_port()
    cmd = [sys.executable, "-m", "csm_console.tools.cli", "replay", str(crash.recording)]
    cmd += ["--port", str(port), "--no-viser"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        url = f"http://127.0.0.1:{port}/api/replay"
        wait_for(lambda: proc.poll() is not None or _serving(url), 30.0, 0.2)
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        state = _request(url)
        assert state["count"] >= 20 and state["truncated"]
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_the_console_repairs_it_at_start_and_replays_it(crash: Crash) -> None:
    """The next start rewrites the cut file as a valid one (every message the stream
    reader got, a ``recovery`` record), the trial row says so, and the Replay button
    serves it (it answered 503 and the row still said ``recording: true``). Then the
    replay server dies with the console that started it (kill -9 of the console)."""
    from csm_console.app.main import create_app

    with operator_client(create_app(console_settings(crash.data))) as c:
        trial = c.get(f"/api/trials/{crash.trial_id}").json()
        assert trial["status"] == "incomplete"
        assert trial["recording"] is True and trial["recording_state"] == "recovered"
        assert c.get("/api/recording").json()["repaired"] == 1
        with crash.recording.open("rb") as fh:
            reader = make_reader(fh)
            assert reader.get_summary() is not None  # a valid file now
            meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["recovery"]["original_bytes"] == str(crash.recording_bytes)
        assert meta["recording"]["trial_id"] == str(crash.trial_id)
        assert inspect(crash.recording) == "recovered"
        r = c.post(f"/api/trials/{crash.trial_id}/replay")
        assert r.status_code == 200, r.text
        replay = r.json()["url"].replace("testserver", "127.0.0.1")
        assert _request(replay + "api/replay")["count"] >= 20


def test_a_replay_server_dies_with_the_console_that_started_it(crash: Crash) -> None:
    """A process holding :class:`csm_console.app.replay_servers.ReplayServers` (as the console does)
    starts a replay, then is killed with SIGKILL: the replay server ends within seconds and
    its port closes (it outlived the console, serving its port)."""
    script = textwrap.dedent(
        f"""
        import sys, time
        from pathlib import Path
        from csm_console.app.replay_servers import ReplayServers
        servers = ReplayServers("127.0.0.1")
        port = servers.open(Path({str(crash.recording)!r}))
        print(servers.pid, port, flush=True)
        time.sleep(600)
        """
    )
    parent = subprocess.Popen(
        [sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    try:
        assert parent.stdout is not None
        child_pid, port = (int(x) for x in parent.stdout.readline().split())
        url = f"http://127.0.0.1:{port}/api/replay"
        assert _serving(url)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=10)
        t0 = time.monotonic()
        wait_for(lambda: _gone(child_pid), 10.0, 0.1)
        print(f"\nthe replay server ended {time.monotonic() - t0:.2f} s after its parent")
        assert not _serving(url)
    finally:
        if parent.poll() is None:
            parent.kill()
        try:
            os.kill(child_pid, signal.SIGKILL)
        except (ProcessLookupError, UnboundLocalError):
            pass
