"""WebSockets: telemetry at the control rate, camera frames (latest only per client)."""

from __future__ import annotations

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from app.streams import Publisher

router = APIRouter(tags=["streams"])
# what a send to a client that went away raises, depending on the server
GONE = (WebSocketDisconnect, ConnectionError, RuntimeError)


@router.websocket("/ws/telemetry")
async def telemetry(ws: WebSocket) -> None:
    publisher: Publisher = ws.app.state.publisher
    await ws.accept()
    seq = 0
    try:
        while True:
            seq, (captured_at, text) = await publisher.telemetry.next(seq)
            await ws.send_text(text)
            publisher.stats.record("telemetry", captured_at)
    except GONE:
        pass


@router.websocket("/ws/camera/{camera}")
async def camera(ws: WebSocket, camera: int) -> None:
    publisher: Publisher = ws.app.state.publisher
    if not 0 <= camera < len(publisher.cameras):
        await ws.close(code=1008, reason=f"no camera {camera}")
        return
    await ws.accept()
    slot = publisher.cameras[camera]
    seq = 0
    try:
        while True:
            seq, (captured_at, payload) = await slot.next(seq)
            await ws.send_bytes(payload)
            publisher.stats.record(f"camera{camera}", captured_at)
    except GONE:
        pass
