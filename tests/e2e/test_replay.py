"""End to end in a real browser: a recorded trial replayed read-only
(``csm-console replay``'s app), scrubbed with the time slider: the slider moves, the
camera frame and the plots change; play runs the cursor on. Screenshots go to
$E2E_SHOTS (default: the test's tmp folder)."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import uvicorn

from csm_console.app.main import create_app
from csm_console.tools.replay import create_replay_app
from tests.app.conftest import RIG_ID, console_settings, operator_client, save_preplan
from tests.app.routes.test_recording import record_trial
from tests.e2e.test_browser import (  # noqa: F401
    CHROMIUM,
    CHROMIUM_ARGS,
    _free_port,
    server,
    wait_until,
)

playwright_sync = pytest.importorskip("playwright.sync_api")
pytestmark = pytest.mark.timeout(300)


@pytest.fixture
def replay_url(tmp_path: Path, sim_rig_and_preplan) -> Iterator[str]:
    """A 3 s trial recorded on the simulated rig, served by the replay app (uvicorn)."""
    data = tmp_path / "data"
    save_preplan(data, sim_rig_and_preplan[2], RIG_ID)
    with operator_client(create_app(console_settings(data))) as c:
        path = tmp_path / "trial.mcap"
        path.write_bytes(record_trial(c, duration_s=3.0))
    # no viser, as in tests/e2e/test_browser.py: headless Chromium renders its WebGL in
    # software, which starves a shared 2-core machine (tests/tools/test_replay.py draws it)
    settings = console_settings(tmp_path / "replay", port=_free_port())
    srv = uvicorn.Server(
        uvicorn.Config(
            create_replay_app(path, settings),
            host="127.0.0.1",
            port=settings.port,
            log_level="warning",
        )
    )
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not srv.started:
        assert time.monotonic() < deadline, "uvicorn did not start"
        time.sleep(0.05)
    yield f"http://127.0.0.1:{settings.port}"
    srv.should_exit = True
    thread.join(timeout=10)


@pytest.fixture
def shots(tmp_path: Path) -> Path:
    folder = Path(os.environ.get("E2E_SHOTS", tmp_path / "shots"))
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def test_a_replay_is_scrubbed_in_the_browser(replay_url: str, shots: Path) -> None:
    errors: list[str] = []
    console_errors: list[str] = []
    lease_requests: list[str] = []
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.on("console", lambda m: console_errors.append(m.text) if m.type == "error" else None)
        page.on(
            "request",
            lambda r: lease_requests.append(r.url) if "/api/session/" in r.url else None,
        )
        page.goto(replay_url)
        bar = page.get_by_test_id("replay-bar")
        bar.wait_for(state="visible", timeout=10_000)
        # read-only: the operator's controls are gone, the role is monitor
        assert page.get_by_test_id("role").get_attribute("data-role") == "monitor"
        assert not page.get_by_test_id("stop-btn").is_visible()
        assert not page.locator("#trial-form").is_visible()
        info = page.locator("#cam0-info")
        wait_until(lambda: "frame" in (info.text_content() or ""), "the first replayed frame", 10.0)
        first_frame = info.text_content()
        first_time = page.get_by_test_id("replay-time").text_content()
        page.screenshot(path=str(shots / "replay-1-start.png"))

        # scrub: drag the slider to about two thirds of the recording
        slider = page.get_by_test_id("replay-slider")
        n = int(slider.get_attribute("max") or 0)
        assert n >= 20
        box = slider.bounding_box()
        assert box is not None
        page.mouse.click(box["x"] + 0.66 * box["width"], box["y"] + 0.5 * box["height"])
        wait_until(lambda: int(bar.get_attribute("data-index") or 0) > n // 2, "the seek", 10.0)
        wait_until(lambda: info.text_content() != first_frame, "a later frame", 10.0)
        assert page.get_by_test_id("replay-time").text_content() != first_time
        # the plots hold the recording up to the cursor: ≈ two thirds of its cycles
        plot = page.locator("#plot-epx")
        wait_until(lambda: int(plot.get_attribute("data-points") or 0) >= n // 2, "the plots", 10.0)
        # the command's steps are in the recorded telemetry too
        steps = page.locator("#plot-dq")
        wait_until(
            lambda: int(steps.get_attribute("data-points") or 0) >= n // 2, "the steps' plot", 10.0
        )
        page.screenshot(path=str(shots / "replay-2-scrubbed.png"))

        # back to the start: an earlier frame, fewer samples in the plots
        page.mouse.click(box["x"] + 2, box["y"] + 0.5 * box["height"])
        wait_until(
            lambda: int(bar.get_attribute("data-index") or 0) < n // 4, "the seek back", 10.0
        )
        wait_until(
            lambda: int(plot.get_attribute("data-points") or n) < n // 3, "the plots refilled", 10.0
        )

        # play at 4×: the cursor runs on by itself, to the end
        page.get_by_test_id("replay-speed").select_option("4")
        page.get_by_test_id("replay-play").click()
        wait_until(lambda: int(bar.get_attribute("data-index") or 0) == n, "the end", 15)
        assert page.get_by_test_id("replay-play").text_content() == "Play"
        page.screenshot(path=str(shots / "replay-3-played.png"))
        browser.close()
    assert not errors, errors
    # a replay's page is a monitor from the start: it never asks for the lease (a 403),
    # and finds what it reads (the registered controllers: a 404, asked again and again)
    assert not lease_requests, lease_requests
    assert not console_errors, console_errors


def test_the_record_button_records_free_tracking(server, shots: Path) -> None:  # noqa: F811
    url, app = server
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        page.goto(url)
        btn = page.get_by_test_id("record-btn")
        page.wait_for_function(
            "() => { const b = document.querySelector('#record-btn');"
            " return b && !b.hidden && !b.disabled; }",
            timeout=20_000,
        )
        btn.click()
        page.wait_for_function(
            "() => document.querySelector('#record-btn').getAttribute('aria-pressed') === 'true'",
            timeout=10_000,
        )
        wait_until(lambda: app.state.recorder.stats.written_cycles >= 10, "recorded cycles", 10.0)
        page.wait_for_function(
            "() => document.querySelector('#record-info').textContent.includes('free-')",
            timeout=10_000,
        )
        page.screenshot(path=str(shots / "record-on.png"))
        btn.click()
        wait_until(lambda: app.state.recorder.stats.recording is None, "the file closed", 10.0)
        browser.close()
    files = list((Path(app.state.settings.data_dir) / "recordings").glob("free-*.mcap"))
    assert len(files) == 1
