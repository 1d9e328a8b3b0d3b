"""viser's own port behind the console's Host and Origin checks (docs/security.md).

viser (1.1) serves the 3D view's page and its WebSocket on a port of its own, from a
``websockets`` server that it starts in a thread of its own, and checks neither the
``Host`` header nor the ``Origin``: a page of evil.example whose name is rebound to
127.0.0.1 could load it and read the scene (DNS rebinding), and any page could open its
WebSocket. viser has no hook for that, but its server is ``websockets``'
``serve(..., process_request=...)``: :func:`viser_host_check` puts the console's checks
in front of viser's own ``process_request`` while a ``ViserServer`` starts (its
constructor returns once the server is bound, so the hook is in place for its life).

A refused request gets 400 (a foreign Host) or 403 (a WebSocket from a foreign
Origin) before viser sees it.

Every page viser serves also says ``Origin-Agent-Cluster: ?1``. The console's page embeds
it in an iframe, and viser's port is another origin of the same site, so Chromium would
otherwise run it in the page's own process. It would share the page's main thread and
compositor, and each of its software-WebGL frames would hold the camera views back (a
3 fps page while the cameras send 20). An origin-keyed agent cluster gets a process of
its own.
"""

from __future__ import annotations

import http
import logging
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import websockets.asyncio.server
from websockets.asyncio.server import ServerConnection
from websockets.http11 import Request, Response

from csm_console.app.access import host_allowed, origin_allowed
from csm_console.app.settings import Settings

__all__ = ["ISOLATION_HEADER", "refusal", "viser_host_check"]

log = logging.getLogger(__name__)
_patching = threading.Lock()  # one ViserServer starts at a time under the hook

ProcessRequest = Callable[[ServerConnection, Request], Any]
# viser's pages in an origin-keyed agent cluster: a process of their own (module docstring)
ISOLATION_HEADER = ("Origin-Agent-Cluster", "?1")


def refusal(connection: ServerConnection, request: Request, settings: Settings) -> Response | None:
    """The response refusing ``request`` on viser's port, or None to let viser answer."""
    host = request.headers.get("Host")
    if not host_allowed(host, settings.trusted_hosts):
        log.warning("viser port: refused Host %r", host)
        return connection.respond(http.HTTPStatus.BAD_REQUEST, f"Host {host!r} is not allowed\n")
    origin = request.headers.get("Origin")
    port = connection.local_address[1]
    if request.headers.get("Upgrade", "").lower() == "websocket" and not origin_allowed(
        origin, settings, port
    ):
        log.warning("viser port: refused a WebSocket from Origin %r", origin)
        return connection.respond(http.HTTPStatus.FORBIDDEN, f"Origin {origin!r} is not allowed\n")
    return None


@contextmanager
def viser_host_check(settings: Settings) -> Iterator[None]:
    """While the block runs, every ``websockets`` server started in this process (the
    ``ViserServer`` constructed in it) checks :func:`refusal` before its own hook, and
    marks what it answers with :data:`ISOLATION_HEADER`."""
    original = websockets.asyncio.server.serve

    def serve(*args: Any, process_request: ProcessRequest | None = None, **kwargs: Any) -> Any:
        def checked(connection: ServerConnection, request: Request) -> Any:
            refused = refusal(connection, request, settings)
            if refused is not None or process_request is None:
                return refused
            response = process_request(connection, request)
            if isinstance(response, Response):  # a page or a file viser serves
                response.headers[ISOLATION_HEADER[0]] = ISOLATION_HEADER[1]
            return response

        return original(*args, process_request=checked, **kwargs)

    with _patching:
        websockets.asyncio.server.serve = serve  # type: ignore[misc,assignment]
        try:
            yield
        finally:
            websockets.asyncio.server.serve = original  # type: ignore[misc]
