"""Bring-up in Chromium on the AVR rig (docs/rig-avr.toml: the firmware in C on simavr's
ATmega2560, the simulated world moved by its step output): the drives on from their
button, a joint jogged while its button is held, Home (the firmware seeks its endstops,
the page shows the robot homing, then homed), the drives off. Skipped without the AVR
toolchain or Chromium, except under CI=true, where either fails; on a host too loaded
to run the simulated MCU in real time, a failure is a skip with what was measured
(tests/firmware/conftest.py, MCUWatch), except under CI=true."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from tests.e2e.test_browser import (  # noqa: F401
    CHROMIUM,
    CHROMIUM_ARGS,
    joint_angles,
    playwright_sync,
    server,
    shots,
    wait_until,
)
from tests.firmware.conftest import (
    MCUWatch,
    built,  # noqa: F401 (builds the firmware, or skips)
)

# the pre-plan of the session, the console on the simulated board and its homing or trial
pytestmark = pytest.mark.timeout(300)

RIG_FILE = Path(__file__).resolve().parents[2] / "docs" / "rig-avr.toml"
PLUS = "[data-testid=jog-joint0-plus]"
ENDSTOP = 1.70  # the rig file's endstop angle (the firmware's default), rad
BACKOFF = 0.15  # homed joints wait this far below it, rad


@pytest.mark.parametrize("server", [{"rig_file": RIG_FILE}], indirect=True)
def test_drives_jog_home_and_drives_off_on_the_avr_rig(server, shots: Path) -> None:  # noqa: F811
    url, app = server
    rt = app.state.runtime
    watch = MCUWatch(rt.setup.rig.emulator.status, rt.setup.rig.robot)
    try:
        _bring_up(url, app, shots)
    except (AssertionError, playwright_sync.Error) as exc:
        watch.check(f"the bring-up failed: {str(exc)[:400]}")
        raise


def _bring_up(url: str, app, shots: Path) -> None:  # noqa: F811
    rt = app.state.runtime
    robot = rt.setup.rig.robot  # the SerialRobot on the harness's pty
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
        assert rt.setup.kind == "emulator" and robot.status()["firmware_version"] == "csm-avr 0.1.0"
        assert not robot.status()["homed"]
        # the drives on
        page.click("#drives-on")
        page.wait_for_function(
            f"() => !document.querySelector('{PLUS}').disabled"
            " && document.querySelector('#jog-drives').dataset.enabled === '1'"
            " && !document.querySelector('#home-btn').disabled",
            timeout=10_000,
        )
        wait_until(lambda: robot.enabled, "the firmware did not enable", 5.0)
        page.screenshot(path=str(shots / "avr-1-drives-on.png"))

        # jog joint 0 up while its button is held: the firmware's steps move it
        start = joint_angles(app)
        page.hover(PLUS)
        page.mouse.down()
        wait_until(lambda: rt.jog.active, "the jog did not start", 5.0)
        time.sleep(1.0)
        page.mouse.up()
        wait_until(lambda: not rt.jog.active, "the release did not end the jog", 2.0)
        time.sleep(0.5)
        moved = joint_angles(app) - start
        assert moved[0] > 0.05 and np.all(np.abs(moved[1:]) < 2e-3), moved
        page.screenshot(path=str(shots / "avr-2-jogged.png"))

        # Home: the firmware seeks the endstops; the page shows it, then the robot is homed
        page.click("#home-btn")
        wait_until(lambda: rt.jog.homing(), "homing did not start", 5.0)
        page.wait_for_function(
            "() => document.querySelector('#jog-answer').textContent.includes('homing')",
            timeout=5000,
        )
        # no jog while homing (the buttons follow the status the page polls)
        page.wait_for_function(f"() => document.querySelector('{PLUS}').disabled", timeout=5000)
        page.screenshot(path=str(shots / "avr-3-homing.png"))
        wait_until(lambda: not rt.jog.homing(), "homing did not end", 90.0)
        st = robot.status()
        assert st["homed"] and st["enabled"] and st["fault"] is None, st
        time.sleep(0.3)
        np.testing.assert_allclose(joint_angles(app), ENDSTOP - BACKOFF, atol=0.005)
        page.wait_for_function(f"() => !document.querySelector('{PLUS}').disabled", timeout=10_000)
        page.screenshot(path=str(shots / "avr-4-homed.png"))

        # the drives off
        page.click("#drives-off")
        wait_until(lambda: not robot.enabled, "the firmware did not disable", 5.0)
        page.wait_for_function(
            "() => document.querySelector('#jog-drives').dataset.enabled !== '1'", timeout=10_000
        )
        assert robot.status()["homed"] and not rt.motion.stopped
        page.screenshot(path=str(shots / "avr-5-drives-off.png"))
        browser.close()
    assert errors == []
