"""Settings sources and who may operate."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi import FastAPI
from pydantic import ValidationError
from starlette.requests import Request

from app.access import client_role
from app.cli import main as cli_main
from app.settings import Settings, load_settings


def test_toml_then_environment_then_arguments(tmp_path: Path, monkeypatch) -> None:
    toml = tmp_path / "console.toml"
    toml.write_text('port = 8123\ngain = 3.0\ncontroller = "paper"\n')
    s = load_settings(toml)
    assert (s.port, s.gain, s.controller, s.host) == (8123, 3.0, "paper", "127.0.0.1")
    monkeypatch.setenv("CSM_PORT", "9001")
    assert load_settings(toml).port == 9001
    assert load_settings(toml, port=9002).port == 9002


@pytest.mark.parametrize(
    "text",
    ["gain = inf\n", "gain = -1\n", "no_such_key = 1\n", 'host = "example.com"\n'],
)
def test_bad_settings_are_refused(tmp_path: Path, text: str) -> None:
    toml = tmp_path / "bad.toml"
    toml.write_text(text)
    with pytest.raises(ValidationError):
        load_settings(toml)


def test_missing_settings_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_settings(tmp_path / "missing.toml")


def test_serve_refuses_a_public_address_without_a_token(capsys) -> None:
    assert cli_main(["serve", "--host", "0.0.0.0", "--port", "0"]) == 2
    assert "operator_token" in capsys.readouterr().err


def _request(host: str, headers: dict[str, str] | None = None, token: str | None = None) -> Request:
    app = FastAPI()
    app.state.settings = Settings(operator_token=token)
    raw = [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    scope = {
        "type": "http",
        "app": app,
        "client": (host, 50000),
        "headers": raw,
        "query_string": b"",
        "method": "GET",
        "path": "/",
    }
    return Request(scope)


def test_roles() -> None:
    assert client_role(_request("127.0.0.1")) == "operator"
    assert client_role(_request("127.0.0.1", {"X-CSM-Role": "monitor"})) == "monitor"
    assert client_role(_request("10.0.0.7")) == "monitor"  # remote, no token configured
    assert client_role(_request("10.0.0.7", {"X-CSM-Token": "s3cret"}, token="s3cret")) == (
        "operator"
    )
    assert client_role(_request("10.0.0.7", {"X-CSM-Token": "wrong"}, token="s3cret")) == (
        "monitor"
    )
