"""WebSockets: telemetry at the control rate, camera frames (latest only per client)."""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import Coroutine
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from csm_console.app.access import ControlLease
from csm_console.app.streams import Publisher, Streams

router = APIRouter(tags=["streams"])
# what a send to a client that went away raises, depending on the server
GONE = (WebSocketDisconnect, ConnectionError, RuntimeError)


async def _lease_heartbeats(ws: WebSocket, lease: ControlLease) -> None:
    """Read ``{"lease": token}`` messages from the client and renew that lease.

    A page in a background tab gets its timers throttled (down to one a minute in
    Chrome), but it still receives telemetry; it answers over this socket, so an
    operator who merely switched tabs keeps control, and one whose connection drops
    loses it after ``lease_timeout_s``.
    """
    while True:
        try:
            message = json.loads(await ws.receive_text())
        except (ValueError, KeyError):  # not JSON, or a binary message
            continue
        if isinstance(message, dict) and isinstance(message.get("lease"), str):
            lease.heartbeat(message["lease"][:128])


async def _until_closed(ws: WebSocket) -> None:
    """Return when the client closes the socket, or the server does at its shutdown (a
    camera's client sends nothing: its messages are dropped)."""
    while (await ws.receive())["type"] != "websocket.disconnect":
        pass


async def _serve_until_gone(*coroutines: Coroutine[Any, Any, None]) -> None:
    """Run a socket's coroutines until the first ends (the client went, or the server
    closed the socket at its shutdown), then cancel the others. A stream's sender waits
    for the next frame, or on a slow client's full buffer; without its reader it would
    learn of the close only at its next send, or be cancelled by the server's graceful
    shutdown timeout, with a traceback."""
    tasks = [asyncio.create_task(c) for c in coroutines]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, *GONE):
                await task


async def _send_telemetry(ws: WebSocket, publisher: Streams) -> None:
    seq = 0
    while True:
        seq, (captured_at, text) = await publisher.telemetry.next(seq)
        await ws.send_text(text)
        publisher.stats.record("telemetry", captured_at)


@router.websocket("/ws/telemetry")
async def telemetry(ws: WebSocket) -> None:
    publisher: Streams = ws.app.state.publisher
    await ws.accept()
    publisher.viewers += 1
    try:
        await _serve_until_gone(
            _send_telemetry(ws, publisher), _lease_heartbeats(ws, ws.app.state.lease)
        )
    finally:
        publisher.viewers -= 1


async def _send_frames(ws: WebSocket, publisher: Streams, camera: int) -> None:
    slot = publisher.cameras[camera]
    seq = 0
    while True:
        seq, (captured_at, payload) = await slot.next(seq)
        await ws.send_bytes(payload)
        publisher.stats.record(f"camera{camera}", captured_at)


@router.websocket("/ws/camera/{camera}")
async def camera(ws: WebSocket, camera: int) -> None:
    publisher: Publisher = ws.app.state.publisher
    if not 0 <= camera < len(publisher.cameras):
        await ws.close(code=1008, reason=f"no camera {camera}")
        return
    await ws.accept()
    await _serve_until_gone(_send_frames(ws, publisher, camera), _until_closed(ws))
