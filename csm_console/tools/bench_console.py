"""``csm-console bench-console``: does the console keep up with its viewers?

Starts the console in a subprocess (simulated rig, fresh data folder, viser on), starts
a pre-plan so that the robot moves and the detector works, then alternates phases of the
same length in one run: no clients, N read-only clients (each subscribed to telemetry
and to every camera stream, as a remote monitor's browser is), no clients again. For each
phase it prints the control loop's busy time per cycle (render, detect, control,
publish) from ``/api/diagnostics``, and for the client phase the frames each client
received per second and the capture-to-receive latency.

With ``--record`` the phases are instead recording off and on, alternating four times
each (no clients; the Record button's free-tracking recording, MCAP with every camera's
frames): the loop's p99 with recording on vs off (the medians over the phases of each
kind, robust to a burst of load from other processes), the recorder's drops and its MB
per minute.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import websockets

__all__ = [
    "BenchResult",
    "RecordResult",
    "format_record_report",
    "format_report",
    "run",
    "run_record",
]

TARGET_FPS = 15.0
TARGET_P99_RISE = 0.20
TARGET_LATENCY_P95_MS = 50.0
TARGET_RECORD_P99_RISE = 0.10
RECORD_ROUNDS = 4


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _get(url: str) -> dict[str, Any]:
    with urllib.request.urlopen(url, timeout=5) as r:
        data: dict[str, Any] = json.loads(r.read())
    return data


def _post(url: str, body: dict[str, Any], headers: dict[str, str] | None = None) -> dict[str, Any]:
    req = urllib.request.Request(
        url,
        json.dumps(body).encode(),
        {"content-type": "application/json", **(headers or {})},
        method="POST",
    )
    with urllib.request.urlopen(req, timeout=5) as r:
        data: dict[str, Any] = json.loads(r.read())
    return data


@dataclass
class _Client:
    frames: dict[str, int] = field(default_factory=dict)
    latency_ms: list[float] = field(default_factory=list)


async def _watch(url: str, stream: str, client: _Client, until: float) -> None:
    async with websockets.connect(url + "?role=monitor", max_size=2**22) as ws:
        while time.time() < until:
            try:
                msg = await asyncio.wait_for(ws.recv(), timeout=max(0.01, until - time.time()))
            except TimeoutError:
                break
            now = time.time()
            if isinstance(msg, bytes):
                (n,) = struct.unpack(">I", msg[:4])
                captured = json.loads(msg[4 : 4 + n])["captured_at"]
                client.latency_ms.append(1e3 * (now - captured))
            client.frames[stream] = client.frames.get(stream, 0) + 1


async def _clients(base_ws: str, n_clients: int, n_cameras: int, seconds: float) -> list[_Client]:
    clients = [_Client() for _ in range(n_clients)]
    until = time.time() + seconds
    streams = ["telemetry"] + [f"camera/{c}" for c in range(n_cameras)]
    await asyncio.gather(
        *(_watch(f"{base_ws}/ws/{s}", s, c, until) for c in clients for s in streams)
    )
    return clients


@dataclass
class BenchResult:
    clients: int
    seconds: float
    phases: list[dict[str, Any]]
    fps_per_camera: dict[str, float]  # min and median over clients and cameras
    telemetry_hz: dict[str, float]
    latency_ms: dict[str, float]  # client-side capture → receive
    server_latency_ms: dict[str, float]  # server-side capture → send, per stream p95
    period_s: float


def run(n_clients: int = 10, seconds: float = 20.0) -> BenchResult:
    with _console() as host:
        return _bench(host, n_clients, seconds)


@contextmanager
def _console(extra_env: dict[str, str] | None = None) -> Iterator[str]:
    """A console subprocess (simulated rig, fresh data folder, viser on): its host:port.
    ``extra_env`` adds settings (``CSM_…``) to its environment."""
    port, viser_port = _free_port(), _free_port()
    with tempfile.TemporaryDirectory(prefix="csm-bench-") as data:
        env = {
            **os.environ,
            "CSM_VISER_PORT": str(viser_port),
            "OPENBLAS_NUM_THREADS": "1",
            "CSM_LEASE_TIMEOUT_S": "3600",  # the bench holds control without heartbeats
            **(extra_env or {}),
        }
        cmd = [
            sys.executable,
            "-m",
            "csm_console.tools.cli",
            "serve",
            "--port",
            str(port),
            "--data-dir",
            data,
        ]
        proc = subprocess.Popen(cmd, env=env, cwd=Path(__file__).resolve().parents[1])
        try:
            yield f"127.0.0.1:{port}"
        finally:
            proc.terminate()
            proc.wait(timeout=20)


def _wait_started(base: str) -> dict[str, Any]:
    deadline = time.monotonic() + 60
    while True:
        try:
            status = _get(f"{base}/api/status")
            if status["state"] != "starting":
                break
        except OSError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError("the console did not start within 60 s")
        time.sleep(0.2)
    return status


def _bench(host: str, n_clients: int, seconds: float) -> BenchResult:
    base = f"http://{host}"
    status = _wait_started(base)
    period = float(status["rig"]["period_s"])
    n_cameras = len(status["rig"]["cameras"])
    lease = _post(f"{base}/api/session/lease", {"name": "bench-console"})["lease"]
    _post(f"{base}/api/preplan", {}, {"X-CSM-Lease": lease})  # the robot moves, the detector works
    time.sleep(2.0)
    cycles = int(seconds / period)
    phases: list[dict[str, Any]] = []
    clients: list[_Client] = []
    for name in ("no clients", f"{n_clients} clients", "no clients"):
        if name.startswith("no"):
            time.sleep(seconds)
        else:
            clients = asyncio.run(_clients(f"ws://{host}", n_clients, n_cameras, seconds))
        diag = _get(f"{base}/api/diagnostics?last={cycles}")
        phases.append({"phase": name, **diag["loop_busy_ms"], "compute": diag["cycle_ms"]})
    streams = _get(f"{base}/api/diagnostics")["streams"]
    fps = [c.frames.get(f"camera/{k}", 0) / seconds for c in clients for k in range(n_cameras)]
    hz = [c.frames.get("telemetry", 0) / seconds for c in clients]
    lat = np.concatenate([np.asarray(c.latency_ms) for c in clients])
    return BenchResult(
        clients=n_clients,
        seconds=seconds,
        phases=phases,
        fps_per_camera={"min": float(min(fps)), "median": float(np.median(fps))},
        telemetry_hz={"min": float(min(hz)), "median": float(np.median(hz))},
        latency_ms={
            "p50": float(np.percentile(lat, 50)),
            "p95": float(np.percentile(lat, 95)),
            "max": float(lat.max()),
        },
        server_latency_ms={k: v["latency_p95_ms"] for k, v in streams.items()},
        period_s=period,
    )


def format_report(r: BenchResult) -> str:
    base = [p for p in r.phases if p["phase"].startswith("no")]
    loaded = next(p for p in r.phases if not p["phase"].startswith("no"))
    base_p99 = float(np.mean([p["p99"] for p in base]))
    rise = loaded["p99"] / base_p99 - 1.0
    lines = [
        f"console fan-out: {r.clients} read-only clients × (telemetry + every camera), "
        f"{r.seconds:.0f} s per phase, control period {1e3 * r.period_s:.0f} ms",
        "",
        "| phase | loop busy median ms | p99 ms | max ms | controller p99 ms |",
        "|---|---|---|---|---|",
    ]
    for p in r.phases:
        lines.append(
            f"| {p['phase']} | {p['median']:.2f} | {p['p99']:.2f} | {p['max']:.2f} "
            f"| {p['compute']['p99']:.2f} |"
        )
    ok = {
        "fps": r.fps_per_camera["min"] >= TARGET_FPS,
        "p99": rise <= TARGET_P99_RISE,
        "latency": r.latency_ms["p95"] <= TARGET_LATENCY_P95_MS,
    }
    mark = {True: "met", False: "NOT met"}
    lines += [
        "",
        f"frames per second per camera per client: min {r.fps_per_camera['min']:.1f}, "
        f"median {r.fps_per_camera['median']:.1f} (target ≥ {TARGET_FPS:.0f}: {mark[ok['fps']]})",
        f"telemetry messages per second per client: min {r.telemetry_hz['min']:.1f}, "
        f"median {r.telemetry_hz['median']:.1f} (control rate {1 / r.period_s:.1f} Hz)",
        f"loop p99 with clients vs without (mean of the two no-client phases): "
        f"{loaded['p99']:.2f} / {base_p99:.2f} ms = {100 * rise:+.0f} % "
        f"(target ≤ +{100 * TARGET_P99_RISE:.0f} %: {mark[ok['p99']]})",
        f"capture → client receive latency: p50 {r.latency_ms['p50']:.1f} ms, "
        f"p95 {r.latency_ms['p95']:.1f} ms, max {r.latency_ms['max']:.1f} ms "
        f"(target p95 ≤ {TARGET_LATENCY_P95_MS:.0f} ms: {mark[ok['latency']]})",
        "server capture → send p95 per stream (ms): "
        + ", ".join(f"{k} {v:.1f}" for k, v in sorted(r.server_latency_ms.items())),
    ]
    return "\n".join(lines)


@dataclass
class RecordResult:
    seconds: float
    phases: list[dict[str, Any]]
    recorder: dict[str, Any]  # GET /api/recording at the end
    period_s: float
    n_cameras: int

    @property
    def p99_ratio(self) -> float:
        on = [p["p99"] for p in self.phases if p["phase"] == "recording on"]
        off = [p["p99"] for p in self.phases if p["phase"] == "recording off"]
        return float(np.median(on) / np.median(off))


def run_record(seconds: float = 10.0) -> RecordResult:
    """Recording off and on, alternating, in one console run (no clients)."""
    with _console() as host:
        base = f"http://{host}"
        status = _wait_started(base)
        period = float(status["rig"]["period_s"])
        lease = _post(f"{base}/api/session/lease", {"name": "bench-console"})["lease"]
        headers = {"X-CSM-Lease": lease}
        _post(f"{base}/api/preplan", {}, headers)  # the robot moves, the detector works
        time.sleep(2.0)
        cycles = int(seconds / period)
        phases: list[dict[str, Any]] = []
        for on in (False, True) * RECORD_ROUNDS:
            _post(f"{base}/api/recording", {"on": on}, headers)
            time.sleep(seconds)
            diag = _get(f"{base}/api/diagnostics?last={cycles}")
            name = "recording on" if on else "recording off"
            phases.append({"phase": name, **diag["loop_busy_ms"], "compute": diag["cycle_ms"]})
        _post(f"{base}/api/recording", {"on": False}, headers)
        deadline = time.monotonic() + 30
        while (rec := _get(f"{base}/api/recording"))["recording"] is not None:
            if time.monotonic() > deadline:
                raise RuntimeError("the recorder did not close its file within 30 s")
            time.sleep(0.2)
        return RecordResult(seconds, phases, rec, period, len(status["rig"]["cameras"]))


def format_record_report(r: RecordResult) -> str:
    rise = r.p99_ratio - 1.0
    ok = "met" if rise <= TARGET_RECORD_P99_RISE else "NOT met"
    rec = r.recorder
    lines = [
        f"MCAP recording (free tracking, {r.n_cameras} cameras' JPEG frames and every "
        f"channel): {r.seconds:.0f} s per phase, control period {1e3 * r.period_s:.0f} ms",
        "",
        "| phase | loop busy median ms | p99 ms | max ms | controller p99 ms |",
        "|---|---|---|---|---|",
    ]
    for p in r.phases:
        lines.append(
            f"| {p['phase']} | {p['median']:.2f} | {p['p99']:.2f} | {p['max']:.2f} "
            f"| {p['compute']['p99']:.2f} |"
        )
    lines += [
        "",
        f"loop p99 recording on / off (medians over the phases of each kind): {r.p99_ratio:.3f} "
        f"({100 * rise:+.1f} %; target ≤ +{100 * TARGET_RECORD_P99_RISE:.0f} %: {ok})",
        f"recorded {rec['written_cycles']} cycles, {rec['bytes_written'] / 1e6:.1f} MB: "
        f"{rec['mb_per_min']} MB per minute; dropped {rec['dropped']} snapshots, "
        f"{rec['encoded_here']} frames encoded by the recorder (the publisher skipped them)",
    ]
    return "\n".join(lines)
