"""The settings form offers what the registry of controllers declares (Chromium, as
tests/e2e/test_browser.py drives it): the controller select lists exactly the names of
GET /api/controllers, the selected controller shows one input per key of its options and
switches (named as the key, labelled with its description), the others' stay hidden,
and Apply still sends every field of ControlConfig."""

from __future__ import annotations

import json

from csm_console.app.control_schemas import ControlConfig, controller_infos
from tests.e2e.test_browser import CHROMIUM, CHROMIUM_ARGS, playwright_sync, server  # noqa: F401

FORM = "#config-form"


def _keys(info) -> list[str]:
    return [o.key for o in info.options] + [s.key for s in info.switches]


def _label(description: str, name: str) -> str:
    prefix = f"{name}: "
    return description[len(prefix) :] if description.startswith(prefix) else description


def _shown_keys(page) -> list[str]:
    """The names of the inputs in the controllers' fieldset that are visible now."""
    return list(
        page.eval_on_selector_all(
            "#controller-opts input[name]",
            "els => els.filter(e => e.checkVisibility()).map(e => e.name)",
        )
    )


def test_the_settings_follow_the_registry(server) -> None:  # noqa: F811
    url, app = server
    infos = {c.name: c for c in controller_infos()}
    config = ControlConfig().model_dump()
    with playwright_sync.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(url)
        page.wait_for_function(
            "() => document.querySelector('#control-holder').dataset.control === 'you'"
            f" && document.querySelector('{FORM} select[name=controller]').options.length > 0"
            f" && !document.querySelector('{FORM} select[name=controller]').disabled",
            timeout=20_000,
        )
        select = f"{FORM} select[name=controller]"
        names = page.eval_on_selector_all(f"{select} option", "os => os.map(o => o.value)")
        assert names == list(infos), names
        assert page.eval_on_selector(select, "e => e.value") == config["controller"]

        # every key of every controller: one input, named as the key, filled from the status
        for info in infos.values():
            for key in _keys(info):
                assert page.locator(f"{FORM} [name={key}]").count() == 1, key
                value = page.eval_on_selector(
                    f"{FORM} input[name={key}]",
                    "e => e.type === 'checkbox' ? e.checked : Number(e.value)",
                )
                assert value == config[key], (key, value, config[key])

        # improved: its options and switches, each labelled with its description
        page.select_option(select, "improved")
        improved = infos["improved"]
        assert sorted(_shown_keys(page)) == sorted(_keys(improved))
        assert page.is_visible("#controller-opts")
        for entry in [*improved.options, *improved.switches]:
            field = page.locator(f"{FORM} input[name={entry.key}]")
            kind = "checkbox" if isinstance(entry.default, bool) else "number"
            assert field.get_attribute("type") == kind, entry.key
            label = page.locator(f"#controller-opts label:has(input[name={entry.key}])")
            assert _label(entry.description, "improved") in label.inner_text(), entry.key
            if kind == "number":
                assert float(field.get_attribute("min")) == entry.minimum, entry.key
                assert float(field.get_attribute("max")) == entry.maximum, entry.key

        # any other controller: only its own keys show (none at all: no fieldset)
        for name, info in infos.items():
            page.select_option(select, name)
            assert sorted(_shown_keys(page)) == sorted(_keys(info)), name
            assert page.is_visible("#controller-opts") == bool(_keys(info)), name

        # Apply sends every field of ControlConfig, as before (the hidden keys included)
        page.select_option(select, "paper")
        with page.expect_request(
            lambda r: r.url.endswith("/api/config") and r.method == "PUT"
        ) as sent:
            page.click("#config-apply")
        body = json.loads(sent.value.post_data or "{}")
        assert set(ControlConfig.model_fields) <= set(body), body
        assert body == {**body, **config, "controller": "paper"}, body
        page.wait_for_function(
            "() => document.querySelector('#config-dirty').hidden", timeout=10_000
        )
        assert app.state.runtime.control.controller == "paper"
        assert not errors, errors
        browser.close()
