"""Settings sources and who may operate."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi import FastAPI
from pydantic import ValidationError
from starlette.requests import Request
from starlette.websockets import WebSocket

from csm_console.app.access import client_role
from csm_console.app.settings import Settings, load_settings
from csm_console.tools.cli import main as cli_main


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


def _scope(
    kind: str, host: str, headers: dict[str, str] | None, token: str | None, query: str
) -> dict[str, object]:
    app = FastAPI()
    app.state.settings = Settings(operator_token=token)
    raw = [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    return {
        "type": kind,
        "app": app,
        "client": (host, 50000),
        "headers": raw,
        "query_string": query.encode(),
        "method": "GET",
        "path": "/",
    }


def _request(
    host: str, headers: dict[str, str] | None = None, token: str | None = None, query: str = ""
) -> Request:
    return Request(_scope("http", host, headers, token, query))


def _websocket(host: str, token: str | None = None, query: str = "") -> WebSocket:
    async def never() -> dict[str, object]:
        raise AssertionError("not received in this test")

    async def discard(message: object) -> None:
        pass

    return WebSocket(_scope("websocket", host, None, token, query), never, discard)  # type: ignore[arg-type]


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


def test_the_token_as_bearer_and_only_websockets_in_the_query() -> None:
    remote = "10.0.0.7"
    bearer = {"Authorization": "Bearer s3cret"}
    assert client_role(_request(remote, bearer, token="s3cret")) == "operator"
    assert client_role(_request(remote, {"Authorization": "Bearer no"}, token="s3cret")) == (
        "monitor"
    )
    assert client_role(_request(remote, {"Authorization": "Basic s3cret"}, token="s3cret")) == (
        "monitor"
    )
    # a token in a URL ends up in logs and browser history: HTTP requests must not use it
    assert client_role(_request(remote, token="s3cret", query="token=s3cret")) == "monitor"
    # a browser cannot set a WebSocket's headers
    assert client_role(_websocket(remote, token="s3cret", query="token=s3cret")) == "operator"
    assert client_role(_websocket(remote, token="s3cret", query="token=wrong")) == "monitor"


def test_the_token_is_a_secret() -> None:
    settings = Settings(operator_token="s3cret")
    assert "s3cret" not in repr(settings) and "s3cret" not in str(settings.model_dump())
    assert settings.operator_token is not None
    assert settings.operator_token.get_secret_value() == "s3cret"
