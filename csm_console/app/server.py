"""The console's web server: uvicorn, with the limits a slow or idle client meets.

uvicorn (0.57) bounds a request's head (16 KiB, ``h11_max_incomplete_event_size``) and
the idle time between requests (``timeout_keep_alive``), but not the time a client may
take to send a head: a socket that connects and sends nothing, or a head a byte at a
time, stays open for ever. :class:`HeadDeadlineProtocol` closes a connection whose next
request's head is not complete within ``header_timeout_s`` of the connection (or of the
previous response), and any connection beyond ``max_connections`` at once. The body's
own deadline and size are :class:`csm_console.app.edge.BodyLimit`'s (a 408 or 413 the client reads).

uvicorn's ``limit_concurrency`` is not used: it answers 503 to *every* request while the
count is reached, the operator's heartbeats included; closing the connections over the
bound refuses only the newcomers.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any, ClassVar

import h11
import uvicorn
from uvicorn.protocols.http.h11_impl import H11Protocol

from csm_console.app.settings import Settings

__all__ = ["HeadDeadlineProtocol", "server_config"]

log = logging.getLogger(__name__)


class HeadDeadlineProtocol(H11Protocol):
    """uvicorn's h11 protocol with a deadline on every request's head and a bound on the
    connections open at once (class attributes: :func:`server_config` sets them)."""

    header_timeout_s: ClassVar[float] = 5.0
    max_connections: ClassVar[int] = 1000

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._head_deadline: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        if len(self.connections) > self.max_connections:
            log.warning("refused a connection: %d open (max_connections)", len(self.connections))
            transport.abort()
            return
        self._arm_head_deadline()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm_head_deadline()
        super().connection_lost(exc)

    def handle_events(self) -> None:
        super().handle_events()
        if self.conn.their_state is not h11.IDLE:  # a head is in: the app has the request
            self._disarm_head_deadline()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._arm_head_deadline()  # the next request's head (keep-alive closes idle ones)

    def _arm_head_deadline(self) -> None:
        self._disarm_head_deadline()
        if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
            self._head_deadline = self.loop.call_later(self.header_timeout_s, self._head_late)

    def _disarm_head_deadline(self) -> None:
        if self._head_deadline is not None:
            self._head_deadline.cancel()
            self._head_deadline = None

    def _head_late(self) -> None:
        self._head_deadline = None
        # still waiting for a head on this protocol (not upgraded to a WebSocket)
        if (
            self.conn.their_state is h11.IDLE
            and not self.transport.is_closing()
            and self.transport.get_protocol() is self
        ):
            self.transport.close()


def server_config(app: Any, settings: Settings, **overrides: Any) -> uvicorn.Config:
    """The uvicorn configuration of ``app`` under ``settings``' limits (``overrides``:
    other uvicorn options, e.g. ``log_level``)."""
    protocol = type(
        "HeadDeadlineProtocol",
        (HeadDeadlineProtocol,),
        {
            "header_timeout_s": settings.header_timeout_s,
            "max_connections": settings.max_connections,
        },
    )
    options: dict[str, Any] = {
        "host": settings.host,
        "port": settings.port,
        "http": protocol,
        "timeout_keep_alive": settings.keep_alive_s,
        "ws_max_size": settings.max_ws_message_bytes,
        "log_level": "warning",
        # streams (MJPEG, WebSockets) never end by themselves: give them 3 s at shutdown
        "timeout_graceful_shutdown": 3,
        **overrides,
    }
    return uvicorn.Config(app, **options)
