"""The HTTP edge against a real server on loopback (issue 30's reproductions, items 2–6):
big bodies, a flood from another client, cross-site requests, slow and idle clients,
lax input. Each test runs the console under uvicorn with the server's own limits
(csm_console.app.server.server_config) and talks to it over real sockets."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.app.conftest import free_port, live_console


@pytest.fixture
def base(data_dir: Path) -> Iterator[str]:
    """A console with short limits, so that each case takes about a second."""
    with live_console(
        data_dir, body_timeout_s=1.0, header_timeout_s=1.0, keep_alive_s=1, max_body_bytes=4096
    ) as url:
        yield url


def _port(base: str) -> int:
    return int(base.rsplit(":", 1)[1])


def _exchange(port: int, data: bytes, timeout: float = 10.0) -> tuple[bytes, float]:
    """Send ``data`` on a new connection and read until the server closes it: what came
    back and how long it took, s."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        t0 = time.monotonic()
        s.sendall(data)
        out = b""
        while chunk := s.recv(65536):
            out += chunk
        return out, time.monotonic() - t0


def _code(response: bytes) -> int:
    return int(response.split(b" ", 2)[1])


def _head(method: str, path: str, port: int, *headers: str) -> bytes:
    lines = [f"{method} {path} HTTP/1.1", f"Host: 127.0.0.1:{port}", *headers, "", ""]
    return "\r\n".join(lines).encode()


def _lease(c: httpx.Client, name: str = "pytest") -> str:
    r = c.post("/api/session/lease", json={"name": name})
    assert r.status_code == 200, r.text
    token: str = r.json()["lease"]
    return token


# --- item 2: unbounded request bodies --------------------------------------------------
def test_a_huge_body_is_refused_before_it_is_read(base: str) -> None:
    port = _port(base)
    # 300 MB declared: 413 on the head alone, the connection closed (the rest never read)
    head = _head(
        "POST", "/api/session/lease", port, "Content-Type: application/json",
        "Content-Length: 300000000",
    )  # fmt: skip
    out, took = _exchange(port, head + b'{"name": "' + b"x" * 1000)
    assert _code(out) == 413 and b"max_body_bytes" in out and took < 1.0, out
    # the same with a chunked body that passes the cap while it streams
    head = _head(
        "POST", "/api/target", port, "Content-Type: application/json",
        "Transfer-Encoding: chunked",
    )  # fmt: skip
    body = b"".join(b"400\r\n" + b" " * 0x400 + b"\r\n" for _ in range(6)) + b"0\r\n\r\n"
    out, took = _exchange(port, head + body)
    assert _code(out) == 413 and took < 1.0, out
    with httpx.Client(base_url=base, timeout=5) as c:  # the console is unharmed
        token = _lease(c)
        assert c.post("/api/session/heartbeat", headers={"X-CSM-Lease": token}).is_success


def test_a_422_does_not_echo_a_large_input(base: str) -> None:
    with httpx.Client(base_url=base, timeout=5) as c:
        r = c.post("/api/session/lease", json={"name": "n" * 4000})
        assert r.status_code == 422 and len(r.content) < 1000, len(r.content)
        (error,) = r.json()["detail"]
        assert error["loc"] == ["body", "name"] and "4002 characters" in error["input"]
        r = c.post(  # 1e400 parses as Infinity, which JSON cannot carry back
            "/api/target",
            content=b'{"point_mm": [1e400, 0, -380]}',
            headers={"Content-Type": "application/json", "X-CSM-Lease": _lease(c)},
        )
        assert r.status_code == 422 and r.json()["detail"][0]["input"] == "Infinity", r.text


# --- item 3: one local client takes the operator's lease away --------------------------
def test_a_flood_from_another_client_does_not_limit_the_lease_holder(base: str) -> None:
    with (
        httpx.Client(base_url=base, timeout=5) as operator,
        httpx.Client(base_url=base, timeout=5) as other,
    ):
        operator.headers["X-CSM-Lease"] = _lease(operator)
        codes = [other.post("/api/tracking/stop").status_code for _ in range(100)]
        assert codes.count(429) >= 50  # the shared bucket of clients without the lease
        for _ in range(5):  # the holder's own bucket, and its heartbeats never limited
            assert operator.post("/api/session/heartbeat").status_code == 200
            assert operator.delete("/api/target").status_code == 200
        assert operator.post("/api/stop").status_code == 200
        assert other.post("/api/stop").status_code == 200  # nor is anybody's STOP


# --- item 4: a cross-site page presses STOP ---------------------------------------------
def test_cross_site_requests_are_refused_stop_included(base: str) -> None:
    port = _port(base)
    refused = [
        {"Origin": "http://evil.example"},
        {"Origin": f"http://evil.example:{port}"},  # DNS rebinding's origin
        {"Origin": "null"},  # a sandboxed frame, a data: URL
        {"Origin": "http://127.0.0.1:9"},  # another port of this host
        {"Sec-Fetch-Site": "cross-site"},
        {"Sec-Fetch-Site": "same-site", "Origin": f"http://127.0.0.1:{port}"},
    ]
    with httpx.Client(base_url=base, timeout=5) as c:
        for headers in refused:
            for method, path in (("POST", "/api/stop"), ("POST", "/api/session/lease")):
                r = c.request(
                    method, path, headers={**headers, "Content-Type": "text/plain"}, content="{}"
                )
                assert r.status_code == 403, (headers, path, r.text)
                assert "cross-site request refused" in r.json()["detail"]
        assert not c.get("/api/status").json()["stopped"]  # nothing happened
        same_origin = {"Origin": f"http://127.0.0.1:{port}", "Sec-Fetch-Site": "same-origin"}
        token = c.post("/api/session/lease", json={"name": "page"}, headers=same_origin)
        assert token.status_code == 200
        assert c.post("/api/stop").status_code == 200  # no Origin: no browser (curl)
        assert c.get("/api/status").json()["stopped"]
        # the Host check (DNS rebinding) on every HTTP route
        assert c.get("/api/status", headers={"Host": "evil.example"}).status_code == 400


def test_the_viser_port_refuses_a_foreign_host(data_dir: Path) -> None:
    with live_console(data_dir, viser=True, viser_port=free_port()) as base:
        with httpx.Client(timeout=5) as c:
            url = c.get(f"{base}/api/status").json()["viser"]["url"]
            page = c.get(url)
            assert page.status_code == 200 and b"<html" in page.content.lower()
            # its own process in the browser, not the console page's (viser_guard)
            assert page.headers["Origin-Agent-Cluster"] == "?1"
            r = c.get(url, headers={"Host": "evil.example"})
            assert r.status_code == 400 and b"<html" not in r.content.lower()
            port = int(url.rsplit(":", 1)[1])
        upgrade = (
            "Upgrade: websocket", "Connection: Upgrade", "Sec-WebSocket-Version: 13",
            "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==", "Sec-WebSocket-Protocol: viser-v1.1.1",
        )  # fmt: skip
        out, _ = _exchange(port, _head("GET", "/", port, "Origin: http://evil.example", *upgrade))
        assert _code(out) == 403, out


# --- item 5: slow clients are never dropped ---------------------------------------------
def test_idle_and_half_open_sockets_are_closed(base: str) -> None:
    port = _port(base)
    idle = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(50)]
    slow = socket.create_connection(("127.0.0.1", port), timeout=5)
    slow.sendall(b"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # a head never ended
    t0 = time.monotonic()
    for s in [*idle, slow]:
        try:
            assert s.recv(1) == b""  # closed by the server
        except ConnectionResetError:
            pass
        s.close()
    assert time.monotonic() - t0 < 3.0  # header_timeout_s = 1


def test_a_body_that_does_not_arrive_is_answered(base: str) -> None:
    port = _port(base)
    head = _head("POST", "/api/session/lease", port, "Content-Type: application/json")
    # 1e11 bytes declared, one sent: 413 at once (not 40 s of silence)
    out, took = _exchange(port, head[:-2] + b"Content-Length: 100000000000\r\n\r\n{")
    assert _code(out) == 413 and took < 1.0, out
    # 1000 declared, one sent: 408 once body_timeout_s (1 s) has passed
    out, took = _exchange(port, head[:-2] + b"Content-Length: 1000\r\n\r\n{")
    assert _code(out) == 408 and 0.9 < took < 3.0, (out, took)
    assert b"body_timeout_s" in out


def test_connections_beyond_the_bound_are_closed(data_dir: Path) -> None:
    with live_console(data_dir, max_connections=16, header_timeout_s=30.0) as base:
        port = _port(base)
        held = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(40)]
        try:
            time.sleep(0.5)  # uvicorn accepts them
            closed = 0
            for s in held:
                s.setblocking(False)
                try:
                    closed += s.recv(1) == b""
                except BlockingIOError:
                    pass
                except ConnectionResetError:
                    closed += 1
            assert closed >= 20, closed  # the newcomers over 16 (uvicorn's own sockets aside)
        finally:
            for s in held:
                s.close()
        with httpx.Client(base_url=base, timeout=5) as c:  # and the console serves again
            assert c.get("/api/status").status_code == 200


def test_streams_beyond_the_bound_are_refused(data_dir: Path) -> None:
    with live_console(data_dir, max_streams=4, max_ws_message_bytes=1024) as base:
        port = _port(base)
        upgrade = (
            "Upgrade: websocket", "Connection: Upgrade", "Sec-WebSocket-Version: 13",
            "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
        )  # fmt: skip
        held = []
        try:
            for _ in range(4):
                s = socket.create_connection(("127.0.0.1", port), timeout=5)
                s.sendall(_head("GET", "/ws/telemetry", port, *upgrade))
                assert _code(s.recv(4096)) == 101
                held.append(s)
            out, _ = _exchange(port, _head("GET", "/ws/telemetry", port, *upgrade))
            assert _code(out) == 403  # the fifth: refused at the handshake
            with httpx.Client(base_url=base, timeout=5) as c:
                r = c.get("/api/cameras/0/mjpeg")
                assert r.status_code == 503 and "max_streams" in r.json()["detail"]
        finally:
            for s in held:
                s.close()
        time.sleep(0.5)  # the server sees the four go (its next send fails)
        with connect(f"ws://127.0.0.1:{port}/ws/telemetry") as ws:  # room again
            ws.recv(timeout=5)
            ws.send("x" * 2000)  # over max_ws_message_bytes: closed, 1009
            with pytest.raises(ConnectionClosed) as closed:
                for _ in range(100):
                    ws.recv(timeout=5)
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009


# --- item 6: lax input -------------------------------------------------------------------
@pytest.mark.parametrize(
    ("method", "path", "body"),
    [
        ("POST", "/api/target", {"camera": "0", "u": 10, "v": 10}),
        ("POST", "/api/target", {"camera": True, "u": 10, "v": 10}),
        ("POST", "/api/target", {"camera": 1.0, "u": 10, "v": 10}),
        ("POST", "/api/target", {"camera": 0, "u": "10", "v": 10}),
        ("POST", "/api/target", {"point_mm": ["0", 0, -380]}),
        ("PUT", "/api/config", {"gain": "4"}),
        ("PUT", "/api/config", {"kalman": "yes"}),
        ("PUT", "/api/config", {"kalman": 1}),
        ("PUT", "/api/config", {"gain": 5e-324}),
        ("PUT", "/api/config", {"gain": 4, "extra": 1}),
        ("POST", "/api/trials", {"protocol": "static", "seed": "7"}),
        ("POST", "/api/trials", {"protocol": "static", "seed": 7.0}),
        ("POST", "/api/trials", {"protocol": "conveyor", "speed_mm_s": 5e-324}),
        ("POST", "/api/recording", {"on": True, "extra": 1}),
        ("POST", "/api/recording", {"on": "true"}),
        ("POST", "/api/preplan", {"spacing_xy_mm": "50"}),
        ("POST", "/api/session/lease", {"name": "evil\u202etxt.exe"}),
        ("POST", "/api/session/lease", {"name": "bell\x07"}),
        ("POST", "/api/session/lease", {"name": "line\u2028break"}),
        ("POST", "/api/session/lease", {"name": "   "}),
        ("POST", "/api/session/lease", {"name": "x", "takeover": "true"}),
    ],
)
def test_lax_input_is_refused(base: str, method: str, path: str, body: dict) -> None:
    with httpx.Client(base_url=base, timeout=5) as c:
        headers = {} if path == "/api/session/lease" else {"X-CSM-Lease": _lease(c)}
        r = c.request(method, path, json=body, headers=headers)
        assert r.status_code == 422, (body, r.text)
        json.dumps(r.json())  # a well-formed detail


def test_strict_input_still_takes_what_the_page_sends(base: str) -> None:
    with httpx.Client(base_url=base, timeout=5) as c:
        c.headers["X-CSM-Lease"] = _lease(c, "browser 3f2a — ünïcode")
        assert c.post("/api/target", json={"camera": 0, "u": 320, "v": 240.5}).is_success
        assert c.post("/api/target", json={"point_mm": [0, 0.5, -380]}).is_success
        config = c.get("/api/config").json()
        assert c.put("/api/config", json={**config, "gain": 3}).is_success
        assert c.post("/api/recording", json={"on": False}).is_success
