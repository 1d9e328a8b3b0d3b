"""The console on the simulated rig needs no POSIX-only module (a Windows lab PC has
no ``termios``, ``tty`` or ``fcntl``): they are imported only where a pty or a serial
port is opened."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

POSIX_ONLY = ("termios", "tty", "fcntl", "pty")

SCRIPT = textwrap.dedent(
    """
    import sys
    for name in {posix_only!r}:
        sys.modules[name] = None  # `import termios` now raises ImportError
    from fastapi.testclient import TestClient

    import csm_console.tools.cli
    import csm_console.controller.study.bench
    from csm_console.app.main import create_app
    from csm_console.app.settings import Settings

    settings = Settings(
        data_dir=sys.argv[1], viser=False, autoload_preplan=False, allowed_hosts=("testserver",)
    )
    with TestClient(create_app(settings)) as client:
        r = client.get("/api/status")
        assert r.status_code == 200, r.text
    print("started without", ", ".join({posix_only!r}))
    """
)


@pytest.mark.timeout(180)
def test_console_starts_without_posix_only_modules(tmp_path: Path) -> None:
    run = subprocess.run(
        [sys.executable, "-c", SCRIPT.format(posix_only=POSIX_ONLY), str(tmp_path / "data")],
        capture_output=True,
        text=True,
        timeout=170,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert "started without termios" in run.stdout


SPAWNED_BENCH = textwrap.dedent(
    """
    import multiprocessing, sys
    multiprocessing.set_start_method("spawn")  # Windows' and macOS's default
    from csm_console.tools.cli import main
    sys.exit(main(["bench", "--quick", "--controllers", "paper", "--workers", "2",
                   "--json", sys.argv[1]]))
    """
)


@pytest.mark.timeout(300)
def test_the_bench_runs_with_spawned_workers(tmp_path: Path) -> None:
    """The bench's workers get everything as arguments: nothing relies on ``fork``."""
    report = tmp_path / "r.json"
    run = subprocess.run(
        [sys.executable, "-c", SPAWNED_BENCH, str(report)],
        capture_output=True,
        text=True,
        timeout=290,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    doc = json.loads(report.read_text())
    assert doc["provenance"]["platform"]["start_method"] == "spawn"
    assert doc["controllers"]["paper"]["static"]["trials"] >= 2
