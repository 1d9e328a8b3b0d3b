"""Fuzz every operation of the OpenAPI schema (schemathesis, in process) on the running
console: no request may get a 5xx, and the robot must not move.

"Must not move" is checked on the simulated robot itself (its true joint speeds and
angles, sampled every few ms by a watcher thread), in two passes:

1. without the control lease, while the robot could move (pre-plan loaded, a target
   set, not stopped): every request that moves or changes something must be refused —
   only a lease of the fuzzer's own (which it never gets to use) may be granted;
2. with the lease but the stop latched (reset left out): requests reach the
   validators and the runtime, and the latch keeps the robot still.

CSM_FUZZ_EXAMPLES (default 15) sets the examples per operation and generation mode
(positive: valid by the schema; negative: invalid) in pass 1, half as many in pass 2,
where most requests wait a control cycle for the runtime.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, reject, settings

from csm_console.app.main import create_app
from tests.app.conftest import acquire_lease, console_settings, operator_client, wait_for

schemathesis = pytest.importorskip("schemathesis")
from schemathesis import GenerationMode  # noqa: E402

EXAMPLES = int(os.environ.get("CSM_FUZZ_EXAMPLES", "15"))
MUTATING = {"POST", "PUT", "PATCH", "DELETE"}
# may succeed without the lease: the fuzzer's own lease (it never learns the token)
# granted to anyone: taking the lease, and ending a jog (like STOP, it can only bring the
# robot to rest; the robot watch still checks that nothing moved)
GRANTED_WITHOUT_LEASE = {("POST", "/api/session/lease"), ("POST", "/api/jog/stop")}
# left out of the pass with the lease: they would unlatch the stop or drop the lease
NOT_WITH_LEASE = {
    ("POST", "/api/reset"),
    ("POST", "/api/session/lease"),
    ("POST", "/api/session/heartbeat"),
    ("DELETE", "/api/session/lease"),
}
# never-ending responses (TestClient would wait for their end): tests/app/routes/test_mjpeg.py
STREAMS = {("GET", "/api/cameras/{camera}/mjpeg")}
GARBAGE_BODIES = [b"garbage", b"[]", b"{}", b'{"x": NaN}', b"\xff\xfe", b"null"]


class MotionWatch:
    """Samples the simulated robot's true joint speeds and angles on a thread."""

    def __init__(self, robot: Any) -> None:
        self.robot = robot
        self.theta0 = robot.theta.copy()
        self.max_omega = 0.0
        self.max_dtheta = 0.0
        self.samples = 0
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._closing.wait(0.005):
            self.check()

    def check(self) -> None:
        self.max_omega = max(self.max_omega, float(np.abs(self.robot.omega).max()))
        self.max_dtheta = max(self.max_dtheta, float(np.abs(self.robot.theta - self.theta0).max()))
        self.samples += 1

    @contextmanager
    def running(self) -> Iterator[MotionWatch]:
        self._thread.start()
        try:
            yield self
        finally:
            self._closing.set()
            self._thread.join(timeout=2.0)
            self.check()

    def assert_still(self, what: str) -> None:
        assert self.max_omega == 0.0 and self.max_dtheta == 0.0, (
            f"the robot moved ({what}): max |ω| {self.max_omega} rad/s, "
            f"max |Δθ| {self.max_dtheta} rad"
        )


def _send(client: TestClient, kwargs: dict[str, Any]) -> httpx.Response:
    """A schemathesis case's requests-style kwargs, sent with starlette's TestClient."""
    content = kwargs.get("data")
    if isinstance(content, str):
        content = content.encode()
    try:
        return client.request(
            kwargs["method"],
            kwargs["url"],
            headers=kwargs.get("headers"),
            params=kwargs.get("params") or None,
            json=kwargs["json"] if "json" in kwargs else None,
            content=content,
        )
    except (UnicodeEncodeError, httpx.InvalidURL, httpx.LocalProtocolError):
        reject()  # a request the HTTP client cannot even send


@dataclass
class Pass:
    """One fuzzing pass: the client, the lease it sends (None: none), the robot watch,
    the examples per operation and mode, and a tally of (operation, status)."""

    client: TestClient
    lease: str | None
    watch: MotionWatch
    examples: int
    seen: dict[str, int] = field(default_factory=dict)

    def refused(self, method: str, path: str) -> bool:
        """Whether the request must be refused (no lease, and it would change something)."""
        return (
            self.lease is None
            and method in MUTATING
            and (method, path) not in GRANTED_WITHOUT_LEASE
        )

    def check(self, method: str, path: str, r: httpx.Response) -> None:
        key = f"{method} {path} {r.status_code}"
        self.seen[key] = self.seen.get(key, 0) + 1
        assert r.status_code < 500, (method, path, r.status_code, r.text)
        if self.refused(method, path):
            assert r.status_code >= 400, (method, path, "granted without the lease", r.text)
        self.watch.check()

    def operation(self, op: Any, mode: GenerationMode) -> None:
        method, path = op.method.upper(), op.path
        headers = {"X-CSM-Lease": self.lease} if self.lease else None

        @settings(
            max_examples=self.examples,
            deadline=None,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        @given(case=op.as_strategy(generation_mode=mode))
        def run(case: Any) -> None:
            kwargs = case.as_transport_kwargs(base_url="http://testserver", headers=headers)
            self.check(method, path, _send(self.client, kwargs))

        run()

    def run(self, operations: list[Any]) -> None:
        for op in operations:
            inputs = (op.path_parameters, op.headers, op.query, op.cookies, op.body)
            self.operation(op, GenerationMode.POSITIVE)
            if any(len(x) for x in inputs):  # else there is nothing to make invalid
                self.operation(op, GenerationMode.NEGATIVE)
            method = op.method.upper()
            if method in MUTATING:  # bodies that are not JSON, or not the right JSON
                url = op.path.replace("{trial_id}", "1")
                headers = {"content-type": "application/json"}
                if self.lease:
                    headers["X-CSM-Lease"] = self.lease
                for body in GARBAGE_BODIES:
                    r = self.client.request(method, url, content=body, headers=headers)
                    self.check(method, op.path, r)


@pytest.mark.timeout(300)  # ≈ 25 s alone (CSM_FUZZ_EXAMPLES=15); minutes on a busy VM
def test_fuzz_every_operation(data_dir: Path) -> None:
    settings_ = console_settings(data_dir, rate_limit_per_s=0.0)  # the fuzzer is fast
    app = create_app(settings_)
    with operator_client(app) as client:
        runtime = app.state.runtime
        # a robot that could move: pre-plan loaded, a target set, not stopped
        r = client.post("/api/target", json={"point_mm": [20.0, 30.0, -380.0]})
        assert r.status_code == 200, r.text
        schema = schemathesis.openapi.from_dict(client.get("/openapi.json").json())
        operations = [
            op
            for op in (result.ok() for result in schema.get_all_operations())
            if (op.method.upper(), op.path) not in STREAMS
        ]
        assert len(operations) >= 20
        fuzzer = client  # its portal, not one per request
        lease = fuzzer.headers.pop("X-CSM-Lease")  # pass 1 sends none of its own
        watch = MotionWatch(runtime.rig.robot)
        started = time.monotonic()
        with watch.running():
            # 1. without the lease (the fuzzer's X-CSM-Lease values are random)
            no_stop = [op for op in operations if op.path != "/api/stop"]
            first = Pass(fuzzer, None, watch, EXAMPLES)
            first.run(no_stop)
            print(f"fuzz without the lease: {time.monotonic() - started:.1f} s")
            st = client.get("/api/status").json()
            assert not st["stopped"] and st["target"]["mode"] == "pixels"  # nothing changed
            assert (
                st["control"]["holder"] != "pytest"
                or client.post("/api/session/heartbeat", headers={"X-CSM-Lease": lease}).status_code
                == 200
            )  # the fuzzer may have taken it over, never used it
            watch.assert_still("without the lease")

            # 2. with the lease, the stop latched
            token = acquire_lease(client, "fuzz", takeover=True)
            fuzzer.headers.pop("X-CSM-Lease")  # sent by the pass itself
            assert client.post("/api/stop").status_code == 200
            wait_for(lambda: client.get("/api/status").json()["state"] == "stopped", 5.0)
            with_lease = [
                op for op in operations if (op.method.upper(), op.path) not in NOT_WITH_LEASE
            ]
            second = Pass(fuzzer, token, watch, max(1, EXAMPLES // 2))
            second.run(with_lease)
            assert client.get("/api/status").json()["stopped"]
        watch.assert_still("with the lease, stop latched")
        assert watch.samples > 100
        seen = {
            k: first.seen.get(k, 0) + second.seen.get(k, 0) for k in {*first.seen, *second.seen}
        }
        print(f"fuzz: {sum(seen.values())} requests in {time.monotonic() - started:.1f} s")
        for key in sorted(seen):
            print(f"  {key}: {seen[key]}")
