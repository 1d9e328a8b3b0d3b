"""The live console's replay servers: one ``csm-console replay`` child process at a time
(:class:`ReplayServers`), the lifeline that ends a child with its console
(:func:`exit_with_parent`) and the watch that ends it once no page has watched it for a
while (:func:`exit_when_unwatched`: its tab was closed), both called in the child by
``csm_console.tools.replay``.

The replay server itself (the read-only app over a recording) is a tool,
``csm_console.tools.replay``; the service only starts it as a separate process, so it
never imports it.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import IO

__all__ = [
    "LIFELINE_ENV",
    "UNWATCHED_EXIT_S",
    "ReplayServers",
    "exit_when_unwatched",
    "exit_with_parent",
]

UNWATCHED_EXIT_S = 30.0  # a child no page watches (its tab closed) ends after this, s

log = logging.getLogger(__name__)


class ReplayServers:
    """The live console's Replay button: one ``csm-console replay`` process at a time,
    on a free port, serving a finished trial's recording (a separate process: it opens
    no rig and shares nothing with the control loop).

    Each child holds the read end of a pipe whose write end only this process holds
    (:data:`LIFELINE_ENV`): when this process ends, however it ends (kill -9 included),
    the child reads end-of-file and shuts down (:func:`exit_with_parent`), so no replay
    server outlives the console and keeps its port. A child also ends once no page has
    watched it for ``unwatched_exit_s`` (its tab was closed: :func:`exit_when_unwatched`).

    Args:
        host: the interface the children bind (the console's).
        viser: whether a child draws the 3D view; ``viser_port`` the port it tries first
            (the console's own: it moves on to the next free one).
        unwatched_exit_s: > 0, s.
    """

    def __init__(
        self,
        host: str,
        *,
        viser: bool = False,
        viser_port: int = 8080,
        unwatched_exit_s: float = UNWATCHED_EXIT_S,
    ) -> None:
        if not unwatched_exit_s > 0:
            raise ValueError(f"unwatched_exit_s must be > 0, got {unwatched_exit_s}")
        self.host = host
        self.viser = viser
        self.viser_port = viser_port
        self.unwatched_exit_s = unwatched_exit_s
        self._proc: subprocess.Popen[bytes] | None = None
        self._lifeline: int | None = None  # the pipe's write end (this process only)
        self._lock = threading.Lock()

    @property
    def running(self) -> bool:
        """Whether a replay server started here is still running."""
        return self._proc is not None and self._proc.poll() is None

    @property
    def pid(self) -> int | None:
        """The running replay server's process id, or None."""
        return None if self._proc is None else self._proc.pid

    def open(self, path: Path, timeout_s: float = 20.0) -> int:
        """Serve ``path``; its port (the previous replay, if any, is closed).

        Raises:
            ValueError: the replay server refused the file (its message).
            TimeoutError: the replay server did not answer within ``timeout_s``.
        """
        with self._lock:
            self._stop()
            with socket.socket() as s:
                s.bind((self.host, 0))
                port = int(s.getsockname()[1])
            cmd = [sys.executable, "-m", "csm_console.tools.cli", "replay", str(path)]
            cmd += ["--host", self.host, "--port", str(port)]
            cmd += ["--viser-port", str(self.viser_port)] if self.viser else ["--no-viser"]
            cmd += ["--exit-unwatched", str(self.unwatched_exit_s)]
            errors = tempfile.TemporaryFile()  # what a child that fails to start says
            read_end, self._lifeline = os.pipe()
            try:
                self._proc = subprocess.Popen(
                    cmd,
                    stdout=subprocess.DEVNULL,
                    stderr=errors,
                    env={**os.environ, LIFELINE_ENV: str(read_end)},
                    pass_fds=(read_end,),
                )
            finally:
                os.close(read_end)
            try:
                self._wait_up(port, timeout_s, errors)
            finally:
                errors.close()
            return port

    def _wait_up(self, port: int, timeout_s: float, errors: IO[bytes]) -> None:
        assert self._proc is not None
        deadline = time.monotonic() + timeout_s
        url = f"http://{'127.0.0.1' if self.host in ('0.0.0.0', '::') else self.host}:{port}"
        while True:
            try:
                with urllib.request.urlopen(f"{url}/api/replay", timeout=1):
                    return
            except OSError:
                if self._proc.poll() is not None:  # it gave up: say why
                    errors.seek(0)
                    lines = errors.read().decode(errors="replace").strip().splitlines()
                    self._stop()
                    why = lines[-1] if lines else "it exited"
                    raise ValueError(f"the replay server did not start: {why}") from None
                if time.monotonic() > deadline:
                    self._stop()
                    raise TimeoutError("the replay server did not start") from None
                time.sleep(0.1)

    def _stop(self) -> None:
        if self._lifeline is not None:
            os.close(self._lifeline)
            self._lifeline = None
        if self._proc is not None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout=5)
            self._proc = None

    def close(self) -> None:
        with self._lock:
            self._stop()


LIFELINE_ENV = "CSM_REPLAY_LIFELINE_FD"  # a replay child's end of its parent's pipe


def exit_with_parent(grace_s: float = 5.0) -> threading.Thread | None:
    """In a replay server started by :class:`ReplayServers`: end this process when the
    parent does (its pipe, named by :data:`LIFELINE_ENV`, reads end-of-file): SIGTERM
    to itself (uvicorn shuts down gracefully), then ``os._exit`` after ``grace_s`` s.
    None when this process has no such parent (``csm-console replay`` run by hand)."""
    fd_text = os.environ.pop(LIFELINE_ENV, None)
    if fd_text is None:
        return None
    fd = int(fd_text)

    def watch() -> None:
        try:
            while os.read(fd, 1):  # the parent never writes: this returns at its end
                pass
        except OSError:
            pass
        log.warning("replay: the console that started this replay has ended; exiting")
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(grace_s)
        os._exit(0)

    thread = threading.Thread(target=watch, name="replay-lifeline", daemon=True)
    thread.start()
    return thread


def exit_when_unwatched(
    viewers: Callable[[], int], idle_s: float, closing: threading.Event
) -> threading.Thread:
    """End this replay server (SIGTERM to itself: uvicorn shuts down gracefully) once
    ``viewers()`` (the pages watching: their telemetry sockets) has been 0 for
    ``idle_s`` s, from the start on (a tab never opened) or since the last page went.
    ``closing`` set: stop watching."""
    if not idle_s > 0:
        raise ValueError(f"idle_s must be > 0, got {idle_s}")

    def watch() -> None:
        seen = time.monotonic()
        while not closing.wait(min(0.25, idle_s / 4)):
            if viewers() > 0:
                seen = time.monotonic()
            elif time.monotonic() - seen > idle_s:
                log.warning("replay: no page has watched for %.0f s; exiting", idle_s)
                os.kill(os.getpid(), signal.SIGTERM)
                return

    thread = threading.Thread(target=watch, name="replay-unwatched", daemon=True)
    thread.start()
    return thread
