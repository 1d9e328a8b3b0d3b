"""``csm-console bench-faults``: does the operator keep control while others misbehave?

Starts the console in a subprocess on loopback (simulated rig, fresh data folder, a
coarse pre-plan run first, the default limits and a 3 s lease), takes the control lease
as an operator that heartbeats once a second (as the page does), tracks the ring, and
then applies in turn, each for the same time (issue 30; docs/security.md):

- ``300 MB bodies``: bodies of 300 MB declared and streamed, one after the other, to
  ``POST /api/session/lease`` (no lease) and ``POST /api/target`` (with the lease);
- ``flood 100/s``: a second client sends ``POST /api/tracking/stop`` 100 times a
  second without the lease; ``reads 100/s``: ``GET /api/status`` as often (reads are
  not rate limited);
- ``300 idle WebSockets``: 300 telemetry WebSockets opened and never read;
- ``200 half-open sockets``: 200 TCP connections that send nothing, each reopened as
  soon as the server closes it;
- ``cross-site STOP``: ``POST /api/stop`` 10 times a second as a page of evil.example
  sends it (a no-cors fetch, a form post, and the same through DNS rebinding).

Per case it reports the operator's heartbeat success rate (and its slowest answers),
how long the robot kept tracking without interruption, whether the operator still holds
the lease, what the attack got back, and the console's resident memory.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import httpx
from websockets.sync.client import connect as ws_connect

__all__ = ["CaseResult", "format_report", "run"]

HEARTBEAT_PERIOD_S = 1.0  # the page's
HEARTBEAT_TIMEOUT_S = 2.0
ENGAGED = frozenset({"approaching", "holding", "tracking", "lost"})  # the robot servos
BIG_BODY_BYTES = 300_000_000
IDLE_WEBSOCKETS = 300
HALF_OPEN_SOCKETS = 200
FLOOD_PER_S = 100.0
CROSS_SITE_PER_S = 10.0


@dataclass
class CaseResult:
    """One case: the operator's heartbeats, the robot's tracking and the attack's yield."""

    case: str
    seconds: float
    heartbeats: int
    heartbeats_ok: int
    heartbeat_max_ms: float
    tracking_s: float  # uninterrupted from the case's start (at most ``seconds``)
    lease_kept: bool
    attack: dict[str, Any] = field(default_factory=dict)  # what the attacker got back
    rss_mb: float | None = None  # the console's resident memory after the case

    @property
    def heartbeat_rate(self) -> float:
        return self.heartbeats_ok / self.heartbeats if self.heartbeats else 0.0

    @property
    def met(self) -> bool:
        """The target: the operator keeps the lease and the robot keeps tracking."""
        return self.lease_kept and self.tracking_s >= self.seconds - 0.1


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rss_mb(pid: int) -> float | None:
    """Resident memory of process ``pid``, MB (None off Linux)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


@contextlib.contextmanager
def _console() -> Iterator[tuple[str, int]]:
    """A console subprocess with its default limits: (base URL, pid)."""
    port = _free_port()
    with tempfile.TemporaryDirectory(prefix="csm-bench-faults-") as data:
        env = {
            **os.environ,
            "CSM_VISER_PORT": str(_free_port()),
            "CSM_PREPLAN_SPACING_XY_MM": "125",  # a coarse pre-plan: tracking sooner
            "CSM_PREPLAN_SPACING_Z_MM": "75",
            "CSM_RECORD_TRIALS": "false",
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
        log_path = Path(data) / "console.log"
        with log_path.open("wb") as log:
            proc = subprocess.Popen(
                cmd, env=env, cwd=Path(__file__).resolve().parents[1], stdout=log, stderr=log
            )
            try:
                yield f"http://127.0.0.1:{port}", proc.pid
            except BaseException:
                print(log_path.read_text()[-4000:], file=sys.stderr)  # what the console said
                raise
            finally:
                proc.terminate()
                proc.wait(timeout=20)


def _wait(what: str, predicate: Callable[[], bool], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what} within {timeout_s:g} s")
        time.sleep(0.2)


class _Operator:
    """The operator: the lease, a heartbeat a second (counted), the robot tracking the
    ring, and the telemetry socket that says, cycle by cycle, whether it still does."""

    def __init__(self, base: str) -> None:
        self.base = base
        self.client = httpx.Client(base_url=base, timeout=HEARTBEAT_TIMEOUT_S)
        self.lease = ""
        self.beats: list[tuple[bool, float]] = []  # (answered 200, s)
        self.states: list[tuple[float, str]] = []  # (monotonic s, telemetry state)
        self._closing = threading.Event()
        self._threads: list[threading.Thread] = []

    def status(self) -> dict[str, Any]:
        r = self.client.get("/api/status", headers={"X-CSM-Lease": self.lease}, timeout=10)
        r.raise_for_status()
        data: dict[str, Any] = r.json()
        return data

    def act(self, method: str, path: str, body: object = None) -> None:
        r = self.client.request(
            method, path, json=body, headers={"X-CSM-Lease": self.lease}, timeout=30
        )
        if r.status_code >= 400:
            raise RuntimeError(f"{method} {path}: {r.status_code} {r.text}")

    def take_control_and_track(self) -> None:
        """The lease (taken over if lost), a pre-plan if none, reset, the ring, tracking."""
        r = self.client.post("/api/session/lease", json={"name": "operator", "takeover": True})
        r.raise_for_status()
        self.lease = r.json()["lease"]
        if not self.status()["preplan"]["loaded"]:
            self.act("POST", "/api/preplan", {})
            _wait("no pre-plan", lambda: self.status()["preplan"]["loaded"], 300)
        _wait("the console is busy", lambda: self.status()["state"] != "preplan", 60)
        if self.status()["stopped"] or self.status()["fault"]:
            self.act("POST", "/api/reset")
        self.act("POST", "/api/target", {"marker": "ring"})
        if not self.status()["tracking"].get("active", False):
            with contextlib.suppress(RuntimeError):  # tracking already
                self.act("POST", "/api/tracking/start")
        _wait("the robot does not track", lambda: self.status()["state"] in ENGAGED, 30)

    def start(self) -> None:
        for target in (self._heartbeat, self._watch):
            thread = threading.Thread(target=target, daemon=True)
            thread.start()
            self._threads.append(thread)

    def close(self) -> None:
        self._closing.set()
        for thread in self._threads:
            thread.join(timeout=5)
        self.client.close()

    def _heartbeat(self) -> None:
        with httpx.Client(base_url=self.base, timeout=HEARTBEAT_TIMEOUT_S) as client:
            while not self._closing.wait(HEARTBEAT_PERIOD_S):
                if not self.lease:
                    continue
                t0 = time.monotonic()
                try:
                    r = client.post("/api/session/heartbeat", headers={"X-CSM-Lease": self.lease})
                    ok = r.status_code == 200
                except httpx.HTTPError:
                    ok = False
                self.beats.append((ok, time.monotonic() - t0))

    def _watch(self) -> None:
        url = self.base.replace("http://", "ws://") + "/ws/telemetry?role=monitor"
        with ws_connect(url, max_size=2**22) as ws:
            while not self._closing.is_set():
                with contextlib.suppress(TimeoutError):
                    message = json.loads(ws.recv(timeout=0.5))
                    self.states.append((time.monotonic(), str(message["state"])))


# --- the attacks: each runs until ``until`` (monotonic s) and returns what it got ---------
def _host_port(base: str) -> tuple[str, int]:
    host, port = base.removeprefix("http://").rsplit(":", 1)
    return host, int(port)


def _read_code(sock: socket.socket) -> int | None:
    """The status code the server answered on ``sock`` (None: it closed or reset)."""
    try:
        head = sock.recv(4096)
        return int(head.split(b" ", 2)[1]) if head.startswith(b"HTTP/") else None
    except (OSError, IndexError, ValueError):
        return None


def _big_bodies(base: str, lease: str, until: float) -> dict[str, Any]:
    """300 MB bodies, streamed, alternately without and with the lease."""
    host, port = _host_port(base)
    chunk = b" " * (1 << 20)
    codes: dict[str, int] = {}
    sent_mb = 0.0  # what the client got written before each answer
    answered_ms: list[float] = []
    n = 0
    while time.monotonic() < until:
        path, extra = ("/api/target", f"X-CSM-Lease: {lease}\r\n") if n % 2 else (
            "/api/session/lease", ""
        )  # fmt: skip
        n += 1
        head = (
            f"POST {path} HTTP/1.1\r\nHost: {host}:{port}\r\n{extra}"
            f"Content-Type: application/json\r\nContent-Length: {BIG_BODY_BYTES}\r\n\r\n"
        ).encode()
        with socket.create_connection((host, port), timeout=5) as s:
            t0 = time.monotonic()
            s.sendall(head + b'{"name": "')
            s.settimeout(0.05)
            code = None
            for _ in range(BIG_BODY_BYTES // len(chunk)):
                try:
                    s.sendall(chunk)
                    sent_mb += len(chunk) / 1e6
                except TimeoutError:
                    pass  # the server stopped reading: it has answered
                except OSError:
                    break
                try:
                    if code := _read_code(s):
                        break
                except TimeoutError:
                    continue
            s.settimeout(2)
            code = code or _read_code(s)
            answered_ms.append(1e3 * (time.monotonic() - t0))
        answer = "no answer" if code is None else str(code)
        codes[answer] = codes.get(answer, 0) + 1
    return {"bodies": n, "codes": codes, "sent_mb": round(sent_mb, 1),
            "answered_max_ms": round(max(answered_ms, default=0.0), 1)}  # fmt: skip


def _flood(
    base: str, lease: str, until: float, method: str = "POST", path: str = "/api/tracking/stop"
) -> dict[str, Any]:
    """``method path`` at FLOOD_PER_S from a client without the lease (by default the
    control request of issue 30's reproduction)."""
    codes: dict[str, int] = {}
    with httpx.Client(base_url=base, timeout=5) as c:
        next_at = time.monotonic()
        while next_at < until:
            try:
                code = str(c.request(method, path).status_code)
            except httpx.HTTPError as exc:
                code = type(exc).__name__
            codes[code] = codes.get(code, 0) + 1
            next_at += 1.0 / FLOOD_PER_S
            time.sleep(max(0.0, next_at - time.monotonic()))
    return {"requests": sum(codes.values()), "codes": codes}


def _read_flood(base: str, lease: str, until: float) -> dict[str, Any]:
    """``GET /api/status`` at FLOOD_PER_S (reads are not rate limited)."""
    return _flood(base, lease, until, "GET", "/api/status")


def _idle_websockets(base: str, lease: str, until: float) -> dict[str, Any]:
    """IDLE_WEBSOCKETS telemetry handshakes, then never a read."""
    host, port = _host_port(base)
    upgrade = (
        f"GET /ws/telemetry HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
        "Connection: Upgrade\r\nSec-WebSocket-Version: 13\r\n"
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n"
    ).encode()
    held: list[socket.socket] = []
    codes: dict[str, int] = {}
    try:
        for _ in range(IDLE_WEBSOCKETS):
            s = socket.create_connection((host, port), timeout=5)
            s.sendall(upgrade)
            code = str(_read_code(s))
            codes[code] = codes.get(code, 0) + 1
            held.append(s)
        time.sleep(max(0.0, until - time.monotonic()))
    finally:
        for s in held:
            s.close()
    return {"sockets": len(held), "handshakes": codes}


def _half_open(base: str, lease: str, until: float) -> dict[str, Any]:
    """HALF_OPEN_SOCKETS connections that send nothing, each reopened once closed."""
    host, port = _host_port(base)
    opened = 0

    def one() -> socket.socket:
        nonlocal opened
        s = socket.create_connection((host, port), timeout=5)
        s.setblocking(False)
        opened += 1
        return s

    held = [one() for _ in range(HALF_OPEN_SOCKETS)]
    try:
        while time.monotonic() < until:
            time.sleep(0.2)
            for i, s in enumerate(held):
                try:
                    closed = s.recv(1) == b""
                except BlockingIOError:
                    closed = False
                except OSError:
                    closed = True
                if closed:
                    s.close()
                    held[i] = one()
    finally:
        for s in held:
            s.close()
    return {"held": HALF_OPEN_SOCKETS, "closed_by_server": opened - HALF_OPEN_SOCKETS}


def _cross_site_stop(base: str, lease: str, until: float) -> dict[str, Any]:
    """STOP as a page of evil.example sends it, CROSS_SITE_PER_S times a second."""
    _, port = _host_port(base)
    page = {"Origin": "http://evil.example", "Sec-Fetch-Site": "cross-site"}
    rebound = {  # DNS rebinding: the page's own origin, resolved to 127.0.0.1
        "Host": f"evil.example:{port}",
        "Origin": f"http://evil.example:{port}",
        "Sec-Fetch-Site": "same-origin",
    }
    variants = [
        ({**page, "Content-Type": "text/plain;charset=UTF-8"}, "{}"),  # fetch, no-cors
        ({**page, "Content-Type": "application/x-www-form-urlencoded"}, "a=1"),  # a form
        ({**rebound, "Content-Type": "text/plain;charset=UTF-8"}, "{}"),
    ]
    codes: dict[str, int] = {}
    with httpx.Client(base_url=base, timeout=5) as c:
        n = 0
        while time.monotonic() < until:
            headers, body = variants[n % len(variants)]
            code = str(c.post("/api/stop", headers=headers, content=body).status_code)
            codes[code] = codes.get(code, 0) + 1
            n += 1
            time.sleep(1.0 / CROSS_SITE_PER_S)
    return {"requests": n, "codes": codes}


def _no_load(base: str, lease: str, until: float) -> dict[str, Any]:
    time.sleep(max(0.0, until - time.monotonic()))
    return {}


CASES: tuple[tuple[str, Callable[[str, str, float], dict[str, Any]]], ...] = (
    ("no load", _no_load),
    ("300 MB bodies", _big_bodies),
    ("flood 100/s from a second client", _flood),
    ("reads 100/s from a second client", _read_flood),
    ("300 idle WebSockets", _idle_websockets),
    ("200 half-open sockets", _half_open),
    ("cross-site STOP", _cross_site_stop),
)


def _case(
    op: _Operator, pid: int, name: str, attack: Callable[..., Any], seconds: float
) -> CaseResult:
    op.take_control_and_track()
    beats0 = len(op.beats)
    start = time.monotonic()
    got = attack(op.base, op.lease, start + seconds)
    end = time.monotonic()
    time.sleep(HEARTBEAT_PERIOD_S)  # the heartbeat sent at the end
    beats = op.beats[beats0:]
    states = [(t, s) for t, s in op.states if t >= start]
    broken = next((t for t, s in states if t <= end and s not in ENGAGED), None)
    control = op.status()["control"]
    return CaseResult(
        case=name,
        seconds=round(end - start, 2),
        heartbeats=len(beats),
        heartbeats_ok=sum(ok for ok, _ in beats),
        heartbeat_max_ms=round(1e3 * max((dt for _, dt in beats), default=0.0), 1),
        tracking_s=round((broken if broken is not None else end) - start, 2) if states else 0.0,
        lease_kept=bool(control["you"]),
        attack=got,
        rss_mb=_rss_mb(pid),
    )


def run(seconds: float = 10.0) -> list[CaseResult]:
    """Every case of CASES for ``seconds`` each, in one console run."""
    with _console() as (base, pid):
        with httpx.Client(base_url=base, timeout=5) as c:

            def started() -> bool:
                try:
                    return bool(c.get("/api/status").json()["state"] != "starting")
                except httpx.HTTPError:
                    return False

            _wait("the console did not start", started, 60)
        op = _Operator(base)
        try:
            op.start()  # heartbeats from the lease on: the pre-plan takes a while
            op.take_control_and_track()
            return [_case(op, pid, name, attack, seconds) for name, attack in CASES]
        finally:
            op.close()


def _summary(attack: dict[str, Any]) -> str:
    """What the attacker got back, in a table cell."""
    codes = attack.get("codes") or attack.get("handshakes") or {}
    answers = ", ".join(f"{k} × {v}" for k, v in sorted(codes.items()))
    if "bodies" in attack:
        written = attack["sent_mb"] / max(attack["bodies"], 1)
        return (
            f"{attack['bodies']} bodies ({written:.1f} MB of each written before the "
            f"answer): {answers}, slowest answer {attack['answered_max_ms']:.0f} ms"
        )
    if "closed_by_server" in attack:
        return f"{attack['held']} held: {attack['closed_by_server']} closed by the server"
    if "sockets" in attack:
        return f"{attack['sockets']} sockets: {answers}"
    return f"{attack['requests']} requests: {answers}" if "requests" in attack else "—"


def format_report(results: list[CaseResult]) -> str:
    """The Markdown table of ``results``."""
    lines = [
        "| case | operator's heartbeats OK | slowest heartbeat | tracking uninterrupted "
        "| lease kept | target | what the attack got | console RSS |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r.case} | {r.heartbeats_ok}/{r.heartbeats} ({100 * r.heartbeat_rate:.0f} %) "
            f"| {r.heartbeat_max_ms:.0f} ms | {r.tracking_s:.1f} of {r.seconds:.1f} s "
            f"| {'yes' if r.lease_kept else 'NO'} | {'met' if r.met else 'NOT met'} "
            f"| {_summary(r.attack)} | "
            f"{'—' if r.rss_mb is None else f'{r.rss_mb:.0f} MB'} |"
        )
    return "\n".join(lines)


def to_json(results: list[CaseResult]) -> str:
    return json.dumps(
        [{**asdict(r), "heartbeat_rate": r.heartbeat_rate, "met": r.met} for r in results],
        indent=2,
    )
