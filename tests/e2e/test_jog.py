"""The jog panel in Chromium on the simulated rig (as tests/e2e/test_browser.py drives
it): the drives are enabled from their button, holding a joint's button jogs it, a
release, the pointer leaving the button and a lost focus stop it, and a page without the
control lease cannot jog (its buttons are disabled, the API refuses it)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from tests.e2e.test_browser import (  # noqa: F401
    CHROMIUM,
    CHROMIUM_ARGS,
    joint_angles,
    playwright_sync,
    server,
    shots,
    wait_until,
)

PLUS = "[data-testid=jog-joint0-plus]"


def _rests(app, tol: float = 2e-4) -> bool:
    """The joints stay where they are for 0.3 s."""
    before = joint_angles(app)
    time.sleep(0.3)
    return bool(np.all(np.abs(joint_angles(app) - before) < tol))


def _stopped_by(page, rt, event: str) -> None:
    """The page ended its jog on ``event``, and the server's jog stays ended (no
    refreshes come any more)."""
    deadline = time.monotonic() + 2.0
    while (why := page.get_attribute("#jog-info", "data-released")) != event:
        assert time.monotonic() < deadline, f"the page's jog ended by {why!r}, not {event}"
        time.sleep(0.05)
    wait_until(lambda: not rt.jog.active, f"{event} did not stop the jog", 1.0)
    time.sleep(0.5)
    assert not rt.jog.active, f"the page jogs on after {event}"


def test_a_joint_jogs_while_its_button_is_held(server, shots: Path) -> None:  # noqa: F811
    url, app = server
    rt = app.state.runtime
    errors: list[str] = []
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1600, "height": 1300})
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(url)
        page.wait_for_function(
            "() => document.querySelector('#control-holder').dataset.control === 'you'"
            " && document.querySelector('#jog-joint0-angle').dataset.value",
            timeout=20_000,
        )
        # the drives are off: no jog until they are enabled
        page.wait_for_function(f"() => document.querySelector('{PLUS}').disabled")
        assert "drives are off" in (page.get_attribute(PLUS, "title") or "")
        # the soft limits are shown, the rig's
        lo, hi = rt.jog.soft_limits()
        assert page.text_content("#jog-limits") == f"({lo:.2f} … {hi:.2f} rad)"
        # homing: the simulated rig has no endstops, the button says why
        assert page.is_disabled("#home-btn")
        assert "cannot home" in (page.get_attribute("#home-btn", "title") or "")
        page.click("#drives-on")
        page.wait_for_function(
            f"() => !document.querySelector('{PLUS}').disabled"
            " && document.querySelector('#jog-drives').dataset.enabled === '1'"
        )
        assert rt.jog.drives_enabled
        assert page.text_content("#jog-answer") == "drives enabled"
        page.screenshot(path=str(shots / "jog-1-drives-on.png"))

        # hold: the joint moves, the others do not
        start = joint_angles(app)
        page.hover(PLUS)
        page.mouse.down()
        wait_until(lambda: rt.jog.active, "the jog did not start", 5.0)
        # refreshed while held (on a loaded 2-core VM a refresh may come late: the jog
        # then ends and the next refresh starts it again — safe, not smooth)
        held = []
        for _ in range(20):
            held.append(rt.jog.active)
            time.sleep(0.05)
        assert sum(held) >= 10, (held, rt.jog.note)
        moved = joint_angles(app) - start
        assert moved[0] > 0.05 and np.all(np.abs(moved[1:]) < 1e-3), moved
        page.wait_for_function(
            "() => document.querySelector('#jog-info').dataset.active === '1'", timeout=3000
        )
        page.screenshot(path=str(shots / "jog-2-held.png"))
        # release: it stops
        page.mouse.up()
        _stopped_by(page, rt, "pointerup")
        wait_until(lambda: _rests(app), "the joint did not come to rest", 5.0)
        assert not rt.motion.stopped  # a release is no STOP
        page.wait_for_function(
            "() => document.querySelector('#jog-info').textContent.includes('released')",
            timeout=3000,
        )
        page.screenshot(path=str(shots / "jog-3-released.png"))

        # the pointer leaves the button: it stops
        page.hover("[data-testid=jog-joint1-minus]")
        page.mouse.down()
        wait_until(lambda: rt.jog.active, "the second jog did not start", 5.0)
        page.mouse.move(5, 5)
        _stopped_by(page, rt, "pointerleave")
        page.mouse.up()
        # the window loses focus: it stops
        page.hover("[data-testid=jog-z-minus]")
        page.mouse.down()
        wait_until(lambda: rt.jog.active, "the z jog did not start", 5.0)
        page.evaluate("() => window.dispatchEvent(new Event('blur'))")
        _stopped_by(page, rt, "blur")
        page.mouse.up()
        # the page is hidden: it stops
        page.hover("[data-testid=jog-x-plus]")
        page.mouse.down()
        wait_until(lambda: rt.jog.active, "the x jog did not start", 5.0)
        page.evaluate(
            "() => { Object.defineProperty(document, 'visibilityState', {value: 'hidden',"
            " configurable: true}); document.dispatchEvent(new Event('visibilitychange')); }"
        )
        _stopped_by(page, rt, "visibilitychange")
        page.mouse.up()
        wait_until(lambda: _rests(app), "the robot did not come to rest", 5.0)

        # another page, without the lease: its buttons are off and the API refuses a jog
        other = browser.new_context().new_page()
        other.goto(url)
        other.wait_for_function(
            "() => document.querySelector('#control-holder').dataset.control"
            " && document.querySelector('#control-holder').dataset.control !== 'you'"
            f" && document.querySelector('{PLUS}').disabled",
            timeout=20_000,
        )
        answer = other.evaluate(
            """async () => {
                const r = await fetch('/api/jog', {method: 'POST',
                    headers: {'Content-Type': 'application/json'},
                    body: JSON.stringify({axis: 'joint0', direction: 1})});
                return [r.status, (await r.json()).detail];
            }"""
        )
        assert answer[0] == 409 and "lease" in answer[1], answer
        assert not rt.jog.active
        other.screenshot(path=str(shots / "jog-4-no-lease.png"))
        browser.close()
    assert errors == []
