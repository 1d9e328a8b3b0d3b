"""Camera frames as MJPEG (``multipart/x-mixed-replace``) for VLC, OpenCV and scripts.

The same JPEGs as ``/ws/camera/{i}`` (encoded once by the publisher) and the same
rule: the newest frame only, so a slow reader skips frames instead of building a
backlog. Readable by anyone the console lets in (monitors too), like the WebSocket.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, status
from fastapi.responses import StreamingResponse

from csm_console.app.deps import PublisherDep
from csm_console.app.streams import Latest, Publisher, camera_jpeg

router = APIRouter(prefix="/api/cameras", tags=["streams"])
BOUNDARY = "csm-frame"
CameraIndex = Annotated[int, Path(ge=0, le=64, description="the camera's index (0, 1, …)")]


async def mjpeg_parts(
    slot: Latest[tuple[float, bytes]], publisher: Publisher, stream: str
) -> AsyncIterator[bytes]:
    """One multipart part per published frame, the newest each time (never a queue)."""
    seq = 0
    while True:
        seq, (captured_at, payload) = await slot.next(seq)
        jpeg = camera_jpeg(payload)
        head = (
            f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n"
            f"X-Timestamp: {captured_at:.6f}\r\n\r\n"
        )
        yield head.encode() + jpeg + b"\r\n"
        publisher.stats.record(stream, captured_at)


@router.get(
    "/{camera}/mjpeg",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {f"multipart/x-mixed-replace; boundary={BOUNDARY}": {}},
            "description": "one image/jpeg part per frame, the newest each time",
        },
        404: {"description": "no such camera"},
    },
)
async def camera_mjpeg(camera: CameraIndex, publisher: PublisherDep) -> StreamingResponse:
    """The camera's frames as MJPEG (open the URL in VLC or ``cv2.VideoCapture``)."""
    if camera >= len(publisher.cameras):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no camera {camera}")
    return StreamingResponse(
        mjpeg_parts(publisher.cameras[camera], publisher, f"mjpeg{camera}"),
        media_type=f"multipart/x-mixed-replace; boundary={BOUNDARY}",
        headers={"Cache-Control": "no-store"},
    )
