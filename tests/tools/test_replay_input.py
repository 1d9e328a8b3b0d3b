"""POST /api/replay of a replay server (issue 30, item 8's input part): a speed of
Infinity, NaN or 1e400 and an index of 1e400 were 500s (the 422 could not echo them);
unknown fields were accepted. Against the replay app served by uvicorn on loopback."""

from __future__ import annotations

from pathlib import Path

import httpx

from csm_console.tools.replay import create_replay_app
from tests.app.conftest import console_settings, free_port, serve_live
from tests.tools.test_replay import recording  # noqa: F401 (a fixture)

BAD = (
    '{"speed": Infinity}',
    '{"speed": -Infinity}',
    '{"speed": NaN}',
    '{"speed": 1e400}',
    '{"speed": 5e-324}',
    '{"speed": "2"}',
    '{"index": 1e400}',
    '{"index": 3.0}',
    '{"index": true}',
    '{"playing": "yes"}',
    '{"index": 1, "extra": 1}',
)


def test_bad_replay_controls_are_422(recording: Path, tmp_path: Path) -> None:  # noqa: F811
    settings = console_settings(tmp_path / "replay-data", port=free_port())
    with serve_live(create_replay_app(recording, settings), settings) as base:
        with httpx.Client(base_url=base, timeout=5) as c:
            for body in BAD:
                r = c.post(
                    "/api/replay", content=body, headers={"Content-Type": "application/json"}
                )
                assert r.status_code == 422, (body, r.text)
            r = c.post("/api/replay", json={"index": 2, "speed": 2, "playing": False})
            assert r.status_code == 200 and r.json()["index"] == 2
