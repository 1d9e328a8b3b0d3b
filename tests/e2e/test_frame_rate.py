"""The camera views' frame rate in Chromium (not timed: the machine is shared). The fps
badge shows the frames the page draws, the camera's own rate is in its tooltip, and the
drawn frames advance on screen. The frames are drawn off the page's main thread (a
worker, on the transferred canvas), and the 3D view runs in a process of its own, not
the page's. The drawn rate itself is measured by ``csm-console bench-page``."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.app.conftest import free_port
from tests.e2e.test_browser import CHROMIUM, CHROMIUM_ARGS, playwright_sync, server  # noqa: F401

_BADGES = """() => [0, 1].map((i) => {
    const e = document.querySelector(`#cam${i}-fps`);
    return { text: e.textContent, title: e.title, fps: e.dataset.fps,
             camera: e.dataset.cameraFps, drawn: Number(e.dataset.drawn ?? NaN),
             frames: Number(e.dataset.frames ?? NaN), drawing: e.dataset.drawing };
})"""


@pytest.mark.parametrize("server", [{"viser": True, "viser_port": free_port()}], indirect=True)
def test_the_badge_shows_the_frames_drawn(server, tmp_path: Path) -> None:  # noqa: F811
    url, _ = server
    errors: list[str] = []
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(url)
        page.wait_for_function(
            "() => [0, 1].every((i) => Number("
            "document.querySelector(`#cam${i}-fps`)?.dataset.drawn ?? 0) >= 10)",
            timeout=60_000,
        )
        page.wait_for_function(
            "() => [0, 1].every((i) => document.querySelector(`#cam${i}-fps`).dataset.fps)",
            timeout=10_000,
        )
        first = page.evaluate(_BADGES)
        box = page.locator("#cam0").bounding_box()
        assert box is not None
        # (a page screenshot of the canvas's box: an element's waits for it to be stable,
        # which a loaded machine's 3D view can hold up beyond the timeout)
        shot0 = page.screenshot(clip=box, timeout=60_000, path=str(tmp_path / "cam0-a.png"))
        page.wait_for_timeout(1500)
        shot1 = page.screenshot(clip=box, timeout=60_000, path=str(tmp_path / "cam0-b.png"))
        last = page.evaluate(_BADGES)
        for a, b in zip(first, last, strict=True):
            assert b["drawing"] == "worker", b  # off the main thread
            # the badge is the drawn rate, and the tooltip names the camera's own
            assert b["text"] == f"{float(b['fps']):.1f} fps", b
            assert float(b["fps"]) > 0 and b["drawn"] > a["drawn"], (a, b)
            assert b["drawn"] <= b["frames"], b  # never more than the socket brought
            camera = float(b["camera"])
            assert f"the camera sends {camera:.1f} fps" in b["title"], b
            assert re.search(r"(\d+) of its last (\d+) frames were drawn", b["title"]), b
        # the frames reach the screen: the simulated camera's noise differs frame to frame
        assert shot0 != shot1
        # the 3D view is a frame of its own process (viser's Origin-Agent-Cluster), not the
        # page's, whose main thread and compositor its software WebGL would hold back
        viser_url = page.get_attribute("#viser-frame", "src") or ""
        assert viser_url.startswith("http://127.0.0.1:"), viser_url
        cdp = browser.new_browser_cdp_session()
        targets = cdp.send("Target.getTargets")["targetInfos"]
        oopif = [t for t in targets if t["type"] == "iframe"]
        assert any(t["url"].startswith(viser_url.rstrip("/")) for t in oopif), targets
        browser.close()
    assert not errors, errors


def test_the_drawn_rate_counts_the_last_two_seconds(server) -> None:  # noqa: F811
    url, _ = server
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page()
        page.goto(url)
        got = page.evaluate(
            """async () => {
                const { drawnFps } = await import('/js/camera-render.js');
                const every50 = Array.from({ length: 100 }, (_, i) => i * 50);  // 20 fps, 5 s
                return [drawnFps(every50, 4999), drawnFps(every50, 9000), drawnFps([], 10),
                        drawnFps(every50.filter((_, i) => i % 4 === 0), 4999)];
            }"""
        )
        browser.close()
    assert got == [20, 0, 0, 5], got
