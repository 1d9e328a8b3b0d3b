"""Access control: the control lease, the Host and Origin checks, the rate limit."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from csm_console.app.access import ControlLease, RateLimiter, origin_allowed, split_host
from csm_console.app.main import create_app
from csm_console.app.settings import Settings
from tests.app.conftest import acquire_lease, console_settings, operator_client, wait_for

POINT_MM = [20.0, 30.0, -380.0]
NO_LEASE = "you do not hold the control lease: acquire it (or take over)"
# every route that moves the robot or changes what it will do
CONTROL_ROUTES = [
    ("post", "/api/preplan", {}),
    ("post", "/api/preplan/cancel", None),
    ("post", "/api/preplan/load", {}),
    ("post", "/api/target", {"marker": "ring"}),
    ("delete", "/api/target", None),
    ("post", "/api/tracking/start", None),
    ("post", "/api/tracking/stop", None),
    ("post", "/api/reset", None),
    ("put", "/api/config", {"controller": "paper"}),
    ("post", "/api/trials", {"protocol": "static"}),
    ("post", "/api/trials/cancel", None),
    ("delete", "/api/trials/1", None),
]


def _control(client: TestClient, token: str | None = None) -> dict:
    headers = {"X-CSM-Lease": token} if token is not None else None
    r = client.get("/api/status", headers=headers)
    assert r.status_code == 200, r.text
    control: dict = r.json()["control"]
    return control


# --- the lease -----------------------------------------------------------------------------
def test_a_second_operator_gets_409_until_it_takes_over(client: TestClient, caplog) -> None:
    first = client.headers["X-CSM-Lease"]
    control = _control(client)
    assert (control["holder"], control["you"], control["timeout_s"]) == ("pytest", True, 600.0)
    assert control["since"].endswith("+00:00")
    r = client.post("/api/session/lease", json={"name": "second desk"})
    assert r.status_code == 409
    assert "'pytest' has control" in r.json()["detail"] and "takeover" in r.json()["detail"]
    assert _control(client)["holder"] == "pytest"

    with caplog.at_level(logging.WARNING, logger="csm_console.app.access"):
        second = acquire_lease(client, "second desk", takeover=True)
    assert second != first
    assert any(
        "second desk" in rec.getMessage() and "took over" in rec.getMessage()
        for rec in caplog.records
        if rec.levelno == logging.WARNING
    )
    control = _control(client, second)
    assert control["holder"] == "second desk" and control["you"]
    assert not _control(client, first)["you"]
    kinds = [(e["kind"], e["holder"], e["previous"]) for e in control["events"]]
    assert kinds[-2:] == [("acquired", "pytest", None), ("takeover", "second desk", "pytest")]

    # the revoked lease moves nothing and is told why
    r = client.post("/api/target", json={"marker": "ring"}, headers={"X-CSM-Lease": first})
    assert r.status_code == 409 and r.headers["X-CSM-Control"] == "lost"
    detail = r.json()["detail"]
    assert detail.startswith(NO_LEASE) and "'second desk' took over" in detail
    r = client.post("/api/session/heartbeat", headers={"X-CSM-Lease": first})
    assert r.status_code == 409 and "took over" in r.json()["detail"]
    assert client.post("/api/target", json={"marker": "ring"}).status_code == 200  # new lease


def test_every_control_route_needs_the_lease_but_any_operator_may_stop(
    client: TestClient,
) -> None:
    for token in ("", "not-a-lease"):
        for method, path, body in CONTROL_ROUTES:
            r = client.request(method, path, json=body, headers={"X-CSM-Lease": token})
            assert r.status_code == 409, (path, r.text)
            assert r.json()["detail"].startswith(NO_LEASE)
    del client.headers["X-CSM-Lease"]
    r = client.post("/api/tracking/start")
    assert r.status_code == 409 and "X-CSM-Lease header" in r.json()["detail"]
    st = client.get("/api/status").json()
    assert st["target"]["mode"] == "none" and st["control"]["holder"] == "pytest"
    assert not st["control"]["you"]
    assert client.post("/api/stop").status_code == 200  # no lease needed to stop
    wait_for(lambda: client.get("/api/status").json()["stopped"], 5.0)


def test_heartbeat_and_release(client: TestClient) -> None:
    r = client.post("/api/session/heartbeat")
    assert r.status_code == 200 and r.json()["holder"] == "pytest"
    assert r.json()["lease"] == client.headers["X-CSM-Lease"]
    r = client.delete("/api/session/lease")
    assert r.status_code == 200 and "released" in r.json()["detail"]
    assert "halted" not in r.json()["detail"] and not client.get("/api/status").json()["stopped"]
    control = _control(client)
    assert control["holder"] is None and not control["you"]
    assert control["events"][-1]["kind"] == "released"
    r = client.post("/api/session/heartbeat")
    assert r.status_code == 409 and "released" in r.json()["detail"]
    assert client.delete("/api/session/lease").status_code == 409
    acquire_lease(client, "again")  # free again: no takeover needed
    assert _control(client)["holder"] == "again"


def test_a_monitor_cannot_hold_the_lease(client: TestClient) -> None:
    monitor = {"X-CSM-Role": "monitor"}
    for method, path, body in (
        ("post", "/api/session/lease", {"name": "demo screen"}),
        ("post", "/api/session/lease", {"name": "demo screen", "takeover": True}),
        ("post", "/api/session/heartbeat", None),
        ("delete", "/api/session/lease", None),
    ):
        r = client.request(method, path, json=body, headers=monitor)
        assert r.status_code == 403, (path, r.text)
    # the monitor sees who holds control (the lease header it echoes proves nothing)
    control = client.get("/api/status", headers=monitor).json()["control"]
    assert control["holder"] == "pytest"


@pytest.mark.parametrize(
    "body",
    [
        {"name": ""},
        {"name": "x" * 41},
        {"name": "line\nbreak"},
        {"name": "ok", "takeover": "maybe"},
        {"name": "ok", "extra": 1},
        {},
    ],
)
def test_bad_lease_requests(client: TestClient, body: dict) -> None:
    r = client.post("/api/session/lease", json={**body})
    assert r.status_code == 422, r.text
    assert _control(client)["holder"] == "pytest"


def _telemetry_state(client: TestClient) -> str:
    state: str = client.get("/api/status").json()["state"]
    return state


def test_a_lease_without_heartbeats_halts_the_robot(data_dir: Path) -> None:
    timeout = 1.0
    settings = console_settings(data_dir, lease_timeout_s=timeout)
    with operator_client(create_app(settings)) as client:
        r = client.post("/api/target", json={"point_mm": POINT_MM})
        assert r.status_code == 200, r.text
        assert client.post("/api/tracking/start").status_code == 200
        # heartbeats keep it alive well past the timeout
        for _ in range(8):
            time.sleep(0.3)
            assert client.post("/api/session/heartbeat").status_code == 200
        st = client.get("/api/status").json()
        assert st["tracking"]["active"] and not st["stopped"], st["state"]
        assert st["control"]["you"]

        # the heartbeats stop: within the timeout + 1 s the robot is stopping or stopped
        silent_at = time.monotonic()
        wait_for(lambda: _telemetry_state(client) in ("stopping", "stopped"), timeout + 1.0)
        assert time.monotonic() - silent_at > 0.8 * timeout  # not before the timeout
        st = client.get("/api/status").json()
        assert st["stopped"] and not st["tracking"]["active"]  # latched until reset
        assert st["control"]["holder"] is None
        assert st["control"]["events"][-1]["kind"] == "expired"
        r = client.post("/api/reset")
        assert r.status_code == 409 and "expired" in r.json()["detail"]
        acquire_lease(client, "back")  # free: no takeover needed
        wait_for(lambda: _telemetry_state(client) == "stopped", 5.0)
        assert client.post("/api/reset").status_code == 200


def test_the_telemetry_socket_keeps_the_lease_while_the_page_is_connected(
    data_dir: Path,
) -> None:
    """A background tab's timers are throttled but it still gets telemetry: its lease
    messages over that socket keep control; closing the socket lets the lease expire."""
    timeout = 1.0
    settings = console_settings(data_dir, lease_timeout_s=timeout)
    with operator_client(create_app(settings)) as client:
        token = client.headers["X-CSM-Lease"]
        with client.websocket_connect("/ws/telemetry") as ws:
            deadline = time.monotonic() + 3 * timeout  # no REST heartbeat at all
            while time.monotonic() < deadline:
                ws.receive_json()
                ws.send_text(json.dumps({"lease": token}))
                ws.send_text("not json")  # ignored
            assert client.get("/api/status").json()["control"]["you"]
        silent_at = time.monotonic()
        wait_for(lambda: client.get("/api/status").json()["control"]["holder"] is None, 3.0)
        assert time.monotonic() - silent_at > 0.5 * timeout


def test_control_lease_times_out_on_its_clock() -> None:
    now = [100.0]
    expired: list[str] = []
    lease = ControlLease(3.0, clock=lambda: now[0], on_expire=expired.append)
    token = lease.acquire("a").lease
    now[0] += 2.9
    assert lease.heartbeat(token) is not None and lease.sweep() is None
    now[0] += 2.9
    assert lease.holds(token) and lease.sweep() is None
    now[0] += 0.2  # 3.1 s without a heartbeat
    assert not lease.holds(token) and lease.heartbeat(token) is None
    assert lease.status(token)["holder"] is None  # past its deadline, even before a sweep
    assert lease.sweep() == "a" and expired == ["a"]
    assert lease.sweep() is None and expired == ["a"]
    assert "expired" in lease.refusal(token)
    # an acquire after an unswept expiry still halts for the old holder
    lease.acquire("b")
    now[0] += 10
    lease.acquire("c")
    assert expired == ["a", "b"]
    assert len(lease.status(None)["events"]) <= ControlLease.HISTORY
    with pytest.raises(ValueError):
        ControlLease(float("nan"))


# --- Host, Origin --------------------------------------------------------------------------
def test_host_header_allowlist(client: TestClient) -> None:
    for host in ("127.0.0.1:8000", "localhost", "[::1]:8000", "LOCALHOST:1234", "testserver"):
        assert client.get("/api/status", headers={"Host": host}).status_code == 200, host
    for host in ("evil.example", "evil.example:8000", "127.0.0.1.evil.example", "", "[::1"):
        r = client.get("/api/status", headers={"Host": host})
        assert r.status_code == 400, host
        assert "allowed_hosts" in r.json()["detail"]
    r = client.post("/api/stop", headers={"Host": "rebound.example"})
    assert r.status_code == 400 and not client.get("/api/status").json()["stopped"]
    with (
        pytest.raises(WebSocketDisconnect) as exc,
        client.websocket_connect("/ws/telemetry", headers={"Host": "evil.example"}) as ws,
    ):
        ws.receive_json()
    assert exc.value.code == 1008
    assert Settings().trusted_hosts == {"127.0.0.1", "localhost", "[::1]"}
    assert "testserver" not in Settings().allowed_hosts  # tests add it, not the defaults
    assert Settings(host="::1").trusted_hosts >= {"[::1]"}
    assert "0.0.0.0" not in Settings(host="0.0.0.0").trusted_hosts
    with pytest.raises(ValueError):
        Settings(allowed_hosts=("example.com:80",))


@pytest.mark.parametrize("path", ["/ws/telemetry", "/ws/camera/0"])
def test_websocket_origin_check(client: TestClient, path: str) -> None:
    for origin in (
        "http://evil.example",
        "https://evil.example:8000",
        "http://127.0.0.1:9999",  # another service on this machine
        "http://127.0.0.1.evil.example:8000",
        "null",
        "file://",
    ):
        with (
            pytest.raises(WebSocketDisconnect) as exc,
            client.websocket_connect(path, headers={"Origin": origin}) as ws,
        ):
            ws.receive_bytes()
        assert exc.value.code == 1008, origin
    for headers in (
        {"Origin": "http://127.0.0.1:8000"},  # settings.port
        {"Origin": "http://testserver"},  # the server's own port (80)
        {},  # no Origin: not a browser
    ):
        with client.websocket_connect(path, headers=headers) as ws:
            assert ws.receive()["type"] == "websocket.send"


def test_origin_rules() -> None:
    s = Settings(port=8000, allowed_origins=("https://console.lab.example",))
    assert origin_allowed(None, s)
    assert origin_allowed("http://localhost:8000", s)
    assert origin_allowed("http://[::1]:8000", s)
    assert origin_allowed("https://console.lab.example", s)
    assert origin_allowed("http://localhost:5173", s, server_port=5173)
    for bad in ("http://localhost", "http://localhost:8001", "ws://localhost:8000", "http://x"):
        assert not origin_allowed(bad, s), bad
    assert not origin_allowed("http://localhost:99999", s)
    assert split_host("[::1]:80") == ("[::1]", 80) and split_host("a:b:c") is None


# --- rate limit ----------------------------------------------------------------------------
def test_control_requests_are_rate_limited(data_dir: Path) -> None:
    settings = console_settings(data_dir, rate_limit_per_s=0.5, rate_limit_burst=5)
    with operator_client(create_app(settings), lease=False) as client:
        acquire_lease(client)  # 1 of the client's bucket; the lease's own bucket next
        codes = [client.delete("/api/target").status_code for _ in range(7)]
        assert codes[:5] == [200] * 5 and codes[5:] == [429, 429]
        r = client.delete("/api/target")
        assert r.status_code == 429 and "too many control requests" in r.json()["detail"]
        assert r.headers["Retry-After"] == "1"
        for _ in range(10):  # reads are not limited, nor the lease's heartbeats, nor a stop
            assert client.get("/api/status").status_code == 200
            assert client.post("/api/session/heartbeat").status_code == 200
        assert client.post("/api/stop").status_code == 200
        # another client's bucket is its address's: without the lease, 4 more tokens
        codes = [
            client.post("/api/tracking/stop", headers={"X-CSM-Lease": "x"}).status_code
            for _ in range(5)
        ]
        assert codes[-1] == 429 and 429 not in codes[:4]


def test_token_bucket() -> None:
    now = [0.0]
    limiter = RateLimiter(2.0, 3, clock=lambda: now[0], max_clients=2)
    assert [limiter.allow("a") for _ in range(4)] == [True, True, True, False]
    assert limiter.allow("b")  # per client
    now[0] += 0.5  # one token back
    assert limiter.allow("a") and not limiter.allow("a")
    assert RateLimiter(0, 1).allow("x")  # 0 disables


# --- bodies --------------------------------------------------------------------------------
def test_a_body_where_none_is_expected_is_no_500(client: TestClient) -> None:
    for path in ("/api/tracking/stop", "/api/preplan/cancel", "/api/session/heartbeat"):
        for content, ctype in (("garbage", "application/json"), ('{"a": 1}', "text/plain")):
            r = client.post(path, content=content, headers={"content-type": ctype})
            assert r.status_code < 500, (path, r.text)
    for content in ("garbage", "[1, 2]", '{"spacing_xy_mm": NaN}', '{"spacing_xy_mm": 1e999}'):
        r = client.post(
            "/api/preplan", content=content, headers={"content-type": "application/json"}
        )
        assert r.status_code == 422, (content, r.text)
    assert client.get("/api/trials/99999999999999999999999").status_code == 422
