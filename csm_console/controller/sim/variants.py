"""Simulated rigs drawn at random within the robustness ranges: rigs nobody tuned on.

The ranges are the ones every controller setting must hold on (docs/robustness.md):

========================  =====================================================
servo lag τ               20–80 ms
drive speed               1.5–3 rad/s
drive acceleration        15–40 rad/s²
camera latency            0–30 ms
robot errors              ×0.5–×2.5 of the defaults (link lengths, arm angles,
                          encoder offsets together)
read noise                1–5 grey levels
lens k1                   −0.2…0
focal length              1200–1800 px
camera placement          one camera up to 300 mm off its axis position; the
                          two heights ±h (h up to 300 mm) about the default
                          300 mm: up to ~23° of elevation difference
========================  =====================================================

Each value is drawn uniformly and independently. :func:`draw_variant` gives one rig's
``[sim]`` section as nested overrides (the keys of a rig file, docs/rig-files.md);
:func:`draw_variants` the N rigs of a seed (what ``csm-console draw-rigs`` writes and a
sweep spec's ``[rig] drawn`` runs); :func:`variant_toml` writes one as a rig file.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from csm_console.controller.sim.rig import RigConfig

__all__ = ["ROBUSTNESS_RANGES", "VariantRanges", "draw_variant", "draw_variants", "variant_toml"]


@dataclass(frozen=True)
class VariantRanges:
    """(low, high) of each drawn value; units in the names."""

    tau_s: tuple[float, float] = (0.020, 0.080)
    max_speed_rad_s: tuple[float, float] = (1.5, 3.0)
    max_accel_rad_s2: tuple[float, float] = (15.0, 40.0)
    camera_latency_s: tuple[float, float] = (0.0, 0.030)
    error_scale: tuple[float, float] = (0.5, 2.5)
    read_noise: tuple[float, float] = (1.0, 5.0)
    k1: tuple[float, float] = (-0.2, 0.0)
    focal_px: tuple[float, float] = (1200.0, 1800.0)
    off_axis_mm: float = 300.0
    height_offset_mm: float = 300.0


ROBUSTNESS_RANGES = VariantRanges()


def draw_variant(
    rng: np.random.Generator, base: RigConfig, ranges: VariantRanges = ROBUSTNESS_RANGES
) -> dict[str, Any]:
    """One rig's ``[sim]`` overrides, drawn from ``rng`` within ``ranges`` about
    ``base`` (its robot errors and two cameras' positions are what the draw scales and
    moves).

    Returns:
        nested dict: ``camera_latency_s`` (s), ``k1``, ``focal_px`` (px),
        ``camera_offsets`` (2 × [x, y, z], mm), ``dynamics`` {tau_s (s), max_speed
        (rad/s), max_accel (rad/s²)}, ``errors`` {length_mm, arm_angle_deg,
        encoder_offset_deg}, ``render`` {read_noise (grey levels)}.
    Raises:
        ValueError: ``base`` does not have two cameras.
    """
    if len(base.camera_offsets) != 2:
        raise ValueError(f"a drawn rig moves two cameras; the base has {len(base.camera_offsets)}")

    def u(lo_hi: tuple[float, float]) -> float:
        return float(rng.uniform(*lo_hi))

    tau, speed, accel = u(ranges.tau_s), u(ranges.max_speed_rad_s), u(ranges.max_accel_rad_s2)
    latency, scale, noise = u(ranges.camera_latency_s), u(ranges.error_scale), u(ranges.read_noise)
    k1, focal = u(ranges.k1), u(ranges.focal_px)
    moved = int(rng.integers(2))  # the camera that leaves its axis position
    shift = float(rng.uniform(-ranges.off_axis_mm, ranges.off_axis_mm))
    h = float(rng.uniform(-ranges.height_offset_mm, ranges.height_offset_mm))
    cams = [list(map(float, c)) for c in base.camera_offsets]
    cams[moved][0] += shift
    cams[0][2] += h
    cams[1][2] -= h
    err = base.errors
    return {
        "camera_latency_s": round(latency, 4),
        "k1": round(k1, 4),
        "focal_px": round(focal, 1),
        "camera_offsets": [[round(v, 1) for v in c] for c in cams],
        "dynamics": {
            "tau_s": round(tau, 4),
            "max_speed": round(speed, 3),
            "max_accel": round(accel, 2),
        },
        "errors": {
            "length_mm": round(scale * err.length_mm, 3),
            "arm_angle_deg": round(scale * err.arm_angle_deg, 3),
            "encoder_offset_deg": round(scale * err.encoder_offset_deg, 3),
        },
        "render": {"read_noise": round(noise, 2)},
    }


def draw_variants(
    seed: int, count: int, base: RigConfig, ranges: VariantRanges = ROBUSTNESS_RANGES
) -> list[dict[str, Any]]:
    """The ``count`` rigs numpy seed ``seed`` draws about ``base``, in order (rig i of a
    seed is the same whatever the count): :func:`draw_variant`'s dicts."""
    rng = np.random.default_rng(seed)
    return [draw_variant(rng, base, ranges) for _ in range(count)]


def variant_toml(sim: dict[str, Any], comment: str) -> str:
    """A rig file holding ``sim`` (:func:`draw_variant`'s dict) as its ``[sim]``
    section, headed by ``comment`` (one line)."""

    def value(v: Any) -> str:
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(float(v))

    lines = [f"# {comment}", "[sim]"]
    tables = {k: v for k, v in sim.items() if isinstance(v, dict)}
    lines += [f"{k} = {value(v)}" for k, v in sim.items() if k not in tables]
    for name, table in tables.items():
        lines += ["", f"[sim.{name}]"] + [f"{k} = {value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"
