"""The HTTP edge: what a request meets before any route parses it (docs/security.md).

- :class:`BodyLimit` (ASGI middleware): a body larger than ``max_body_bytes`` is a 413,
  answered from its ``Content-Length`` before a byte of it is read, or as soon as a
  streamed (chunked) body passes the cap; a body that does not arrive within
  ``body_timeout_s`` is a 408. Both close the connection (``Connection: close``), so the
  rest of the body is never read.
- :class:`StreamLimit` (ASGI middleware): at most ``max_streams`` long-lived streams
  (WebSockets, MJPEG) at once; one more is refused (its handshake gets 403, an MJPEG
  request 503), so idle sockets cannot pile up without end.
- :func:`bounded_errors`: the details of a 422 with each offending input cut to a few
  characters (a large field is not echoed whole; docs/security.md) and non-finite
  numbers named.

The server's own limits (a request head's deadline, keep-alive, the bound on open
connections) are in :mod:`csm_console.app.server`; the Host, Origin, cross-site and rate checks in
:class:`csm_console.app.access.AccessGuard`.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
from collections.abc import Callable
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from starlette.datastructures import Headers
from starlette.exceptions import HTTPException
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from csm_console.app.access import AccessGuard, ControlLease, RateLimiter
from csm_console.app.settings import Settings

__all__ = ["BodyLimit", "StreamLimit", "bounded_errors", "is_stream", "protect"]

log = logging.getLogger(__name__)

# a 422's echo of one input: at most this many characters of its JSON
INPUT_ECHO_CHARS = 80


CLOSE = {"Connection": "close"}  # the unread rest of a body is never read


class _BodyError(HTTPException):
    """A body refused while a route reads it: an HTTPException, so that FastAPI answers
    it as it is (it makes any other error of a body's reading a 400)."""

    def __init__(self, status_code: int, detail: str) -> None:
        super().__init__(status_code, detail, headers=CLOSE)


async def _answer(send: Send, code: int, detail: str) -> None:
    """A JSON error that closes the connection."""
    response = JSONResponse({"detail": detail}, status_code=code, headers=CLOSE)
    await response({"type": "http"}, _no_receive, send)


async def _no_receive() -> Message:  # a JSONResponse never reads
    return {"type": "http.disconnect"}


class BodyLimit:
    """ASGI middleware: request bodies of at most ``max_bytes`` bytes that arrive within
    ``timeout_s`` seconds of the request's head (else 413 / 408, connection closed)."""

    def __init__(self, app: ASGIApp, max_bytes: int, timeout_s: float) -> None:
        if max_bytes < 0 or not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"bad body limits: {max_bytes} bytes, {timeout_s} s")
        self.app = app
        self.max_bytes = max_bytes
        self.timeout_s = timeout_s

    def _too_large(self, size: str) -> str:
        return f"the request body is {size}: at most {self.max_bytes} bytes (max_body_bytes)"

    @property
    def _too_slow(self) -> str:
        return f"the request body did not arrive within {self.timeout_s:g} s (body_timeout_s)"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = Headers(scope=scope).get("content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await _answer(send, 413, self._too_large(f"{int(declared)} bytes"))
            return
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.timeout_s
        received = 0
        complete = False
        started = False

        async def limited_receive() -> Message:
            nonlocal received, complete
            if complete:  # the body is in: what follows is the disconnect, whenever
                return await receive()
            try:
                message = await asyncio.wait_for(receive(), max(0.0, deadline - loop.time()))
            except TimeoutError:
                log.warning("%s %s: its body came too late", scope["method"], scope["path"])
                raise _BodyError(408, self._too_slow) from None
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise _BodyError(413, self._too_large(f"more than {self.max_bytes} bytes"))
                complete = not message.get("more_body", False)
            return message

        async def tracked_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, limited_receive, tracked_send)
        except _BodyError as exc:  # read outside a route (a route's is answered there)
            if started:
                raise
            await _answer(send, exc.status_code, exc.detail)


def is_stream(scope: Scope) -> bool:
    """A long-lived connection: a WebSocket, or an MJPEG stream."""
    return scope["type"] == "websocket" or (
        scope["type"] == "http" and str(scope["path"]).endswith("/mjpeg")
    )


class StreamLimit:
    """ASGI middleware: at most ``max_streams`` streams (:func:`is_stream`) open at once."""

    def __init__(
        self, app: ASGIApp, max_streams: int, *, counts: Callable[[Scope], bool] = is_stream
    ) -> None:
        self.app = app
        self.max_streams = max_streams
        self.counts = counts
        self.open = 0  # one event loop: no lock

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket") or not self.counts(scope):
            await self.app(scope, receive, send)
            return
        if self.open >= self.max_streams:
            why = f"too many open streams ({self.max_streams}, max_streams): retry later"
            if scope["type"] == "websocket":  # closing before accepting: the handshake's 403
                await send({"type": "websocket.close", "code": 1013, "reason": why})
            else:
                await _answer(send, 503, why)
            return
        self.open += 1
        try:
            await self.app(scope, receive, send)
        finally:
            self.open -= 1


def _named(x: float) -> float | str:
    """A non-finite float by its JSON name ("Infinity", "-Infinity", "NaN"): JSON has
    none (FastAPI's own handler fails on them with a 500)."""
    return x if math.isfinite(x) else str(x).replace("inf", "Infinity").replace("nan", "NaN")


def _bounded(value: Any) -> Any:
    """An input (JSON-able) as a 422 may echo it: itself if its JSON is at most
    INPUT_ECHO_CHARS long, else that many characters of its JSON and its length."""
    text = json.dumps(value, ensure_ascii=False)
    if len(text) <= INPUT_ECHO_CHARS:
        return value
    return f"{text[:INPUT_ECHO_CHARS]}… ({len(text)} characters)"


def bounded_errors(errors: Any) -> list[dict[str, Any]]:
    """pydantic's errors of a request (``RequestValidationError.errors()``) as a 422's
    ``detail``: non-finite numbers named, each ``input`` bounded, the rest as FastAPI
    gives it."""
    out = []
    for error in jsonable_encoder(errors, custom_encoder={float: _named}):
        if "input" in error:
            error["input"] = _bounded(error["input"])
        out.append(error)
    return out


def protect(app: FastAPI, settings: Settings, lease: ControlLease) -> None:
    """Put ``app`` behind the edge, outermost first: the body's size and deadline
    (:class:`BodyLimit`: before anything reads it), the Host, Origin, cross-site and rate
    checks (:class:`csm_console.app.access.AccessGuard`), the bound on streams
    (:class:`StreamLimit`); and answer a request that fails validation with :func:`bounded_errors`
    (422)."""
    app.add_middleware(StreamLimit, max_streams=settings.max_streams)
    app.add_middleware(
        AccessGuard,
        settings=settings,
        limiter=RateLimiter(settings.rate_limit_per_s, settings.rate_limit_burst),
        lease=lease,
    )
    app.add_middleware(
        BodyLimit, max_bytes=settings.max_body_bytes, timeout_s=settings.body_timeout_s
    )

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": bounded_errors(exc.errors())}, status_code=422)
