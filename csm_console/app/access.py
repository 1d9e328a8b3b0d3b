"""Who may move the robot, and from where.

Roles: a client is a read-only *monitor* when it says so (header ``X-CSM-Role: monitor``
or ``?role=monitor`` — a self-declared downgrade, e.g. a demo screen), or when it
connects from another host without the configured operator token (``X-CSM-Token`` or
``Authorization: Bearer``; ``?token=`` on WebSockets only); otherwise it is an *operator*.

Control lease: one operator at a time holds the :class:`ControlLease` (``POST
/api/session/lease``) and sends its token in ``X-CSM-Lease`` with every request that
moves the robot or changes what it will do (:func:`require_control`). A lease whose
heartbeats stop for ``lease_timeout_s`` is released and the robot is halted (category-1
stop, latched) by :class:`LeaseMonitor`. Any operator may stop, lease or not.

Transport checks (:class:`AccessGuard`, an ASGI middleware; docs/security.md): the
``Host`` header must name an allowed host (DNS rebinding), a WebSocket's ``Origin`` must
be absent or allowed (cross-site WebSocket hijacking), a request that changes anything
(POST, PUT, PATCH, DELETE; STOP included) must not come from another site
(:func:`cross_site`: CSRF), and control requests are rate limited (:class:`RateLimiter`):
the live lease's requests in a bucket of their own, every other client's by its address,
the lease's heartbeats and STOP never.
"""

from __future__ import annotations

import ipaddress
import logging
import math
import secrets
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Annotated, Any, Literal
from urllib.parse import urlsplit

from fastapi import Header, HTTPException, Request, Security, WebSocket, status
from fastapi.responses import JSONResponse
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer
from pydantic import SecretStr
from starlette.datastructures import Headers
from starlette.types import ASGIApp, Receive, Scope, Send

if TYPE_CHECKING:
    from csm_console.app.settings import Settings

__all__ = [
    "LEASE_HEADER",
    "TOKEN_HEADER",
    "AccessGuard",
    "BearerToken",
    "ControlLease",
    "LeaseEvent",
    "LeaseGrant",
    "LeaseHeader",
    "LeaseHeldError",
    "LeaseMonitor",
    "RateLimiter",
    "Role",
    "TokenHeader",
    "client_role",
    "cross_site",
    "given_token",
    "origin_allowed",
    "require_control",
    "require_operator",
]

log = logging.getLogger(__name__)

Role = Literal["operator", "monitor"]
LEASE_HEADER = "X-CSM-Lease"
NO_LEASE = "you do not hold the control lease: acquire it (or take over)"
MUTATING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
# never rate limited: a stop (and a jog's end) must always get through
UNLIMITED_PATHS = frozenset({"/api/stop", "/api/jog/stop"})
# nor, with the live lease's token, its heartbeat (the lease must not expire for it) and
# a held jog's refreshes (10 a second: the jog must not end for it)
HOLDER_UNLIMITED_PATHS = frozenset({"/api/session/heartbeat", "/api/jog"})
# Sec-Fetch-Site values of a request a page of this console made, or a person typed
SAME_SITE_FETCH = frozenset({"same-origin", "none"})


# --- roles ---------------------------------------------------------------------------------
def _is_loopback(host: str | None) -> bool:
    if host in (None, "testclient", "localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


TOKEN_HEADER = "X-CSM-Token"
TOKEN_HELP = (
    "the console's operator_token: required to operate from a non-loopback client "
    "(a loopback client is an operator without it)"
)
# The operator token as OpenAPI security schemes (the "Authorize" button of /docs and
# what generated clients send). Either is accepted; neither is required, since a
# loopback client operates without a token and anyone may read: client_role decides.
token_header = APIKeyHeader(
    name=TOKEN_HEADER, scheme_name="operatorToken", description=TOKEN_HELP, auto_error=False
)
bearer = HTTPBearer(scheme_name="operatorBearer", description=TOKEN_HELP, auto_error=False)
TokenHeader = Annotated[str | None, Security(token_header)]
BearerToken = Annotated[HTTPAuthorizationCredentials | None, Security(bearer)]


def given_token(conn: Request | WebSocket) -> str:
    """The operator token a client sent: ``X-CSM-Token``, else ``Authorization: Bearer``,
    else (WebSockets only: a browser cannot set their headers) ``?token=``."""
    token = conn.headers.get("x-csm-token")
    if token:
        return token
    scheme, _, credentials = conn.headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer" and credentials.strip():
        return credentials.strip()
    if conn.scope["type"] == "websocket":
        return conn.query_params.get("token") or ""
    return ""


def client_role(conn: Request | WebSocket) -> Role:
    """``"monitor"`` for a self-declared monitor or a remote client without the operator
    token; ``"operator"`` otherwise."""
    if conn.headers.get("x-csm-role") == "monitor" or conn.query_params.get("role") == "monitor":
        return "monitor"
    if _is_loopback(conn.client.host if conn.client else None):
        return "operator"
    secret: SecretStr | None = conn.app.state.settings.operator_token
    token = secret.get_secret_value() if secret is not None else ""
    if token and secrets.compare_digest(given_token(conn).encode(), token.encode()):
        return "operator"
    return "monitor"


def require_operator(
    request: Request, _token: TokenHeader = None, _bearer: BearerToken = None
) -> None:
    """Dependency: the caller has the operator role (403 for a monitor). Its parameters
    only declare the token's security schemes; :func:`client_role` reads the token."""
    if client_role(request) != "operator":
        raise HTTPException(
            status.HTTP_403_FORBIDDEN,
            "monitor mode is read-only: open the console as an operator to move the robot",
        )


# --- the control lease ---------------------------------------------------------------------
def _now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


@dataclass(frozen=True)
class LeaseEvent:
    """One entry of the lease history (``GET /api/status`` → ``control.events``)."""

    at: str
    kind: Literal["acquired", "released", "takeover", "expired"]
    holder: str
    previous: str | None = None


@dataclass(frozen=True)
class LeaseEnd:
    """How a lease stopped being valid (``GET /api/status`` → ``control.ended`` for the
    token the request sent), so that its page can say why without parsing prose."""

    kind: Literal["released", "takeover", "expired"]
    at: str
    holder: str  # whose lease it was
    by: str | None = None  # takeover: who took control
    timeout_s: float | None = None  # expired: the timeout that ran out

    def describe(self) -> str:
        if self.kind == "expired":
            return (
                f"it expired at {self.at}: no heartbeat for {self.timeout_s:g} s, "
                "so the robot was halted"
            )
        if self.kind == "takeover":
            return f"{self.by!r} took over control at {self.at}"
        return f"it was released at {self.at}"


@dataclass(frozen=True)
class LeaseGrant:
    """What ``POST /api/session/lease`` and the heartbeat return."""

    lease: str
    holder: str
    timeout_s: float


@dataclass
class _Holder:
    token: str
    name: str
    since: str
    deadline: float


class LeaseHeldError(RuntimeError):
    """Another operator holds a live lease (HTTP 409)."""

    def __init__(self, holder: str, since: str) -> None:
        super().__init__(
            f"{holder!r} has control (since {since}): ask them to release it, "
            'or take over with {"takeover": true}'
        )
        self.holder = holder


class ControlLease:
    """The single-operator control lease: one live holder at a time.

    Thread-safe (one lock). Deadlines use ``clock`` (``time.monotonic`` unless a test
    injects another); the times shown to people are wall-clock UTC. A lease past its
    deadline is no longer valid; :meth:`sweep` (the :class:`LeaseMonitor`, or the next
    acquire) releases it and calls ``on_expire`` with the holder's name, outside the lock.
    """

    HISTORY = 10
    _ENDED_KEPT = 32

    def __init__(
        self,
        timeout_s: float,
        *,
        clock: Callable[[], float] = time.monotonic,
        on_expire: Callable[[str], None] | None = None,
    ) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"lease timeout must be a positive number of seconds; got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self.clock = clock
        self.on_expire = on_expire
        self._lock = threading.Lock()
        self._holder: _Holder | None = None
        self._events: deque[LeaseEvent] = deque(maxlen=self.HISTORY)
        # why recent tokens stopped being valid, so their owners can be told
        self._ended: OrderedDict[str, LeaseEnd] = OrderedDict()

    # internals (call with the lock held)
    def _record(self, event: LeaseEvent) -> None:
        self._events.append(event)
        level = logging.WARNING if event.kind in ("takeover", "expired") else logging.INFO
        if event.kind == "takeover":
            log.log(level, "control lease: %r took over from %r", event.holder, event.previous)
        else:
            log.log(level, "control lease %s: %r", event.kind, event.holder)

    def _end(self, kind: Literal["released", "takeover", "expired"], at: str, **kw: Any) -> None:
        assert self._holder is not None
        end = LeaseEnd(kind, at, self._holder.name, **kw)
        self._ended[self._holder.token] = end
        while len(self._ended) > self._ENDED_KEPT:
            self._ended.popitem(last=False)
        self._holder = None

    def _live(self, token: str | None) -> _Holder | None:
        h = self._holder
        if h is None or token is None or self.clock() > h.deadline:
            return None
        return h if secrets.compare_digest(token.encode(), h.token.encode()) else None

    # public
    def sweep(self) -> str | None:
        """Release a lease whose heartbeats stopped; return its holder's name (and call
        ``on_expire`` with it), or None."""
        with self._lock:
            h = self._holder
            if h is None or self.clock() <= h.deadline:
                return None
            now = _now_iso()
            self._record(LeaseEvent(now, "expired", h.name))
            self._end("expired", now, timeout_s=self.timeout_s)
        if self.on_expire is not None:
            self.on_expire(h.name)
        return h.name

    def acquire(self, name: str, *, takeover: bool = False) -> LeaseGrant:
        """A new lease for ``name``.

        Raises:
            LeaseHeldError: another lease is live and ``takeover`` is false.
        """
        self.sweep()
        with self._lock:
            old = self._holder
            if old is not None and not takeover:
                raise LeaseHeldError(old.name, old.since)
            token = secrets.token_urlsafe(24)
            now = _now_iso()
            if old is not None:
                self._record(LeaseEvent(now, "takeover", name, previous=old.name))
                self._end("takeover", now, by=name)
            else:
                self._record(LeaseEvent(now, "acquired", name))
            self._holder = _Holder(token, name, now, self.clock() + self.timeout_s)
            return LeaseGrant(token, name, self.timeout_s)

    def heartbeat(self, token: str | None) -> LeaseGrant | None:
        """Extend the lease ``token`` by ``timeout_s``; None if it is not the live lease."""
        with self._lock:
            h = self._live(token)
            if h is None:
                return None
            h.deadline = self.clock() + self.timeout_s
            return LeaseGrant(h.token, h.name, self.timeout_s)

    def release(self, token: str | None) -> str | None:
        """Give the lease up; the holder's name, or None if ``token`` is not the live lease."""
        with self._lock:
            h = self._live(token)
            if h is None:
                return None
            now = _now_iso()
            self._record(LeaseEvent(now, "released", h.name))
            self._end("released", now)
            return h.name

    def holds(self, token: str | None) -> bool:
        """``token`` is the live lease."""
        with self._lock:
            return self._live(token) is not None

    def refusal(self, token: str | None) -> str:
        """Why ``token`` may not control the robot (the 409 detail)."""
        with self._lock:
            end = self._ended.get(token) if token else None
            h = self._holder
            parts = [NO_LEASE]
            if end:
                parts.append(f"your lease is no longer valid: {end.describe()}")
            elif token:
                parts.append(f"the {LEASE_HEADER} header names no live lease")
            else:
                parts.append(f"send the lease token in the {LEASE_HEADER} header")
            if h is not None and self.clock() <= h.deadline:
                parts.append(f"{h.name!r} has control")
            return ". ".join(parts)

    def status(self, token: str | None) -> dict[str, Any]:
        """``control`` of ``GET /api/status``: the holder, whether ``token`` holds it, since
        when, how ``token``'s lease ended (if it did), and the last events."""
        with self._lock:
            h = self._holder
            live = h is not None and self.clock() <= h.deadline
            end = self._ended.get(token) if token else None
            return {
                "holder": h.name if h is not None and live else None,
                "you": self._live(token) is not None,
                "since": h.since if h is not None and live else None,
                "timeout_s": self.timeout_s,
                "ended": None if end is None else vars(end).copy(),
                "events": [vars(e).copy() for e in self._events],
            }


LeaseHeader = Annotated[
    str | None,
    Header(
        alias=LEASE_HEADER,
        max_length=128,
        description="the control lease token from POST /api/session/lease",
    ),
]


def require_control(
    request: Request,
    lease_token: LeaseHeader = None,
    _token: TokenHeader = None,
    _bearer: BearerToken = None,
) -> None:
    """Dependency of every route that moves the robot or changes what it will do: the
    operator role (else 403) and the live control lease in ``X-CSM-Lease`` (else 409)."""
    require_operator(request)
    lease: ControlLease = request.app.state.lease
    if not lease.holds(lease_token):
        raise HTTPException(
            status.HTTP_409_CONFLICT, lease.refusal(lease_token), headers={"X-CSM-Control": "lost"}
        )


class LeaseMonitor:
    """A thread that sweeps the lease every ``interval_s`` (expiry → ``on_expire``)."""

    def __init__(self, lease: ControlLease, interval_s: float) -> None:
        self.lease = lease
        self.interval_s = interval_s
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lease-monitor", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._closing.set()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        while not self._closing.wait(self.interval_s):
            try:
                self.lease.sweep()
            except Exception:  # the monitor must outlive a failing halt
                log.exception("control lease: sweeping the lease failed")


# --- transport checks ----------------------------------------------------------------------
class RateLimiter:
    """A token bucket per client address: ``rate_per_s`` sustained, ``burst`` at once.
    ``rate_per_s == 0`` disables it. Keeps at most ``max_clients`` buckets."""

    def __init__(
        self,
        rate_per_s: float,
        burst: int,
        *,
        clock: Callable[[], float] = time.monotonic,
        max_clients: int = 4096,
    ) -> None:
        self.rate_per_s = rate_per_s
        self.burst = float(burst)
        self.clock = clock
        self.max_clients = max_clients
        self._lock = threading.Lock()
        self._buckets: OrderedDict[str, tuple[float, float]] = OrderedDict()  # tokens, at

    def allow(self, client: str) -> bool:
        """Take one token from ``client``'s bucket; False when it is empty."""
        if self.rate_per_s <= 0:
            return True
        with self._lock:
            now = self.clock()
            tokens, at = self._buckets.pop(client, (self.burst, now))
            tokens = min(self.burst, tokens + (now - at) * self.rate_per_s)
            ok = tokens >= 1.0
            self._buckets[client] = (tokens - 1.0 if ok else tokens, now)
            while len(self._buckets) > self.max_clients:
                self._buckets.popitem(last=False)
            return ok


def split_host(value: str) -> tuple[str, int | None] | None:
    """``Host`` header → (host, port), IPv6 in brackets; None if malformed."""
    value = value.strip().lower()
    if value.startswith("["):
        end = value.find("]")
        if end < 0:
            return None
        host, rest = value[: end + 1], value[end + 1 :]
        if rest and not rest.startswith(":"):
            return None
        port_text = rest[1:] if rest else ""
    else:
        host, _, port_text = value.partition(":")
        if ":" in port_text:
            return None
    if not host:
        return None
    if not port_text:
        return host, None
    if not port_text.isdigit() or len(port_text) > 5:
        return None
    return host, int(port_text)


def host_allowed(value: str | None, allowed: frozenset[str]) -> bool:
    """The ``Host`` header names one of ``allowed`` ("*" allows any)."""
    if "*" in allowed:
        return True
    parsed = split_host(value or "")
    return parsed is not None and parsed[0] in allowed


def origin_allowed(origin: str | None, settings: Settings, server_port: int | None = None) -> bool:
    """A WebSocket ``Origin``: absent (a non-browser client), listed in
    ``allowed_origins``, or http(s)://<an allowed host>[:<the app's port>]."""
    if origin is None:
        return True
    origin = origin.strip().lower()
    if origin in {o.lower().rstrip("/") for o in settings.allowed_origins}:
        return True
    try:
        parts = urlsplit(origin)
        port = parts.port
    except ValueError:
        return False
    if parts.scheme not in ("http", "https") or parts.path not in ("", "/") or parts.query:
        return False
    parsed = split_host(parts.netloc)
    if parsed is None or not host_allowed(parsed[0], settings.trusted_hosts):
        return False
    port = port if port is not None else (443 if parts.scheme == "https" else 80)
    ports = {p for p in (settings.port, server_port) if p}
    return port in ports


def cross_site(headers: Headers, settings: Settings, server_port: int | None) -> str | None:
    """Why a request that changes something comes from another site (None: it does not).

    A browser names the site that made a request in ``Sec-Fetch-Site`` (refused unless
    ``same-origin`` or ``none``: another port of this host is ``same-site``, and refused
    too) and its origin in ``Origin`` (refused unless :func:`origin_allowed`; ``null``,
    a sandboxed page's, is refused). A client that sends neither is no browser (curl, a
    script, the tests): CSRF needs a browser, so it is allowed.
    """
    site = headers.get("sec-fetch-site")
    if site is not None and site.strip().lower() not in SAME_SITE_FETCH:
        return f"Sec-Fetch-Site: {site}"
    origin = headers.get("origin")
    if not origin_allowed(origin, settings, server_port):
        return f"Origin {origin!r}"
    return None


class AccessGuard:
    """ASGI middleware: the ``Host`` check (HTTP 400, WebSocket closed with 1008), the
    WebSocket ``Origin`` check (closed with 1008 before accepting: the handshake gets
    403), the cross-site check of every request that changes something (:func:`cross_site`,
    403) and the rate limit of control requests under ``/api`` (429), per lease or client
    (see the module's docstring)."""

    def __init__(
        self, app: ASGIApp, settings: Settings, limiter: RateLimiter, lease: ControlLease
    ) -> None:
        self.app = app
        self.settings = settings
        self.limiter = limiter
        self.lease = lease
        self.hosts = settings.trusted_hosts

    def _bucket(self, scope: Scope, headers: Headers) -> str | None:
        """The rate bucket of a control request; None: it is not limited."""
        path = scope["path"]
        if path in UNLIMITED_PATHS:
            return None
        token = headers.get(LEASE_HEADER.lower())
        if token and self.lease.holds(token[:128]):
            return None if path in HOLDER_UNLIMITED_PATHS else f"lease {token[:128]}"
        client = scope.get("client")
        return f"client {client[0]}" if client else "client unknown"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        host = headers.get("host")
        if not host_allowed(host, self.hosts):
            why = (
                f"Host {host!r} is not allowed: open the console by one of its allowed "
                f"names ({', '.join(sorted(self.hosts))}) or add it to allowed_hosts"
            )
            await self._refuse(scope, receive, send, 400, why)
            return
        server = scope.get("server")
        port = server[1] if server and len(server) > 1 else None
        if kind == "websocket":
            origin = headers.get("origin")
            if not origin_allowed(origin, self.settings, port):
                log.warning("refused a WebSocket to %s from Origin %r", scope["path"], origin)
                await self._refuse(scope, receive, send, 403, f"Origin {origin!r} is not allowed")
                return
        elif scope["method"] in MUTATING:
            foreign = cross_site(headers, self.settings, port)
            if foreign is not None:
                log.warning(
                    "refused a cross-site %s %s (%s)", scope["method"], scope["path"], foreign
                )
                detail = (
                    f"cross-site request refused ({foreign}): only the console's own pages "
                    "(or a client that is no browser) may change anything"
                )
                await self._refuse(scope, receive, send, 403, detail)
                return
            bucket = self._bucket(scope, headers) if scope["path"].startswith("/api/") else None
            if bucket is not None and not self.limiter.allow(bucket):
                response = JSONResponse(
                    {
                        "detail": (
                            "too many control requests from this client "
                            f"(limit {self.limiter.rate_per_s:g}/s, burst "
                            f"{self.limiter.burst:g}): slow down and retry in a moment"
                        )
                    },
                    status_code=429,
                    headers={"Retry-After": "1"},
                )
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)

    @staticmethod
    async def _refuse(scope: Scope, receive: Receive, send: Send, code: int, why: str) -> None:
        if scope["type"] == "websocket":
            # closing before accepting makes the server reject the handshake (HTTP 403)
            await send({"type": "websocket.close", "code": 1008, "reason": why[:120]})
        else:
            await JSONResponse({"detail": why}, status_code=code)(scope, receive, send)
