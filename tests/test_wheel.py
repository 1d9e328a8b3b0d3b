"""The wheel is the product: built from this checkout, installed into a fresh virtual
environment outside it, it serves the UI and finds the paper's tables.

The fresh environment gets its third-party dependencies from the one running the tests
(a ``.pth`` line naming its site-packages, which is what ``--system-site-packages`` does
for a system interpreter), so the test needs no network and installs only the wheel.
Directories named in a ``.pth`` line have no ``.pth`` files of their own processed, so
the editable install of the checkout stays invisible there: ``csm_console`` comes from
the wheel.

The wheel installs one import name, ``csm_console``: no generic top-level name such as
``app`` or ``controller``, which would collide with any other package or a user's own
module of that name. The console and the bench also run here beside two such packages on
``sys.path`` (``PYTHONPATH`` and the working directory), an ``app`` that refuses to be
imported and a ``controller`` that is something else.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import sysconfig
import time
import urllib.error
import urllib.request
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TOP_LEVEL_OUTPUTS = {".git", ".venv", "build", "dist", "data", "runs"}
ANYWHERE = shutil.ignore_patterns(
    "*.egg-info", "__pycache__", ".*_cache", ".hypothesis", "node_modules", "_frontend"
)


def _not_sources(folder: str, names: list[str]) -> set[str]:
    """What a build must not see: outputs at the top of the checkout, caches anywhere."""
    skip = set(ANYWHERE(folder, names))
    if Path(folder) == ROOT:
        skip |= TOP_LEVEL_OUTPUTS & set(names)
    return skip


pytestmark = pytest.mark.timeout(600)  # a wheel build, a console start-up, a quick bench


def _bin(venv: Path, name: str) -> Path:
    return venv / ("Scripts" if os.name == "nt" else "bin") / name


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _get(url: str) -> tuple[int, str, bytes]:
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.headers.get("content-type", ""), r.read()


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(the fresh venv, a working directory outside the checkout)."""
    tmp = tmp_path_factory.mktemp("wheel")
    # build from a copy of the sources: setuptools' build/ folder in the checkout may
    # hold files of an earlier build that a wheel would pick up
    source = tmp / "source"
    shutil.copytree(ROOT, source, ignore=_not_sources)
    dist = tmp / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--quiet", "-w", str(dist)],
        cwd=source,
        check=True,
    )
    (wheel,) = dist.glob("csm_console-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    print(f"{wheel.name}: {len(names)} files")
    assert "csm_console/app/_frontend/index.html" in names
    assert "csm_console/app/_frontend/vendor/uPlot.iife.min.js" in names
    assert "csm_console/controller/study/data/paper_results.json" in names
    assert not any("node_modules" in n or n.endswith("package-lock.json") for n in names)

    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    site = subprocess.run(
        [str(_bin(venv, "python")), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    ours = {sysconfig.get_path("purelib"), sysconfig.get_path("platlib")}
    Path(site, "_test_deps.pth").write_text("\n".join(sorted(ours)) + "\n")
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(_bin(venv, "python")), "install"]
        + ["--quiet", "--no-deps", "--no-index", str(wheel)],
        check=True,
    )
    work = tmp / "elsewhere"
    work.mkdir()
    where = subprocess.run(
        [str(_bin(venv, "python")), "-c", "import csm_console.app; print(csm_console.__file__)"],
        cwd=work,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    assert Path(where).is_relative_to(venv), f"csm_console imported from {where}, not the wheel"
    return venv, work


@pytest.fixture(scope="module")
def beside(installed: tuple[Path, Path]) -> tuple[Path, dict[str, str]]:
    """(a working directory holding top-level packages named ``app`` and ``controller``,
    the environment that also puts it on ``PYTHONPATH``)."""
    venv, work = installed
    here = work.parent / "beside"
    (here / "app").mkdir(parents=True)
    (here / "app" / "__init__.py").write_text(
        'raise ImportError("a user\'s own package named app: csm-console must not import it")\n'
    )
    (here / "controller").mkdir()
    (here / "controller" / "__init__.py").write_text(
        '"""A user\'s own controller."""\nNAME = "mine"\n'
    )
    env = {**os.environ, "PYTHONPATH": str(here)}
    seen = subprocess.run(
        [str(_bin(venv, "python")), "-c", "import controller; print(controller.NAME)"],
        cwd=here,
        env=env,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    assert seen == "mine"  # the dummy packages do shadow those names here
    return here, env


@contextmanager
def _console(venv: Path, cwd: Path, env: dict[str, str]) -> Iterator[str]:
    """``csm-console serve`` (no 3D view) from ``venv`` in ``cwd``: its base URL once it
    answers ``GET /``."""
    port = _free_port()
    proc = subprocess.Popen(
        [str(_bin(venv, "csm-console")), "serve", "--port", str(port), "--data-dir", "data"],
        cwd=cwd,
        env={**env, "CSM_VISER": "false"},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                _get(f"{base}/")
                break
            except (urllib.error.URLError, ConnectionError):
                if proc.poll() is not None or time.monotonic() > deadline:
                    out = proc.stdout.read().decode() if proc.stdout else ""
                    pytest.fail(f"the installed console did not start:\n{out}")
                time.sleep(0.5)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if proc.stdout:
            proc.stdout.close()


def test_installed_wheel_serves_the_ui_and_the_docs(installed: tuple[Path, Path]) -> None:
    venv, work = installed
    with _console(venv, work, dict(os.environ)) as base:
        status, kind, body = _get(f"{base}/")
        assert status == 200 and kind.startswith("text/html") and b"<html" in body.lower()
        status, kind, body = _get(f"{base}/vendor/uPlot.iife.min.js")
        assert status == 200 and "javascript" in kind and len(body) > 10_000
        status, kind, body = _get(f"{base}/docs")
        assert status == 200 and b"/vendor/swagger-ui-bundle.js" in body
        status, _, body = _get(f"{base}/vendor/swagger-ui-bundle.js")
        assert status == 200 and len(body) > 100_000
        status, _, body = _get(f"{base}/openapi.json")
        assert status == 200 and json.loads(body)["info"]["title"] == "csm-console"
        status, _, body = _get(f"{base}/api/paper-results")
        assert status == 200 and json.loads(body)["static"]["mean_mm"] == 1.086


def test_installed_wheel_serves_beside_packages_named_app_and_controller(
    installed: tuple[Path, Path], beside: tuple[Path, dict[str, str]]
) -> None:
    venv, _ = installed
    here, env = beside
    with _console(venv, here, env) as base:
        status, kind, body = _get(f"{base}/")
        assert status == 200 and kind.startswith("text/html") and b"<html" in body.lower()
        status, kind, body = _get(f"{base}/api/status")
        assert status == 200 and kind.startswith("application/json")
        assert "state" in json.loads(body)


def test_installed_wheel_bench_finds_the_published_tables(
    installed: tuple[Path, Path], beside: tuple[Path, dict[str, str]]
) -> None:
    """``bench --quick`` from the wheel, beside packages named ``app`` and ``controller``
    (the one bench run of this module: beside them is the harder case)."""
    venv, _ = installed
    here, env = beside
    paper = json.loads(
        (ROOT / "csm_console" / "controller" / "study" / "data" / "paper_results.json").read_text()
    )
    run = subprocess.run(
        [str(_bin(venv, "csm-console")), "bench", "--quick", "--controllers", "paper"],
        cwd=here,
        env=env,
        capture_output=True,
        text=True,
        timeout=500,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert "Table 1" in run.stdout
    # the published column, read from the wheel's copy of the tables
    published = paper["conveyor_rms_mm"]["70"]["3.1"]
    assert f"{published:.2f}" in run.stdout
