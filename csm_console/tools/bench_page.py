"""``csm-console bench-page``: how many camera frames the console's page draws a second.

Starts the console in a subprocess (simulated rig, fresh data folder, the 3D view on: the
console as ``make run`` starts it), starts a pre-plan in real time (the cameras at
their own rate) so that the robot moves and the detector works, and opens the page in
headless Chromium (Playwright driving Debian's ``/usr/bin/chromium`` with the browser
tests' flags). For ``seconds`` it reads what the
page reports on each camera's fps badge: ``data-drawn``, the distinct frames the page drew,
and ``data-frames``, the messages its WebSocket received. It prints, per camera, the
drawn rate beside the WebSocket's and the camera's own rate (the badge's tooltip), with
the load average before and after: the machine may be shared, and a loaded one draws
less.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, field
from typing import Any

from csm_console.tools.bench_console import _console, _post, _wait_started

__all__ = ["CHROMIUM_ARGS", "TARGET_DRAWN_FPS", "PageResult", "format_report", "run"]

TARGET_DRAWN_FPS = 15.0
# headless Chromium as the bench and the browser tests run it (software rendering, no
# network of its own)
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
# each badge's counters and rates, and the page's clock, ms
_READ = """() => [...document.querySelectorAll('.cam-fps')].map((e) => ({
    drawn: Number(e.dataset.drawn ?? NaN), frames: Number(e.dataset.frames ?? NaN),
    camera: Number(e.dataset.cameraFps || NaN), drawing: e.dataset.drawing ?? '',
    t: performance.now() }))"""


@dataclass
class PageResult:
    """What the page drew and received per camera, frames per second."""

    seconds: float
    drawn_fps: list[float]
    websocket_fps: list[float]
    camera_fps: list[float]
    drawing: list[str]  # where the page draws: "worker" or "page"
    load_before: tuple[float, float, float]
    load_after: tuple[float, float, float]
    cpus: int = field(default_factory=lambda: os.cpu_count() or 0)

    @property
    def met(self) -> bool:
        return bool(self.drawn_fps) and min(self.drawn_fps) >= TARGET_DRAWN_FPS


def _chromium() -> str:
    path = shutil.which("chromium") or "/usr/bin/chromium"
    if not os.path.exists(path):
        raise RuntimeError("Chromium is not installed (apt-get install chromium)")
    return path


def run(seconds: float = 20.0, *, warmup_s: float = 5.0) -> PageResult:
    """Measure the page for ``seconds`` after ``warmup_s`` (the 3D view's shaders compile)."""
    if seconds <= 0 or warmup_s < 0:
        raise ValueError(f"seconds must be > 0 and warmup_s ≥ 0, got {seconds}, {warmup_s}")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:  # a test extra, not the console's own
        raise RuntimeError("bench-page needs playwright (pip install playwright)") from exc
    chromium = _chromium()
    # the pre-plan in real time: the cameras at their rate (faster on the simulated rig)
    with _console({"CSM_PREPLAN_SPEEDUP_SIM": "1"}) as host:
        base = f"http://{host}"
        _wait_started(base)
        lease = _post(f"{base}/api/session/lease", {"name": "bench-page"})["lease"]
        _post(f"{base}/api/preplan", {}, {"X-CSM-Lease": lease})  # the robot moves
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.goto(base)
            page.wait_for_function(
                "() => [...document.querySelectorAll('.cam-fps')].length > 0 && "
                "[...document.querySelectorAll('.cam-fps')].every((e) => "
                "Number(e.dataset.frames ?? 0) >= 10)",
                timeout=60_000,
            )
            time.sleep(warmup_s)
            load_before = os.getloadavg()
            first: list[dict[str, Any]] = page.evaluate(_READ)
            time.sleep(seconds)
            last: list[dict[str, Any]] = page.evaluate(_READ)
            load_after = os.getloadavg()
            browser.close()
    dt = [(b["t"] - a["t"]) / 1000.0 for a, b in zip(first, last, strict=True)]
    return PageResult(
        seconds=seconds,
        drawn_fps=[(b["drawn"] - a["drawn"]) / d for a, b, d in zip(first, last, dt, strict=True)],
        websocket_fps=[
            (b["frames"] - a["frames"]) / d for a, b, d in zip(first, last, dt, strict=True)
        ],
        camera_fps=[b["camera"] for b in last],
        drawing=[b["drawing"] for b in last],
        load_before=load_before,
        load_after=load_after,
    )


def format_report(r: PageResult) -> str:
    def load(x: tuple[float, float, float]) -> str:
        return " ".join(f"{v:.2f}" for v in x)

    lines = [
        f"The console's page in headless Chromium, {len(r.drawn_fps)} cameras, simulated rig, "
        f"the 3D view on, {r.seconds:.0f} s:",
        "",
        "| camera | drawn fps | WebSocket fps | camera fps | drawn in |",
        "|---|---|---|---|---|",
    ]
    for c, (d, w, cam, where) in enumerate(
        zip(r.drawn_fps, r.websocket_fps, r.camera_fps, r.drawing, strict=True)
    ):
        lines.append(f"| {c} | {d:.1f} | {w:.1f} | {cam:.1f} | {where or '?'} |")
    lines += [
        "",
        f"load average (1, 5, 15 min) on {r.cpus} CPUs: {load(r.load_before)} before, "
        f"{load(r.load_after)} after",
        f"target ≥ {TARGET_DRAWN_FPS:.0f} drawn fps per camera: {'met' if r.met else 'NOT met'}",
    ]
    return "\n".join(lines)
