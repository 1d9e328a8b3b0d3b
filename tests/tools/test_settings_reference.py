"""The command line and the settings reference: docs/settings.md is what the settings
model generates (a setting added, removed or changed without it fails here); ``serve
--help`` points to it; ``serve --viser-port`` moves the 3D view; the top-level help
speaks to the operator, not to the module's developers."""

from __future__ import annotations

from pathlib import Path

import pytest

from csm_console.app import main
from csm_console.app.settings import Settings
from csm_console.tools import cli
from csm_console.tools.settings_reference import reference

DOC = Path(__file__).resolve().parents[2] / "docs" / "settings.md"


def test_the_settings_reference_is_the_models() -> None:
    assert DOC.read_text() == reference(), (
        "docs/settings.md is out of date: csm-console settings-reference > docs/settings.md"
    )
    for name in Settings.model_fields:
        assert f"| `{name}` | `CSM_{name.upper()}` |" in reference(), name


def _help(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    assert exit_.value.code == 0
    return " ".join(capsys.readouterr().out.split())  # argparse wraps its lines


def test_the_help_points_to_the_reference(capsys: pytest.CaptureFixture[str]) -> None:
    top = _help(["--help"], capsys)
    assert "docs/settings.md" in top and "csm-console serve" in top
    assert "One parser" not in top and "subcommand one function" not in top
    serve = _help(["serve", "--help"], capsys)
    assert "docs/settings.md" in serve and "--viser-port" in serve
    assert "(README)" not in serve  # the README has no settings reference


def test_serve_viser_port(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """``--viser-port`` reaches the settings the console is created with (over
    CSM_VISER_PORT, as every option is over its variable)."""
    import uvicorn

    seen: list[Settings] = []
    monkeypatch.setenv("CSM_VISER_PORT", "8090")
    monkeypatch.setattr(main, "create_app", lambda s: seen.append(s) or object())
    monkeypatch.setattr(uvicorn.Server, "run", lambda self: None)
    monkeypatch.setattr(uvicorn.Server, "__init__", lambda self, config: None)
    monkeypatch.setattr("csm_console.app.server.server_config", lambda app_, settings: None)
    data = str(tmp_path / "data")
    assert cli.main(["serve", "--viser-port", "8123", "--data-dir", data]) == 0
    assert cli.main(["serve", "--data-dir", data]) == 0
    assert [s.viser_port for s in seen] == [8123, 8090]
