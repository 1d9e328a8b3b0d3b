"""What the status says about noise: the markers' noise the loaded pre-plan identified
(``csm_console.controller.math.noise``), and the CSM controller's target filter that uses it (where
its measurement noise comes from, its process noise now). Pure functions, no runtime."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from csm_console.controller.control.controllers import CSMController
from csm_console.controller.control.preplan import PreplanSamples
from csm_console.controller.math.noise import MarkerNoise

__all__ = ["PROCESS_NOISE_UNITS", "filter_status", "noise_status"]

# the unit of the smooth motion's process noise, by motion model (the variance of the
# white acceleration, jerk or snap: csm_console.controller.math.target_filter.TargetFilterConfig)
PROCESS_NOISE_UNITS = {"cv": "px²/s⁴", "ca": "px²/s⁶", "cj": "px²/s⁸"}
NOT_IDENTIFIED = (
    "saved without noise identification (a pre-plan from before it, or one whose "
    "held frames gave no usable pose)"
)


def _marker(noise: MarkerNoise | None) -> dict[str, Any] | None:
    if noise is None:
        return None
    beta = noise.size_exponent
    return {
        "sigma_px": noise.sigma_px,
        "area_px": noise.area_px,
        "size_exponent": beta if math.isfinite(beta) else None,
        "poses": noise.poses,
    }


def noise_status(samples: PreplanSamples) -> dict[str, Any]:
    """The markers' noise the pre-plan identified, per camera (docs/api.md):
    ``{"identified", "note", "frames", "cameras": [{"camera", "id", "disc", "ring"}]}``
    with each marker ``{"sigma_px", "area_px", "size_exponent", "poses"}``, the ring
    None where it was not in view and still during the holds."""
    noise = samples.noise
    if noise is None:
        return {"identified": False, "note": NOT_IDENTIFIED, "frames": None, "cameras": []}
    return {
        "identified": True,
        "note": "",
        "frames": noise.frames,
        "cameras": [
            {"camera": c, "id": cid, "disc": _marker(disc), "ring": _marker(ring)}
            for c, (cid, disc, ring) in enumerate(
                zip(samples.camera_ids, noise.disc, noise.ring, strict=True)
            )
        ],
    }


def _why_configured(controller: CSMController, samples: PreplanSamples | None) -> str:
    """Why a filter runs on the configured measurement noise, for the operator."""
    if not controller.config.identified_noise:
        if controller.config.name == "paper":
            return "the paper's method takes the configured noise"
        return "this configuration takes the configured noise"
    noise = samples.noise if samples is not None else None
    if noise is None:
        return "the pre-plan has no identified noise"
    missing = [str(c) for c, ring in enumerate(noise.ring) if ring is None]
    if missing:
        cams = ", ".join(missing)
        return f"the pre-plan saw the ring still in no held frame of camera {cams}"
    return "the identified ring noise does not fit these cameras"


def filter_status(
    controller: object, tracking: bool, samples: PreplanSamples | None = None
) -> dict[str, Any] | None:
    """The target filter of a CSM controller (None for any other): where its measurement
    noise comes from ("identified": the pre-plan's ring noise; "configured": the
    configuration's, and why), that noise per coordinate [u¹ v¹ u² v² …] (1σ, px), and
    its process noise now (moved by the consistency test where ``adapt`` is on) beside
    the configured one it starts from."""
    if not isinstance(controller, CSMController):
        return None
    f = controller.tracker.filter
    cfg = f.config
    identified = controller.noise_source == "identified"
    return {
        "noise_source": controller.noise_source,
        "noise_note": "" if identified else _why_configured(controller, samples),
        "measurement_noise_px": [float(x) for x in np.asarray(f.measurement_noise_px)],
        "process_noise": float(f.process_noise),
        "process_noise_configured": float(cfg.process_noise),
        "process_noise_unit": PROCESS_NOISE_UNITS[cfg.model],
        "model": cfg.model,
        "adapt": cfg.adapt,
        "tracking": tracking,
    }
