"""Console fixtures: a data folder holding the session's pre-plan, and a running app."""

from __future__ import annotations

import dataclasses
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
import uvicorn
from fastapi import FastAPI
from fastapi.testclient import TestClient

from csm_console.app.main import create_app
from csm_console.app.server import server_config
from csm_console.app.settings import Settings

RIG_ID = "sim-paper-seed0"  # the console's rig id for the paper profile, robot seed 0


def save_preplan(folder: Path, samples, rig_id: str) -> None:
    """Save the session's pre-plan into ``folder`` as rig ``rig_id``'s (robot seed 0)."""
    (folder / "preplans").mkdir(parents=True, exist_ok=True)
    saved = dataclasses.replace(samples, rig_id=rig_id)
    saved.save(folder / "preplans" / f"{rig_id}-20260101T000000.json")


@pytest.fixture
def data_dir(tmp_path: Path, sim_rig_and_preplan) -> Path:
    """A data folder with the session's pre-plan saved as this rig's (robot seed 0)."""
    folder = tmp_path / "data"
    save_preplan(folder, sim_rig_and_preplan[2], RIG_ID)
    return folder


def console_settings(data_dir: Path, **overrides: object) -> Settings:
    """Test settings: no viser; TestClient's Host "testserver" allowed; a control lease
    that outlives a test without heartbeats (tests of the expiry pass a short one)."""
    base: dict[str, object] = {
        "data_dir": data_dir,
        "viser": False,
        "allowed_hosts": ("127.0.0.1", "localhost", "[::1]", "testserver"),
        "lease_timeout_s": 600.0,
    }
    return Settings(**{**base, **overrides})  # type: ignore[arg-type]


def acquire_lease(client: TestClient, name: str = "pytest", takeover: bool = False) -> str:
    """Take the control lease and send its token with every later request of ``client``."""
    r = client.post("/api/session/lease", json={"name": name, "takeover": takeover})
    assert r.status_code == 200, r.text
    token: str = r.json()["lease"]
    client.headers["X-CSM-Lease"] = token
    return token


@contextmanager
def operator_client(app: FastAPI, lease: bool = True) -> Iterator[TestClient]:
    """A started TestClient of ``app`` holding the control lease (unless ``lease`` is
    false), once the control loop runs."""
    with TestClient(app) as c:
        wait_for(lambda: c.get("/api/status").json()["state"] != "starting", 10.0)
        if lease:
            acquire_lease(c)
        yield c


@pytest.fixture
def client(data_dir: Path) -> Iterator[TestClient]:
    """The console on the simulated rig (real-time loop thread), pre-plan loaded; the
    client holds the control lease."""
    with operator_client(create_app(console_settings(data_dir))) as c:
        yield c


def wait_for(predicate, timeout: float, interval: float = 0.05):
    """Poll ``predicate`` until it returns a truthy value; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"condition not met within {timeout} s")


def free_port() -> int:
    """A TCP port free on loopback now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def serve_live(app: FastAPI, settings: Settings) -> Iterator[str]:
    """``app`` served by uvicorn in a thread on ``settings.port`` of loopback, with the
    server's own limits (csm_console.app.server.server_config), once it answers: its base URL."""
    srv = uvicorn.Server(server_config(app, settings))
    thread = threading.Thread(target=srv.run, name="uvicorn", daemon=True)
    thread.start()
    try:
        wait_for(lambda: srv.started, 30.0)
        yield f"http://127.0.0.1:{settings.port}"
    finally:
        srv.should_exit = True
        thread.join(timeout=15)


@contextmanager
def live_console(data_dir: Path, **overrides: object) -> Iterator[str]:
    """The console on a free loopback port (:func:`serve_live`), once its control loop
    runs: its base URL. ``overrides``: settings (console_settings)."""
    settings = console_settings(data_dir, port=free_port(), **overrides)
    with serve_live(create_app(settings), settings) as base:
        with httpx.Client(base_url=base, timeout=10) as c:
            wait_for(lambda: c.get("/api/status").json()["state"] != "starting", 30.0)
        yield base
