"""``GET /api/cameras/{i}/mjpeg``: a plain MJPEG stream that OpenCV (and VLC) opens."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import httpx
import pytest
import uvicorn

from csm_console.app.main import create_app
from tests.app.conftest import console_settings


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def base_url(data_dir: Path) -> Iterator[str]:
    """The console on the simulated rig, served by uvicorn on a free port."""
    port = _free_port()
    app = create_app(console_settings(data_dir, port=port))
    srv = uvicorn.Server(
        uvicorn.Config(
            app, host="127.0.0.1", port=port, log_level="warning", timeout_graceful_shutdown=2
        )
    )
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not srv.started:
        assert time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    srv.should_exit = True
    thread.join(timeout=10)


@pytest.mark.timeout(180)
def test_opencv_reads_the_mjpeg_stream(base_url: str) -> None:
    with httpx.Client(timeout=10) as client:
        with client.stream("GET", f"{base_url}/api/cameras/0/mjpeg") as r:
            assert r.status_code == 200
            assert r.headers["content-type"].startswith("multipart/x-mixed-replace; boundary=")
            first = next(r.iter_bytes())
            assert first.startswith(b"--csm-frame\r\nContent-Type: image/jpeg\r\n")
        assert client.get(f"{base_url}/api/cameras/7/mjpeg").status_code == 404
        assert client.get(f"{base_url}/api/cameras/-1/mjpeg").status_code == 422
        schema = client.get(f"{base_url}/openapi.json").json()
        assert "/api/cameras/{camera}/mjpeg" in schema["paths"]

    for camera in (0, 1):
        cap = cv2.VideoCapture(f"{base_url}/api/cameras/{camera}/mjpeg", cv2.CAP_FFMPEG)
        try:
            assert cap.isOpened()
            frames = []
            for _ in range(5):
                ok, frame = cap.read()
                assert ok
                frames.append(frame)
        finally:
            cap.release()
        assert all(f.shape[:2] == (480, 640) for f in frames)
        assert max(float(f.std()) for f in frames) > 1.0  # a rendered scene, not blank
