"""Ctrl-C of ``csm-console serve`` with a page's streams open: the service shuts down
gracefully, says nothing of the WebSocket handlers (no ``CancelledError`` tracebacks from
``csm_console/app/routes/ws.py``) nor of the Ctrl-C itself (asyncio's
``KeyboardInterrupt``), and exits with 130."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from websockets.sync.client import connect

from tests.app.conftest import free_port

ROOT = Path(__file__).resolve().parents[2]


def _wait_up(url: str, proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(f"{url}/api/status", timeout=1):
                return
        except OSError:
            assert proc.poll() is None, "the console exited at start"
            assert time.monotonic() < deadline, "the console did not start"
            time.sleep(0.2)


def test_ctrl_c_with_streams_open_is_quiet(tmp_path: Path) -> None:
    port = free_port()
    env = {**os.environ, "CSM_VISER": "false", "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "csm_console.tools.cli", "serve", "--port", str(port)]
    cmd += ["--data-dir", str(tmp_path / "data")]
    proc = subprocess.Popen(
        cmd, env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    try:
        url = f"http://127.0.0.1:{port}"
        _wait_up(url, proc)
        # a page's streams: telemetry, a camera read, and a camera never read (its
        # sender blocks on the full buffer)
        telemetry = connect(f"ws://127.0.0.1:{port}/ws/telemetry")
        camera = connect(f"ws://127.0.0.1:{port}/ws/camera/0", max_size=None)
        assert camera.recv(timeout=20) and telemetry.recv(timeout=20)
        stuck = socket.create_connection(("127.0.0.1", port))
        stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stuck.sendall(
            f"GET /ws/camera/1 HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            "Connection: Upgrade\r\nSec-WebSocket-Version: 13\r\n"
            "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n".encode()
        )
        assert stuck.recv(12) == b"HTTP/1.1 101"
        time.sleep(2.0)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = out.decode(errors="replace")
    assert "Traceback" not in text and "CancelledError" not in text, text[-3000:]
    assert "timeout graceful shutdown exceeded" not in text, text[-3000:]
    assert proc.returncode == 130, (proc.returncode, took, text[-3000:])
    stuck.close()
