"""The page says what runs (Chromium, as tests/e2e/test_browser.py drives it): Run trial
and Track the ring are disabled without a pre-plan, saying why; the settings' Apply and
Revert have their own tooltips once the page holds the lease; the Gain k field is
disabled while improved's loop model sets it; the trial table names the gain that ran
(or "own gains"), sets no cancelled trial beside the paper's full-trial figure, writes
times in UTC as the server's messages do and has a rig column; the epipolar legend is
the colour the line is drawn in."""

from __future__ import annotations

import re
from pathlib import Path

from csm_console.app.control_schemas import ControlConfig
from tests.app.conftest import RIG_ID, save_preplan
from tests.e2e.test_browser import CHROMIUM, CHROMIUM_ARGS, playwright_sync, server  # noqa: F401

FRONTEND = Path(__file__).resolve().parents[2] / "frontend"


def _title(page, sel: str) -> str:
    return str(page.eval_on_selector(sel, "e => e.title"))


def _disabled(page, sel: str) -> bool:
    return bool(page.eval_on_selector(sel, "e => e.disabled"))


def test_the_labels_say_what_runs(server, sim_rig_and_preplan) -> None:  # noqa: F811
    url, app = server
    rt = app.state.runtime
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(url)
        page.wait_for_function(
            "() => document.querySelector('#control-holder').dataset.control === 'you'"
            " && document.querySelector('#rig-id').textContent.includes('sim')",
            timeout=20_000,
        )
        page.wait_for_timeout(1500)  # a few status polls and telemetry messages
        # no pre-plan yet: what needs one is disabled and says so
        for sel in ("#trial-run", "#target-ring"):
            assert _disabled(page, sel), sel
            assert "no pre-plan" in _title(page, sel), (sel, _title(page, sel))
        # the page holds the lease: no control tooltip left on the settings' buttons
        for sel in ("#config-apply", "#config-revert"):
            assert "do not have control" not in _title(page, sel), _title(page, sel)
        assert _title(page, "#config-revert") == "no edits to revert"
        # improved with its own gains: the loop model sets k, the field is disabled
        assert _disabled(page, "#config-form input[name=gain]")
        assert "loop model" in _title(page, "#config-form input[name=gain]")

        # a pre-plan, and trials as the table lists them
        save_preplan(rt.data_dir, sim_rig_and_preplan[2], RIG_ID)
        rt.call(lambda: rt.preplan.load(None))
        config = ControlConfig().model_dump()
        ran = {**config, "gain_run": 10.15, "gain_source": "loop model"}
        params = {"speed_mm_s": 120.0, "seed": 1}
        done = rt.store.create_trial("conveyor", params, ran, rt.rig_id, {})
        rt.store.finish(done, "complete", {"rms_mm": 0.51}, 20.0)
        cut = rt.store.create_trial("conveyor", params, ran, rt.rig_id, {})
        rt.store.finish(cut, "cancelled", {"rms_mm": 0.3}, 3.2, "cancelled by the operator")
        other = rt.store.create_trial("conveyor", params, config, "sim-paper-seed0-3cams", {})
        rt.store.finish(other, "complete", {"rms_mm": 0.8}, 20.0)
        rt.store.flush()
        page.reload()
        page.wait_for_function(
            "() => document.querySelectorAll('#trial-table tbody tr[data-id]').length === 3"
            " && !document.querySelector('#trial-run').disabled"
            # the registered controllers arrived: the table names what each config ran
            " && document.querySelector('#config-form select[name=controller]').options.length"
            " && document.querySelector('#rig-id').textContent.includes('sim')",
            timeout=20_000,
        )
        assert not _disabled(page, "#target-ring")

        def cells(trial_id: int) -> dict[str, str]:
            row = f"#trial-table tbody tr[data-id='{trial_id}']"
            tds = page.locator(f"{row} td")
            paper = page.locator(f"{row} td.paper")
            return {
                "created": tds.nth(1).inner_text(),
                "rig": tds.nth(2).inner_text(),
                "rig_class": tds.nth(2).get_attribute("class") or "",
                "controller": tds.nth(4).inner_text(),
                "paper": paper.inner_text(),
                "paper_title": paper.get_attribute("title") or "",
            }

        c = cells(done)
        assert c["controller"] == "improved k=10.15 (loop model) KF", c
        assert c["paper"] == "18.65", c  # Table 2, 120 mm/s, k = 3.1: the bench's reference
        assert "own gains" in c["paper_title"], c
        assert re.fullmatch(r"\d\d:\d\d:\d\d UTC", c["created"]), c
        assert c["rig"] == RIG_ID and "other-rig" not in c["rig_class"], c
        c = cells(cut)
        assert c["paper"] == "—" and "cancelled trial is not scored" in c["paper_title"], c
        c = cells(other)
        assert c["controller"] == "improved own gains KF", c  # stored before gain_run
        assert c["rig"] == "sim-paper-seed0-3cams" and "other-rig" in c["rig_class"], c

        # the epipolar legend is the colour camera-render.js draws the line in
        drawn = re.search(
            r'epi: "#([0-9a-f]{6})"', (FRONTEND / "js" / "camera-render.js").read_text()
        )
        assert drawn is not None
        rgb = tuple(int(drawn.group(1)[i : i + 2], 16) for i in (0, 2, 4))
        legend = page.evaluate(
            "() => getComputedStyle(document.querySelector('.lg-epi'), '::before').borderTopColor"
        )
        assert legend == "rgb({}, {}, {})".format(*rgb), legend
        assert not errors, errors
        browser.close()
