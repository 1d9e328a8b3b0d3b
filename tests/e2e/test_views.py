"""What the plots and the 3D view show (Chromium, as tests/e2e/test_browser.py drives
it): the error plots draw only the cycles in which the robot servos, so the target's
return to its stand after a trial (some 100 px and mm away) is a gap, not a jump that
reads as a divergence; and viser's own panel starts minimized, leaving the console's
small 3D view to the robot. Screenshots go to $E2E_SHOTS (default: the test's tmp
folder)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.app.conftest import free_port
from tests.e2e.test_browser import CHROMIUM, CHROMIUM_ARGS, playwright_sync, server  # noqa: F401


@pytest.fixture
def shots(tmp_path: Path) -> Path:
    folder = Path(os.environ.get("E2E_SHOTS", tmp_path / "shots"))
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def test_the_error_plots_draw_only_servoing_cycles(server) -> None:  # noqa: F811
    url, _ = server
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page()
        page.goto(url)
        rows = page.evaluate(
            """async () => {
                const { plotRow } = await import('/js/plots.js');
                const tel = (state, e, mm) => ({
                    t: 1.0, state, dq_rad_s: 0.01, dq_clip_rad_s: 1.44, accel_limited: false,
                    cameras: [{ e_norm: e }, { e_norm: e }], err_3d_mm: { true: mm, vms: mm } });
                return [plotRow(tel('tracking', 0.5, 0.2), 2), plotRow(tel('holding', 0.5, 0.2), 2),
                        plotRow(tel('idle', 150, 120), 2), plotRow(tel('stopping', 150, 120), 2),
                        plotRow(tel('homing', 150, 120), 2), plotRow({ state: 'tracking' }, 2)];
            }"""
        )
        browser.close()
    tracking, holding, idle, stopping, homing, no_time = rows
    assert tracking == [1.0, 0.5, 0.5, 0.2, 0.2, 0.01, 1.44, None], tracking
    assert holding == tracking
    # not servoing: the errors are gaps, the command's steps are still drawn
    for row in (idle, stopping, homing):
        assert row == [1.0, None, None, None, None, 0.01, 1.44, None], row
    assert no_time is None


@pytest.mark.parametrize("server", [{"viser": True, "viser_port": free_port()}], indirect=True)
def test_the_3d_views_panel_starts_minimized(server, shots: Path) -> None:  # noqa: F811
    url, _ = server
    errors: list[str] = []
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(url)
        page.wait_for_function(
            "() => document.querySelector('#viser-frame').src.startsWith('http')", timeout=20_000
        )
        frame = page.frame_locator("#viser-frame")
        # the panel is there, minimized: its title on the rail, its contents hidden
        frame.get_by_text("csm-console 3D").first.wait_for(state="visible", timeout=60_000)
        page.wait_for_timeout(2000)  # the panel's placement arrives after its contents
        button = frame.get_by_text("Propose gizmo as target")
        assert button.count() == 0 or not button.first.is_visible()
        page.locator(".viser-panel").screenshot(path=str(shots / "3d-view-panel-minimized.png"))
        browser.close()
    assert not errors, errors
