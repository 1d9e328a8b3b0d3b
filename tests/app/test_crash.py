"""A console killed in the middle of a trial: the trial is kept, marked incomplete, and
loses at most the last second of samples."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from app.store import TrialStore
from tests.app.conftest import save_preplan, wait_for

ROOT = Path(__file__).resolve().parents[2]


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


def test_killed_mid_trial(tmp_path: Path, sim_rig_and_preplan) -> None:
    data = tmp_path / "data"
    save_preplan(data, sim_rig_and_preplan[2], "sim-paper-seed0")
    port = _free_port()
    env = {**os.environ, "CSM_VISER": "false"}
    cmd = [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--data-dir", str(data)]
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
    store = TrialStore(data / "trials.sqlite3")
    try:
        record = store.get_trial(trial["id"])
        assert record is not None and record["status"] == "incomplete"
        period = 0.048
        lost_s = elapsed - record["n_samples"] * period
        print(
            f"\nkilled after {elapsed:.2f} s of trial: {record['n_samples']} samples kept, "
            f"≈ {lost_s:.2f} s lost"
        )
        assert lost_s <= 1.0
    finally:
        store.close()
