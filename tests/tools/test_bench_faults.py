"""bench-faults' verdict and table (the run itself starts a console for a minute or more:
`csm-console bench-faults`, docs/security.md)."""

from __future__ import annotations

import json

from csm_console.tools.bench_faults import CASES, CaseResult, format_report, to_json


def _result(**kw: object) -> CaseResult:
    base: dict[str, object] = {
        "case": "flood 100/s from a second client",
        "seconds": 10.0,
        "heartbeats": 11,
        "heartbeats_ok": 11,
        "heartbeat_max_ms": 9.0,
        "tracking_s": 10.0,
        "lease_kept": True,
        "attack": {"requests": 992, "codes": {"409": 238, "429": 754}},
        "rss_mb": 191.0,
    }
    return CaseResult(**{**base, **kw})  # type: ignore[arg-type]


def test_the_target_is_the_lease_kept_and_the_tracking_uninterrupted() -> None:
    assert _result().met
    assert not _result(lease_kept=False).met
    assert not _result(tracking_s=0.1).met  # a cross-site STOP latched the robot
    assert _result(heartbeats_ok=10).met  # one late heartbeat does not lose the lease
    assert _result(heartbeats=0, heartbeats_ok=0).heartbeat_rate == 0.0


def test_the_table_and_the_json() -> None:
    results = [_result(), _result(case="cross-site STOP", lease_kept=False, tracking_s=0.1)]
    table = format_report(results).splitlines()
    assert len(table) == 4 and table[0].startswith("| case |")
    assert "| 11/11 (100 %) |" in table[2] and "| met |" in table[2]
    assert "409 × 238, 429 × 754" in table[2]
    assert "| NO | NOT met |" in table[3]
    rows = json.loads(to_json(results))
    assert rows[0]["met"] and not rows[1]["met"] and rows[0]["heartbeat_rate"] == 1.0
    names = [name for name, _ in CASES]
    assert names[0] == "no load" and len(names) == len(set(names)) == 7
