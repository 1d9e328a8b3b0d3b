"""Rigs drawn at random within the robustness ranges (csm_console.controller.sim.variants)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from csm_console.app.rigfile import load_rig_file
from csm_console.controller.sim.variants import ROBUSTNESS_RANGES, draw_variant, variant_toml
from csm_console.controller.study.experiments import profile_config, with_overrides


def _within(value: float, lo_hi: tuple[float, float], rel: float = 1e-3) -> bool:
    lo, hi = lo_hi
    slack = rel * max(abs(lo), abs(hi))
    return lo - slack <= value <= hi + slack


def test_every_drawn_value_is_within_the_ranges_and_spans_them() -> None:
    base = profile_config("paper")
    rng = np.random.default_rng(3)
    draws = [draw_variant(rng, base) for _ in range(300)]
    r = ROBUSTNESS_RANGES
    taus = [d["dynamics"]["tau_s"] for d in draws]
    assert all(_within(t, r.tau_s) for t in taus)
    assert min(taus) < 0.026 and max(taus) > 0.074  # the draws reach both ends
    assert all(_within(d["dynamics"]["max_speed"], r.max_speed_rad_s) for d in draws)
    assert all(_within(d["dynamics"]["max_accel"], r.max_accel_rad_s2) for d in draws)
    assert all(_within(d["camera_latency_s"], r.camera_latency_s) for d in draws)
    assert all(_within(d["render"]["read_noise"], r.read_noise) for d in draws)
    assert all(_within(d["k1"], r.k1) for d in draws)
    assert all(_within(d["focal_px"], r.focal_px) for d in draws)
    for d in draws:
        scale = d["errors"]["length_mm"] / base.errors.length_mm
        assert _within(scale, r.error_scale)
        assert d["errors"]["arm_angle_deg"] == pytest.approx(
            scale * base.errors.arm_angle_deg, abs=2e-3
        )
        (x0, y0, z0), (x1, y1, z1) = d["camera_offsets"]
        assert (y0, y1) == (base.camera_offsets[0][1], base.camera_offsets[1][1])
        # one camera off its axis position by at most 300 mm, the other in place
        shifts = [abs(x0 - base.camera_offsets[0][0]), abs(x1 - base.camera_offsets[1][0])]
        assert min(shifts) == 0.0 and max(shifts) <= 300.0 + 0.1
        elevation = [math.degrees(math.atan2(z, -y)) for z, y in ((z0, y0), (z1, y1))]
        assert abs(elevation[0] - elevation[1]) <= 25.0


def test_a_drawn_rig_file_builds_the_rig_it_describes(tmp_path: Path) -> None:
    base = profile_config("paper")
    sim = draw_variant(np.random.default_rng(7), base)
    path = tmp_path / "rig.toml"
    path.write_text(variant_toml(sim, "a test draw"))
    profile, seed, overrides = load_rig_file(path).world_overrides()
    assert profile is None and seed is None
    config = with_overrides(base, overrides)
    assert config.dynamics.tau_s == sim["dynamics"]["tau_s"]
    assert config.dynamics.max_accel == sim["dynamics"]["max_accel"]
    assert config.camera_latency_s == sim["camera_latency_s"]
    assert config.render.read_noise == sim["render"]["read_noise"]
    assert [list(c) for c in config.camera_offsets] == sim["camera_offsets"]
