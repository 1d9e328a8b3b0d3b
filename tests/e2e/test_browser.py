"""End to end in a real browser: Playwright drives Debian's Chromium against the console
served by uvicorn on a free port. A whole trial from the browser: frames arrive in both
camera views, a pre-plan runs, a target is clicked in both cameras, tracking brings the
camera-space error below 1 px, stop stops the robot. Screenshots go to $E2E_SHOTS
(default: the test's tmp folder)."""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import uvicorn

from csm_console.app.main import create_app
from csm_console.app.settings import Settings
from csm_console.tools.bench_page import CHROMIUM_ARGS

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
TARGET_MM = np.array([-20.0, 25.0, -370.0])

if not Path(CHROMIUM).exists():
    if os.environ.get("CI") == "true":
        raise RuntimeError(f"Chromium is missing ({CHROMIUM}): .ci/run installs it")
    pytest.skip("Chromium is not installed (apt-get install chromium)", allow_module_level=True)

playwright_sync = pytest.importorskip("playwright.sync_api")
# a browser, a pre-plan on a coarse grid and a trial: ≈ 1 min on a shared 2-core VM
pytestmark = pytest.mark.timeout(300)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def server(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[tuple[str, object]]:
    """uvicorn in a thread, a fresh data folder (no pre-plan yet), a coarse grid; a test
    may pass more settings with ``@pytest.mark.parametrize("server", [{…}], indirect=True)``."""
    overrides = getattr(request, "param", {})
    settings = Settings(
        **{
            "data_dir": tmp_path / "data",
            "viser": False,
            "port": _free_port(),
            "preplan_spacing_xy_mm": 125.0,
            "preplan_spacing_z_mm": 75.0,
            **overrides,
        }
    )
    app = create_app(settings)
    srv = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=settings.port, log_level="warning")
    )
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not srv.started:
        if time.monotonic() > deadline:
            raise RuntimeError("uvicorn did not start")
        time.sleep(0.05)
    yield f"http://127.0.0.1:{settings.port}", app
    srv.should_exit = True
    thread.join(timeout=10)


@pytest.fixture
def shots(tmp_path: Path) -> Path:
    folder = Path(os.environ.get("E2E_SHOTS", tmp_path / "shots"))
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _click_image_point(page, canvas: str, uv: np.ndarray) -> None:
    """Click the canvas where image pixel ``uv`` is drawn: pixel (u, v) covers canvas
    [u, u + 1) × [v, v + 1), the canvas is scaled to fit its box, letterboxed."""
    box = page.locator(canvas).bounding_box()
    size = page.evaluate(
        f"() => {{ const c = document.querySelector('{canvas}'); return [c.width, c.height]; }}"
    )
    scale = min(box["width"] / size[0], box["height"] / size[1])
    x0 = box["x"] + 0.5 * (box["width"] - scale * size[0])
    y0 = box["y"] + 0.5 * (box["height"] - scale * size[1])
    page.mouse.click(x0 + (uv[0] + 0.5) * scale, y0 + (uv[1] + 0.5) * scale)


def wait_until(predicate, what: str, timeout: float) -> None:
    """Poll ``predicate`` every 20 ms; AssertionError naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} (waited {timeout} s)")
        time.sleep(0.02)


def joint_angles(app) -> np.ndarray:
    """The console's joint angles in its newest snapshot, shape (3,), rad."""
    return np.asarray(app.state.runtime.snapshot.theta, dtype=np.float64)


def test_a_whole_trial_from_the_browser(server, shots: Path) -> None:
    url, app = server
    errors: list[str] = []
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(url)
        # frames arrive in both camera views
        for cam in ("#cam0-fps", "#cam1-fps"):
            page.wait_for_function(
                f"() => Number(document.querySelector('{cam}')?.dataset.frames ?? 0) >= 10",
                timeout=20_000,
            )
        page.screenshot(path=str(shots / "1-start.png"))

        # pre-plan from the browser
        page.click("#preplan-start")
        page.wait_for_function(
            "() => document.querySelector('#state').dataset.state === 'preplan'", timeout=10_000
        )
        page.wait_for_timeout(3000)
        page.screenshot(path=str(shots / "2-preplan.png"))
        # the moves done, the samples are fitted beside the loop: the page says so
        page.wait_for_function(
            "() => document.querySelector('#state-message').textContent.includes('fitting')",
            timeout=150_000,
            polling=20,
        )
        page.wait_for_function(
            "() => document.querySelector('#preplan-info').textContent.startsWith('Fitting')",
            timeout=10_000,
            polling=20,
        )
        page.screenshot(path=str(shots / "2b-preplan-fitting.png"))
        page.wait_for_function(
            "() => ['idle'].includes(document.querySelector('#state').dataset.state)",
            timeout=60_000,
        )
        # the panel gives the identified loop and the limits the planner takes from it
        page.wait_for_function(
            "() => document.querySelector('#preplan-info').textContent.includes('loop: delay')",
            timeout=10_000,
        )
        info = page.text_content("#preplan-info") or ""
        assert "planner limits" in info and "rad/s²" in info, info
        # beside it the markers' noise per camera, and the filter that takes the ring's
        page.wait_for_function(
            "() => !document.querySelector('#preplan-noise').hidden", timeout=10_000
        )
        noise = page.text_content("#preplan-noise") or ""
        assert "marker noise, identified from" in noise, noise
        for label in ("cam 0 disc", "cam 0 ring", "cam 1 disc", "cam 1 ring", "σ px", "size β"):
            assert label in noise, (label, noise)
        # the filter takes the ring's noise only where every camera saw it held still (the
        # console takes the target out of the workspace during its pre-plan)
        filt = page.text_content("#filter-info") or ""
        assert "process noise" in filt and "px²/s⁶" in filt, filt
        noise_model = app.state.runtime.samples.noise
        assert noise_model is not None and len(noise_model.disc) == 2
        if any(ring is None for ring in noise_model.ring):
            assert "not in view during the holds" in noise, noise
            assert "measurement noise configured" in filt and "no held frame of camera" in filt
        else:
            assert "measurement noise identified (the ring's" in filt, filt
        page.locator("#preplan-noise").screenshot(path=str(shots / "2c-preplan-noise.png"))
        runtime = app.state.runtime
        # (a busy machine makes the real-time loop skip a few poses; the fit needs ≥ 6)
        assert runtime.samples is not None and len(runtime.samples.X) >= 20

        # click the target in camera 0, then in camera 1 (where the cameras really see it)
        uv = runtime.world.true_image_points(TARGET_MM)
        _click_image_point(page, "#cam0", uv[0])
        wait_until(lambda: runtime.targets.target.pending is not None, "the first click", 10.0)
        assert runtime.targets.target.pending.camera == 0
        page.wait_for_timeout(500)
        page.screenshot(path=str(shots / "3-first-click.png"))
        _click_image_point(page, "#cam1", uv[1])
        wait_until(lambda: runtime.targets.target.mode == "pixels", "the second click", 10.0)
        assert np.linalg.norm(runtime.targets.target.point_mm - TARGET_MM) < 10.0

        # track until the camera-space error is below 1 px; the approach is planned, and
        # the page says when and where the plan meets the target
        page.click("#track-start")
        page.wait_for_function(
            "() => { const el = document.querySelector('#plan-info');"
            " return !el.hidden && el.textContent.startsWith('Intercept: meets the target'); }",
            timeout=10_000,
            polling=20,
        )
        page.screenshot(path=str(shots / "4a-approach.png"))
        page.wait_for_function(
            "() => { const v = document.querySelector('#e-max').dataset.value;"
            " return v !== '' && v !== undefined && Number(v) < 1.0; }",
            timeout=30_000,
        )
        page.wait_for_timeout(1500)
        page.screenshot(path=str(shots / "4-tracking.png"))
        # the command's steps: plotted against the clip line, summed up in the Motion panel
        assert int(page.get_attribute("#plot-dq", "data-points") or "0") > 20
        steps = page.text_content("#dq-info") or ""
        assert re.fullmatch(r"Command step \|Δq̇\| over 20 s: .* · \d+ cycles? clipped", steps), (
            steps
        )
        filt = page.text_content("#filter-info") or ""
        assert "process noise now" in filt, filt  # the filter's own, while it tracks

        # a short trial on the current target: its row gives the command's smoothness
        page.click("#track-stop")
        page.wait_for_function(
            "() => document.querySelector('#state').dataset.state === 'idle'", timeout=20_000
        )
        page.select_option("#trial-form select[name=protocol]", "current")
        page.fill("#trial-form input[name=duration_s]", "2")
        page.click("#trial-run")
        row = "#trial-table tbody tr[data-id]"
        page.wait_for_function(
            f"() => document.querySelector('{row} .pill')?.textContent === 'complete'",
            timeout=30_000,
        )
        heads = {
            col: page.text_content(f"#trial-table thead th[data-col={col}]") or ""
            for col in ("dq-mean", "dq-p99", "clipped")
        }
        assert heads == {
            "dq-mean": "|Δq̇| meanrad/s",
            "dq-p99": "p99rad/s",
            "clipped": "clippedcycles",
        }
        cells = {
            col: page.text_content(f"{row} td[data-col={col}]") or ""
            for col in ("dq-mean", "dq-p99", "clipped")
        }
        assert float(cells["dq-mean"]) <= float(cells["dq-p99"]), cells
        assert cells["clipped"].isdigit(), cells
        trial = app.state.runtime.store.list_trials()[0]
        assert int(cells["clipped"]) == trial["metrics"]["filter_clipped_cycles"]
        page.click(row)
        page.wait_for_function(
            "() => document.querySelector('#trial-detail-meta').textContent"
            ".includes('clipped by the safety filter')",
            timeout=10_000,
        )
        page.screenshot(path=str(shots / "4b-trial-row.png"))

        # stop: decelerate, then disabled
        page.click("#stop-btn")
        page.wait_for_function(
            "() => document.querySelector('#state').dataset.state === 'stopped'", timeout=10_000
        )
        page.screenshot(path=str(shots / "5-stopped.png"))
        browser.close()
    assert runtime.motion.stopped and not runtime.motion.tracking
    assert not errors, errors


@pytest.mark.parametrize("server", [{"lease_timeout_s": 1.0}], indirect=True)
def test_the_next_page_shows_why_the_robot_stopped_after_a_lost_lease(server, shots: Path) -> None:
    """The operator's page goes away without releasing its lease (its renderer crashes):
    the lease expires, the robot is halted, and the next page's latch banner says whose
    lease expired and when, from the server's structured reason."""
    url, app = server
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        first = browser.new_page()
        first.goto(url)
        first.wait_for_function(
            "() => document.querySelector('#control-holder').dataset.control === 'you'",
            timeout=20_000,
        )
        holder = app.state.lease.status(None)["holder"]
        assert holder and holder.startswith("browser ")
        # the page goes away without a pagehide (no release): its renderer crashes
        with contextlib.suppress(Exception):
            first.context.new_cdp_session(first).send("Page.crash", timeout=2000)
        wait_until(
            lambda: app.state.runtime.motion.stopped, "the halt after the lease expired", 10.0
        )
        reason = app.state.runtime.motion.stop_reason
        assert reason.kind == "lease_expired" and reason.holder == holder

        second = browser.new_context().new_page()
        second.goto(url)
        banner = second.locator("#latch-banner")
        banner.wait_for(state="visible", timeout=20_000)
        text = banner.text_content() or ""
        assert f"control lease of {holder} expired" in text, text
        assert "no heartbeat for 1 s" in text and "by the operator" not in text, text
        assert banner.get_attribute("data-kind") == "lease_expired"
        second.screenshot(path=str(shots / "lease-expired.png"))
        browser.close()


RIG_3CAMS = Path(__file__).resolve().parents[2] / "docs" / "rig-sim-3cams.toml"


def _telemetry(page) -> dict:
    """One message of the API's telemetry socket, read by the page."""
    return page.evaluate(
        """() => new Promise((resolve, reject) => {
            const ws = new WebSocket(`ws://${location.host}/ws/telemetry`);
            ws.onmessage = (ev) => { ws.close(); resolve(JSON.parse(ev.data)); };
            ws.onerror = () => reject(new Error("telemetry socket failed"));
        })"""
    )


@pytest.mark.parametrize("server", [{"rig_file": RIG_3CAMS}], indirect=True)
def test_three_cameras_from_the_browser(server, shots: Path) -> None:
    """The 3-camera rig: three panels from the status, a pre-plan, a click in camera 1
    draws its epipolar lines in cameras 0 and 2, the second click in camera 2 sets the
    target, and tracking brings the error below 1 px in all three (telemetry)."""
    url, app = server
    errors: list[str] = []
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(url)
        for cam in ("#cam0-fps", "#cam1-fps", "#cam2-fps"):
            page.wait_for_function(
                f"() => Number(document.querySelector('{cam}')?.dataset.frames ?? 0) >= 10",
                timeout=20_000,
            )
        assert page.locator("#cameras canvas").count() == 3

        page.click("#preplan-start")
        page.wait_for_function(
            "() => document.querySelector('#state').dataset.state === 'preplan'", timeout=10_000
        )
        page.wait_for_function(
            "() => document.querySelector('#state').dataset.state === 'idle'", timeout=150_000
        )
        runtime = app.state.runtime
        assert runtime.samples is not None and runtime.samples.uv.shape[0] == 3

        uv = runtime.world.true_image_points(TARGET_MM)
        assert uv.shape == (3, 2)
        _click_image_point(page, "#cam1", uv[1])
        wait_until(lambda: runtime.targets.target.pending is not None, "the first click", 10.0)
        # the epipolar lines of the first click, in the other two cameras
        page.wait_for_function(
            "() => ['#cam0', '#cam2'].every("
            "  (c) => document.querySelector(c).dataset.epipolar === '1')"
            " && document.querySelector('#cam1').dataset.epipolar === ''",
            timeout=5_000,
        )
        page.wait_for_timeout(300)
        page.screenshot(path=str(shots / "3cams-1-first-click.png"))
        _click_image_point(page, "#cam2", uv[2])
        wait_until(lambda: runtime.targets.target.mode == "pixels", "the second click", 10.0)
        assert np.linalg.norm(runtime.targets.target.point_mm - TARGET_MM) < 10.0
        s_star = runtime.targets.target.s_star
        assert s_star is not None and s_star.shape == (6,)

        page.click("#track-start")
        page.wait_for_function(
            "() => { const v = document.querySelector('#e-max').dataset.value;"
            " return v !== '' && v !== undefined && Number(v) < 1.0; }",
            timeout=60_000,
        )
        # and, from the API's telemetry, below 1 px in every one of the three cameras
        deadline = time.monotonic() + 30.0
        while True:
            es = [c["e_norm"] for c in _telemetry(page)["cameras"]]
            if len(es) == 3 and all(e is not None and e < 1.0 for e in es):
                break
            assert time.monotonic() < deadline, f"not below 1 px in all three cameras: {es}"
            page.wait_for_timeout(100)
        page.wait_for_timeout(1000)
        page.screenshot(path=str(shots / "3cams-2-tracking.png"))

        # the cameras' own rate (the badge's tooltip): never above the loop's (a loaded
        # machine makes the loop overrun, so it may be below); the badge: what is drawn
        rate = 1.0 / runtime.period_s
        for c in range(3):
            fps = float(page.get_attribute(f"#cam{c}-fps", "data-camera-fps") or "nan")
            assert 0 < fps < 1.05 * rate, (c, fps, rate)
            drawn = float(page.get_attribute(f"#cam{c}-fps", "data-fps") or "nan")
            assert 0 < drawn < 1.05 * rate, (c, drawn, rate)
        browser.close()
    assert not errors, errors


def test_the_fps_badge_counts_captures_not_arrivals(server) -> None:
    """A burst of 50 queued frames of a 20.8 Hz camera arrives at once: the rate comes out
    as 20.8 from their sequence numbers and capture times (arrival-based: ~50)."""
    url, _ = server
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page()
        page.goto(url)
        fps = page.evaluate(
            """async () => {
                const { sourceFps } = await import('/js/camera-render.js');
                const period = 1 / 20.8;
                const burst = Array.from(
                    { length: 50 }, (_, i) => ({ seq: 100 + i, t: 1e9 + i * period }));
                // every other frame dropped by a slow client: the rate is the camera's
                const skipped = burst.filter((_, i) => i % 2 === 0);
                // the server restarted: its sequence numbers start again
                const again = burst.slice(0, 10).map((f) => ({ seq: f.seq - 100, t: f.t + 5 }));
                const restart = [...burst, ...again];
                return [sourceFps(burst), sourceFps(skipped), sourceFps(restart),
                        sourceFps(burst.slice(0, 1)), sourceFps(burst, 0.5)];
            }"""
        )
        browser.close()
    window_2s, skipped, restart, one, window_half = fps
    # (capture times are Unix seconds: doubles resolve them to about a microsecond)
    assert abs(window_2s - 20.8) < 1e-3 and abs(skipped - 20.8) < 1e-3
    assert abs(restart - 20.8) < 1e-3 and one is None and abs(window_half - 20.8) < 1e-3


# a disk that is always "full": the refusal threshold above any disk's free space
@pytest.mark.parametrize(
    "server", [{"storage_warn_free_mb": 1e9, "storage_refuse_free_mb": 1e9}], indirect=True
)
def test_a_full_disk_is_a_banner_and_refuses_trials(server, shots: Path) -> None:
    """Below the refusal threshold the page says so at the top (an alert, with the free
    space and the threshold from status.storage), and the trial's start is refused
    with the same reason."""
    url, app = server
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page()
        page.goto(url)
        banner = page.locator("#storage-banner")
        banner.wait_for(state="visible", timeout=20_000)
        text = banner.text_content() or ""
        assert "DISK FULL" in text and "below the refusal threshold of 1000000000 MB" in text, text
        assert banner.get_attribute("role") == "alert"
        assert "banner-danger" in (banner.get_attribute("class") or "")
        refused = app.state.runtime.status().refused
        assert "free some space" in refused["trial_start"]
        page.screenshot(path=str(shots / "disk-full.png"))
        browser.close()
