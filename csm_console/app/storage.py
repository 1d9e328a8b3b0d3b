"""The data directory's free space and growth, measured off the control loop.

:class:`DiskMonitor` samples, about once a second on its own thread, the free space of
the file system that holds the data directory and the directory's size (the trial
database, pre-plans, recordings). Two thresholds on the free space, in MB, set its
level: below ``warn_free_mb`` the console warns (status and page), below
``refuse_free_mb`` it refuses to start a trial, ends a running one (kept, marked
failed) and stops writing recordings. From the last minute of samples it gives the
directory's growth in MB per minute and, at that rate, the minutes left until the
refusal threshold and until the recordings reach their size cap.

Readers (the loop thread, the recorder, the status route) read the newest sample, a
frozen object replaced whole: no reader waits on the disk.
"""

from __future__ import annotations

import logging
import os
import shutil
import threading
import time
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

__all__ = ["DiskMonitor", "DiskSample", "Level", "tree_bytes"]

log = logging.getLogger(__name__)

Level = Literal["ok", "warning", "refuse"]
MB = 1e6


def tree_bytes(folder: Path) -> int:
    """The size of every file under ``folder``, bytes (0 if it does not exist)."""
    total = 0
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    for entry in entries:
        try:
            if entry.is_dir(follow_symlinks=False):
                total += tree_bytes(Path(entry.path))
            elif entry.is_file(follow_symlinks=False):
                total += entry.stat(follow_symlinks=False).st_size
        except OSError:  # removed while walking
            continue
    return total


@dataclass(frozen=True)
class DiskSample:
    """One measurement.

    Attributes:
        t: when, monotonic s.
        free_bytes: free space on the data directory's file system (for this user).
        data_bytes: the data directory's size.
        recordings_bytes: the recordings folder's size (part of ``data_bytes``).
    """

    t: float
    free_bytes: int
    data_bytes: int
    recordings_bytes: int


class DiskMonitor:
    """Free space and growth of ``data_dir``.

    Args:
        data_dir: the console's data directory (created if missing).
        warn_free_mb: free space below which the console warns, MB.
        refuse_free_mb: free space below which no trial starts, a running one ends
            and recordings stop, MB (≤ ``warn_free_mb``).
        recordings_cap_mb: the recordings' size cap (``recordings_max_mb``), MB.
        interval_s: time between samples, s.
        window_s: the growth is measured over this much of the latest samples, s.
    """

    def __init__(
        self,
        data_dir: Path,
        warn_free_mb: float,
        refuse_free_mb: float,
        recordings_cap_mb: float,
        interval_s: float = 1.0,
        window_s: float = 60.0,
    ) -> None:
        if not 0 <= refuse_free_mb <= warn_free_mb:
            raise ValueError(
                f"need 0 ≤ refuse_free_mb ≤ warn_free_mb; got {refuse_free_mb}, {warn_free_mb}"
            )
        self.data_dir = Path(data_dir)
        self.recordings_dir = self.data_dir / "recordings"
        self.warn_free_mb = warn_free_mb
        self.refuse_free_mb = refuse_free_mb
        self.recordings_cap_mb = recordings_cap_mb
        self.interval_s = interval_s
        self.window_s = window_s
        self._samples: deque[DiskSample] = deque()
        self._lock = threading.Lock()  # sample() from the thread and from a request
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self.last = self.sample()

    # --- measuring ---------------------------------------------------------------------
    def _free_bytes(self) -> int:
        try:
            return shutil.disk_usage(self.data_dir).free
        except OSError:  # the folder is gone: nothing can be stored
            return 0

    def sample(self) -> DiskSample:
        """Measure now (the monitor's thread does every ``interval_s``; a request before
        a trial does too, for a fresh answer)."""
        s = DiskSample(
            time.monotonic(),
            self._free_bytes(),
            tree_bytes(self.data_dir),
            tree_bytes(self.recordings_dir),
        )
        with self._lock:
            self._samples.append(s)
            while self._samples and s.t - self._samples[0].t > self.window_s:
                self._samples.popleft()
            self.last = s
        return s

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="disk-monitor", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._closing.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        level = self.level
        while not self._closing.wait(self.interval_s):
            try:
                self.sample()
            except Exception:  # the monitor must not die: the last sample stays
                log.exception("measuring the data directory failed")
            if self.level != level:
                level = self.level
                log.warning("data directory: %s", self.describe())

    # --- readers (any thread) -------------------------------------------------------------
    @property
    def free_mb(self) -> float:
        return self.last.free_bytes / MB

    @property
    def level(self) -> Level:
        free = self.free_mb
        if free < self.refuse_free_mb:
            return "refuse"
        return "warning" if free < self.warn_free_mb else "ok"

    def refusal_now(self) -> str | None:
        """:meth:`refusal` on the free space measured now (one ``statvfs``, no walk of
        the directory): the recorder's check before each cycle it writes, which a disk
        filling at a recording's rate could outrun between two samples."""
        free = self._free_bytes()
        with self._lock:
            self.last = replace(self.last, free_bytes=free)
        return self.refusal()

    def refusal(self) -> str | None:
        """Why nothing more may be written now (free space below the refusal
        threshold), or None."""
        if self.level != "refuse":
            return None
        return (
            f"only {self.free_mb:.1f} MB free on the data directory's disk, below the "
            f"refusal threshold of {self.refuse_free_mb:g} MB (storage_refuse_free_mb): "
            "free some space"
        )

    def growth(self) -> tuple[float | None, float | None]:
        """The data directory's and the recordings folder's growth over the window,
        MB per minute (None until two samples 5 s apart exist)."""
        with self._lock:
            first, last = self._samples[0], self._samples[-1]
        dt_min = (last.t - first.t) / 60.0
        if dt_min < 5.0 / 60.0:
            return None, None
        return (
            (last.data_bytes - first.data_bytes) / MB / dt_min,
            (last.recordings_bytes - first.recordings_bytes) / MB / dt_min,
        )

    def status(self) -> dict[str, object]:
        """``GET /api/status``'s ``storage`` (csm_console.app.schemas.StorageInfo) without the
        store's part: free space, thresholds, level, sizes, growth and the time left."""
        s = self.last
        data_rate, rec_rate = self.growth()
        free_mb, rec_mb = s.free_bytes / MB, s.recordings_bytes / MB
        return {
            "level": self.level,
            "free_mb": round(free_mb, 2),
            "warn_free_mb": self.warn_free_mb,
            "refuse_free_mb": self.refuse_free_mb,
            "data_dir_mb": round(s.data_bytes / MB, 2),
            "recordings_mb": round(rec_mb, 2),
            "recordings_cap_mb": self.recordings_cap_mb,
            "growth_mb_per_min": None if data_rate is None else round(data_rate, 3),
            "minutes_to_refusal": _minutes(free_mb - self.refuse_free_mb, data_rate),
            "minutes_to_recordings_cap": _minutes(self.recordings_cap_mb - rec_mb, rec_rate),
        }

    def describe(self) -> str:
        """One line for the log."""
        return (
            f"{self.level}: {self.free_mb:.1f} MB free (warn below {self.warn_free_mb:g}, "
            f"refuse below {self.refuse_free_mb:g} MB)"
        )


def _minutes(room_mb: float, rate_mb_per_min: float | None) -> float | None:
    """Minutes until ``room_mb`` is used at ``rate_mb_per_min`` (None: not growing)."""
    if rate_mb_per_min is None or rate_mb_per_min <= 1e-6:
        return None
    return round(max(0.0, room_mb) / rate_mb_per_min, 1)
