"""The vision benchmark (``csm-console vision-bench``, docs/vision.md): the marker detector
and a baseline on rendered frames, clean and corrupted as real cameras corrupt them.

Frames: the project's renderer (:mod:`csm_console.controller.sim.render`) with the
default camera pair (each frame one camera, in turn), the ring anywhere in the workspace
and the disc 60–120 mm from it in the ring's plane (both at least 30 px inside the
frame), both tilted up to ``tilt_max_deg`` off facing the cameras, the renderer's read
noise (σ = 2). Every 8th frame (from the 3rd) lacks the disc, every 8th (from the 7th)
the ring: there the detector still gets the hint, and anything it reports is false.
The same frames (the same seed) serve every cell; the corruption
(:mod:`csm_console.controller.sim.corruptions`) is drawn per cell.

Each detector gets each marker's true image point plus a prediction error (a normal
draw of ``hint_sigma_px`` per axis) as its hint, as the tracking loop gives it.

Per detector, corruption, severity and marker (a cell):

- ``found_rate``: of the frames with the marker, the share where it is reported within
  ``match_px`` of its true image point;
- ``false_rate``: of all frames, the share where it is reported farther than
  ``match_px`` from the truth, or reported at all where it is absent (a marker reported
  where it is not);
- ``bias_px``: the norm of the mean error vector of the found reports, px;
- ``rms_px``: the root mean square of their error norms, px.

The targets (issue 34) are checked per cell by :func:`target_checks`.
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from csm_console.controller.arrays import FloatArray
from csm_console.controller.sim.camera_model import PinholeCamera, default_camera_pair
from csm_console.controller.sim.corruptions import (
    CORRUPTIONS,
    DISTRACTORS,
    SEVERITIES,
    FrameCorruptor,
    corruption_names,
)
from csm_console.controller.sim.render import (
    DISC,
    RING,
    CameraRenderer,
    MarkerPose,
    RenderConfig,
    marker_normal_towards,
)
from csm_console.controller.vision.baseline import GlobalThresholdDetector
from csm_console.controller.vision.detector import MarkerDetector
from csm_console.controller.vision.markers import DetectorConfig, FrameDetections

__all__ = [
    "DETECTORS",
    "FIELDS",
    "VisionBenchSpec",
    "cells",
    "format_markdown",
    "run_vision_bench",
    "target_checks",
    "write_tiles",
]

WORKSPACE_LO = np.array([-125.0, -125.0, -450.0])
WORKSPACE_HI = np.array([125.0, 125.0, -225.0])
DETECTORS = ("detector", "window_only", "baseline")
"""``detector``: :class:`MarkerDetector` with its defaults; ``window_only``: the same
with ``full_frame_recovery=False`` (a hinted marker not in its window is LOST);
``baseline``: :class:`GlobalThresholdDetector` (global threshold + centroid)."""
MARKERS = ("disc", "ring")
FIELDS = (
    "detector",
    "corruption",
    "severity",
    "marker",
    "found_rate",
    "false_rate",
    "bias_px",
    "rms_px",
)
"""The fields of a row (``--json``); rows also carry ``present``, ``absent``, ``found``
and ``false`` (counts)."""

_TILE = (160, 120)  # the example tiles' crop (w, h), px
_MARGIN_PX = 30.0  # the markers' least distance from the frame's edge, px


@dataclass(frozen=True)
class VisionBenchSpec:
    """What the benchmark runs.

    Attributes:
        frames: frames per cell (corruption × severity), each with both markers but for
            every 8th without the disc and every 8th without the ring.
        seed: draws the frames, the hints and every corruption.
        match_px: a report within this of the truth is the marker; farther, false.
        hint_sigma_px: the hints' error, px per axis (normal).
        tilt_max_deg: the markers' largest tilt off facing the cameras, degrees.
        corruptions: the corruptions and distractors to run (default all); the clean
            frames (``none``, severity 0) always run.
    """

    frames: int = 1000
    seed: int = 0
    match_px: float = 2.0
    hint_sigma_px: float = 1.5
    tilt_max_deg: float = 40.0
    corruptions: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.frames < 8:
            raise ValueError(
                f"frames must be ≥ 8 (every marker present and absent); got {self.frames}"
            )
        unknown = set(self.corruptions) - set(corruption_names())
        if unknown:
            raise ValueError(f"unknown corruptions: {sorted(unknown)}")


def cells(spec: VisionBenchSpec) -> list[tuple[str, int]]:
    """The (corruption, severity) cells, in the report's order: the clean frames first."""
    names = spec.corruptions or tuple(corruption_names())
    return [("none", 0)] + [(n, s) for n in corruption_names() if n in names for s in SEVERITIES]


@dataclass(frozen=True)
class _Scene:
    camera: int
    ring_at: FloatArray
    ring_normal: FloatArray
    disc_at: FloatArray
    disc_normal: FloatArray
    has_disc: bool
    has_ring: bool
    hint_error: FloatArray  # (2, 2): disc, ring, px


def _tilted(normal: FloatArray, rng: np.random.Generator, max_deg: float) -> FloatArray:
    """``normal`` turned by up to ``max_deg`` (uniform in angle) about a random axis
    perpendicular to it."""
    axis = np.cross(normal, rng.normal(size=3))
    axis /= np.linalg.norm(axis)
    angle = math.radians(float(rng.uniform(0.0, max_deg)))
    out: FloatArray = math.cos(angle) * normal + math.sin(angle) * np.cross(axis, normal)
    return out


def _scenes(spec: VisionBenchSpec, cameras: Sequence[PinholeCamera]) -> list[_Scene]:
    rng = np.random.default_rng([spec.seed, 1])
    positions = np.array([c.position for c in cameras])
    out: list[_Scene] = []
    for i in range(spec.frames):
        cam = cameras[i % len(cameras)]
        while True:  # both markers wholly in the frame, with room for the search
            q = rng.uniform(WORKSPACE_LO, WORKSPACE_HI)
            facing = marker_normal_towards(q, positions)
            e1 = np.cross(facing, [0.0, 0.0, 1.0])
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(facing, e1)
            angle, dist = rng.uniform(0.0, 2.0 * math.pi), rng.uniform(60.0, 120.0)
            p = q + dist * (math.cos(angle) * e1 + math.sin(angle) * e2)
            uv = cam.project(np.stack([p, q]))
            if np.all(uv >= _MARGIN_PX) and np.all(
                uv <= [cam.width - _MARGIN_PX, cam.height - _MARGIN_PX]
            ):
                break
        out.append(
            _Scene(
                camera=i % len(cameras),
                ring_at=q,
                ring_normal=_tilted(facing, rng, spec.tilt_max_deg),
                disc_at=p,
                disc_normal=_tilted(marker_normal_towards(p, positions), rng, spec.tilt_max_deg),
                has_disc=i % 8 != 2,
                has_ring=i % 8 != 6,
                hint_error=rng.normal(0.0, spec.hint_sigma_px, size=(2, 2)),
            )
        )
    return out


def _radius_px(camera: PinholeCamera, at: FloatArray, radius_mm: float) -> float:
    depth = float((at - np.asarray(camera.position)) @ camera.rotation[2])
    return camera.focal_px * radius_mm / depth


def _second_rings(
    corruptor: FrameCorruptor,
    renderer: CameraRenderer,
    truths: Sequence[FloatArray],
    rng: np.random.Generator,
    positions: FloatArray,
) -> list[MarkerPose]:
    cam = renderer.camera
    keep = corruptor.ring_keep_out_px()
    out: list[MarkerPose] = []
    for _ in range(int(corruptor.params["count"])):
        for _ in range(200):
            at = rng.uniform(WORKSPACE_LO - [150.0, 0.0, 0.0], WORKSPACE_HI + [150.0, 0.0, 0.0])
            uv = cam.project(at)
            if not (30.0 <= uv[0] <= cam.width - 30.0 and 30.0 <= uv[1] <= cam.height - 30.0):
                continue
            if all(np.linalg.norm(uv - t) >= keep for t in truths):
                out.append(MarkerPose(RING, at, marker_normal_towards(at, positions)))
                break
    return out


@dataclass
class _Tally:
    present: int = 0
    absent: int = 0
    found: int = 0
    false: int = 0
    sum_e: tuple[float, float] = (0.0, 0.0)
    sum_e2: float = 0.0

    def add(self, truth: FloatArray | None, uv: FloatArray | None, match_px: float) -> bool | None:
        """One frame's report; True if found, False if false, None if lost."""
        if truth is None:
            self.absent += 1
            if uv is not None:
                self.false += 1
                return False
            return None
        self.present += 1
        if uv is None:
            return None
        e = uv - truth
        if float(np.hypot(*e)) > match_px:
            self.false += 1
            return False
        self.found += 1
        self.sum_e = (self.sum_e[0] + float(e[0]), self.sum_e[1] + float(e[1]))
        self.sum_e2 += float(e @ e)
        return True

    def row(self) -> dict[str, Any]:
        frames = self.present + self.absent
        return {
            "found_rate": self.found / self.present if self.present else None,
            "false_rate": self.false / frames if frames else None,
            "bias_px": math.hypot(*self.sum_e) / self.found if self.found else None,
            "rms_px": math.sqrt(self.sum_e2 / self.found) if self.found else None,
            "present": self.present,
            "absent": self.absent,
            "found": self.found,
            "false": self.false,
        }


def _run_cell(args: tuple[VisionBenchSpec, str, int]) -> dict[str, Any]:
    """One (corruption, severity) cell: its rows and its example tile."""
    spec, name, severity = args
    cameras = default_camera_pair()
    positions = np.array([c.position for c in cameras])
    renderers = [
        CameraRenderer(c, RenderConfig(), rng=np.random.default_rng([spec.seed, 2, i]))
        for i, c in enumerate(cameras)
    ]
    index = cells(VisionBenchSpec(frames=spec.frames)).index((name, severity))
    corruptor = (
        None if name == "none" else FrameCorruptor(name, severity, seed=spec.seed * 1000 + index)
    )
    ring_rng = np.random.default_rng([spec.seed, 3, index])
    detectors: dict[str, Callable[..., FrameDetections]] = {
        "detector": MarkerDetector().detect,
        "window_only": MarkerDetector(DetectorConfig(full_frame_recovery=False)).detect,
        "baseline": GlobalThresholdDetector().detect,
    }
    tallies = {(d, m): _Tally() for d in DETECTORS for m in MARKERS}
    tile: dict[str, Any] | None = None
    for scene in _scenes(spec, cameras):
        ren = renderers[scene.camera]
        disc = MarkerPose(DISC, scene.disc_at, scene.disc_normal)
        ring = MarkerPose(RING, scene.ring_at, scene.ring_normal)
        truth = {"disc": ren.true_centroid(disc), "ring": ren.true_centroid(ring)}
        drawn = [m for m, has in ((disc, scene.has_disc), (ring, scene.has_ring)) if has]
        if corruptor is not None and corruptor.name == "second_ring":
            drawn += _second_rings(corruptor, ren, list(truth.values()), ring_rng, positions)
        image = clean = ren.render(drawn)
        if corruptor is not None:
            radii = [
                (truth["disc"], _radius_px(ren.camera, scene.disc_at, DISC.outer_radius_mm)),
                (truth["ring"], _radius_px(ren.camera, scene.ring_at, RING.outer_radius_mm)),
            ]
            present = [
                r for r, has in zip(radii, (scene.has_disc, scene.has_ring), strict=True) if has
            ]
            image = corruptor(image, present if corruptor.spec.kind == "patch" else radii)
        hints = truth["disc"] + scene.hint_error[0], truth["ring"] + scene.hint_error[1]
        reports: dict[str, dict[str, FloatArray | None]] = {}
        for d, detect in detectors.items():
            found = detect(image, *hints)
            reports[d] = {"disc": found.disc.uv, "ring": found.ring.uv}
            for m, has in (("disc", scene.has_disc), ("ring", scene.has_ring)):
                tallies[(d, m)].add(truth[m] if has else None, reports[d][m], spec.match_px)
        if (tile is None or not tile["shows"]) and scene.has_disc and scene.has_ring:
            wide = corruptor is not None and corruptor.spec.kind == "distractor"
            tile = _tile(image, clean, truth, reports, wide=wide)
            tile["shows"] |= corruptor is None
    rows = [
        {
            "detector": d,
            "corruption": name,
            "severity": severity,
            "marker": m,
            **tallies[(d, m)].row(),
        }
        for d in DETECTORS
        for m in MARKERS
    ]
    return {"rows": rows, "tile": tile}


def _tile(
    image: np.ndarray[Any, Any],
    clean: np.ndarray[Any, Any],
    truth: dict[str, FloatArray],
    reports: dict[str, dict[str, FloatArray | None]],
    *,
    wide: bool = False,
) -> dict[str, Any]:
    """The crop of ``image`` around both markers (1.5 times wider and higher if
    ``wide``: the distractors keep their distance), the points to draw on it, and
    whether the corruption shows in it (a distractor may fall outside the crop: the
    first frame where it shows is taken)."""
    w, h = (3 * _TILE[0] // 2, 3 * _TILE[1] // 2) if wide else _TILE
    H, W = image.shape
    mid = 0.5 * (truth["disc"] + truth["ring"])
    u0 = int(min(max(round(mid[0]) - w // 2, 0), W - w))
    v0 = int(min(max(round(mid[1]) - h // 2, 0), H - h))
    shift = np.array([u0, v0], dtype=np.float64)
    crop = (slice(v0, v0 + h), slice(u0, u0 + w))
    diff = np.abs(image[crop].astype(np.int16) - clean[crop].astype(np.int16))
    return {
        "shows": bool(diff.max() > 40 or diff.mean() > 1.0),
        "image": image[crop].copy(),
        "truth": {m: (truth[m] - shift).tolist() for m in MARKERS},
        "reports": {
            d: {m: None if uv is None else (uv - shift).tolist() for m, uv in r.items()}
            for d, r in reports.items()
        },
    }


def run_vision_bench(
    spec: VisionBenchSpec, workers: int = 1, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """Run every cell (in ``workers`` processes): ``{"spec", "rows", "tiles", "seconds"}``;
    ``tiles`` maps ``"corruption/severity"`` to its example tile."""
    start = time.perf_counter()
    todo = [(spec, n, s) for n, s in cells(spec)]
    results: list[dict[str, Any]] = []
    if workers <= 1:
        for job in todo:
            results.append(_run_cell(job))
            if progress is not None:
                progress(f"{job[1]} {job[2]}")
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for job, result in zip(todo, pool.map(_run_cell, todo), strict=True):
                results.append(result)
                if progress is not None:
                    progress(f"{job[1]} {job[2]}")
    return {
        "spec": asdict(spec),
        "rows": [row for r in results for row in r["rows"]],
        "tiles": {f"{j[1]}/{j[2]}": r["tile"] for j, r in zip(todo, results, strict=True)},
        "seconds": time.perf_counter() - start,
    }


# -- the targets -------------------------------------------------------------------------

FOUND_TARGET = {0: 0.995, 1: 0.995, 2: 0.995, 3: 0.95}
RMS_TARGET_PX = 0.1  # severities 0–2
FALSE_TARGET = 0.001


def target_checks(row: dict[str, Any]) -> dict[str, bool]:
    """Whether a row meets each target (issue 34): ``found`` (≥ 99.5 % at severities
    0–2, ≥ 95 % at 3), ``rms`` (≤ 0.1 px at severities 0–2; at 3 there is none) and
    ``false`` (≤ 0.1 % everywhere)."""
    sev = int(row["severity"])
    found = row["found_rate"] is not None and row["found_rate"] >= FOUND_TARGET[sev]
    rms = sev == 3 or (row["rms_px"] is not None and row["rms_px"] <= RMS_TARGET_PX)
    false = row["false_rate"] is not None and row["false_rate"] <= FALSE_TARGET
    return {"found": found, "rms": rms, "false": false}


def _worst(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The cell furthest below its found target (ties: the larger false rate, RMS)."""

    def badness(r: dict[str, Any]) -> tuple[float, float, float]:
        found = r["found_rate"] if r["found_rate"] is not None else 0.0
        return (
            FOUND_TARGET[int(r["severity"])] - found,
            r["false_rate"] or 0.0,
            r["rms_px"] if r["rms_px"] is not None else math.inf,
        )

    return max(rows, key=badness)


def summary(report: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per detector: the cells, how many meet each target and all three, and the worst."""
    out: dict[str, dict[str, Any]] = {}
    for d in DETECTORS:
        rows = [r for r in report["rows"] if r["detector"] == d]
        checks = [target_checks(r) for r in rows]
        out[d] = {
            "cells": len(rows),
            **{k: sum(c[k] for c in checks) for k in ("found", "rms", "false")},
            "all": sum(all(c.values()) for c in checks),
            "worst": _worst(rows),
            "failing": [r for r, c in zip(rows, checks, strict=True) if not all(c.values())],
        }
    return out


# -- the report ---------------------------------------------------------------------------


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100.0 * x:.1f}"


def _px(x: float | None) -> str:
    return "—" if x is None else f"{x:.3f}"


def _params(params: dict[str, Any]) -> str:
    def value(v: Any) -> str:
        if isinstance(v, tuple):
            return "(" + ", ".join(value(x) for x in v) + ")"
        if isinstance(v, dict):
            names = {1: "INTER_LINEAR", 3: "INTER_AREA"}
            return "{" + ", ".join(f"{k}: {names.get(x, x)}" for k, x in v.items()) + "}"
        return repr(v) if isinstance(v, str) else str(v)

    return ", ".join(f"{k}={value(v)}" for k, v in params.items())


# What the detector does where a corruption defeats it (its design, not a measurement:
# the numbers beside each are the run's).
_MECHANISMS = {
    "motion_blur": "the kernel spreads the disc's light: its peak falls under the fixed "
    "disc threshold (200) and the ring's band under 95 or across its hole, so the blob "
    "fails the size, shape or hole tests and the marker reads LOST (never elsewhere)",
    "defocus": "as motion blur, isotropic: the small disc's peak falls under 200 first",
    "gauss_noise": "noise pixels above the ring's threshold (95) join its band or fill its "
    "hole: the blob fails the hole test and the ring reads LOST",
    "iso_noise": "as Gaussian noise, with salt-like bright pixels",
    "brightness_contrast": "the thresholds are fixed grey levels: a darker exposure pulls "
    "the disc under 200 and the ring under 95 (LOST); a brighter one lifts the background "
    "towards or over 95: the ring merges with it (LOST)",
    "gamma": "the tone curve moves the levels between the thresholds, rarely across them",
    "jpeg": "block artefacts at the edges: a little RMS, no loss",
    "shadow": "a shadow scales the light: a shadowed disc falls under 200, a ring under "
    "95 (LOST); a shadow's edge across a marker pulls its intensity-weighted centroid "
    "to the lit side (bias)",
    "sun_flare": "the flare's halo lifts the background around a marker over the ring's "
    "threshold: the ring merges with it (LOST), or its centroid takes the gradient (RMS)",
    "downscale": "a quarter of the resolution spreads the small disc's light as defocus "
    "does: its peak falls under 200 (LOST); what is found keeps ~0.2 px of RMS",
    "coarse_dropout": "a hole across the ring's band opens its hole to the background: "
    "no ring (LOST); a hole on the disc moves its centroid to the uncovered part (bias, "
    "RMS); a large one splits it (false)",
    "bright_blobs": "a highlight is a disc to the size and brightness tests: with the "
    "disc absent, the full-frame recovery reports the highlight nearest the hint "
    "(false); window_only does not, unless it lies in the window",
    "second_ring": "with the ring absent, the full-frame recovery reports the other ring "
    "(false); window_only reports it lost",
    "printed_text": "a printed 'o', '0', '8' or 'e' is a ring to the shape tests when "
    "large enough: with the ring absent the full-frame recovery reports it (false)",
}


def _cell_name(r: dict[str, Any]) -> str:
    return f"{r['corruption']} s{r['severity']} {r['marker']}"


def format_markdown(report: dict[str, Any], command: str, figure: str | None = None) -> str:
    """docs/vision.md: the method, the severities, the targets' summary and the table."""
    spec = report["spec"]
    s = summary(report)
    lines = [
        "# Vision: the marker detector under real cameras' corruptions",
        "",
        f"Generated by `{command}` (seed {spec['seed']}, {spec['frames']} frames per cell; "
        "csm_console/controller/study/vision_bench.py, the corruptions in "
        "csm_console/controller/sim/corruptions.py). Regenerate it with that command; "
        "`--json PATH` writes the rows below.",
        "",
        "## Method",
        "",
        "- **Frames**: the project's renderer (csm_console/controller/sim/render.py) with "
        "the default camera pair, each frame one camera in turn: the ring anywhere in the "
        "workspace (±125 × ±125 × −450…−225 mm), the disc 60–120 mm from it in its plane, "
        f"both tilted up to {spec['tilt_max_deg']:.0f}° off facing the cameras, read noise "
        "σ = 2. One frame in 8 lacks the disc and one in 8 the ring: anything reported "
        "for an absent marker is false. The same frames serve every cell.",
        f"- **Hints**: each marker's true image point plus a normal error of "
        f"{spec['hint_sigma_px']} px per axis, as the tracking loop predicts it.",
        f"- **found**: reported within {spec['match_px']} px of the true image point, of "
        "the frames with the marker; **false**: reported farther than that, or reported "
        "while absent, of all frames; **bias**: the norm of the mean error vector of the "
        "found reports; **RMS**: the root mean square of their errors (px).",
        "- **detector**: `MarkerDetector()` with its defaults "
        "(csm_console/controller/vision/detector.py); **baseline**: a global threshold "
        "(the disc's 200, the ring's 95) and the centroid of the component nearest the "
        "hint within the window (csm_console/controller/vision/baseline.py); "
        "**window only**: the detector with `DetectorConfig(full_frame_recovery=False)`: "
        "a hinted marker not found in its window is lost, where the default searches the "
        "full frame and takes the match nearest the hint (the look-alike, if the marker "
        "is not there). The option is off by default: the reference trials "
        "(tests/controller/study/test_reference_trials.py) pin today's behaviour.",
        f"- With {spec['frames']} frames a cell, a found rate resolves "
        f"{100.0 / (spec['frames'] * 7 / 8):.2f} % and a false rate "
        f"{100.0 / spec['frames']:.2f} %: the 0.1 % false target is resolved only at "
        "≥ 1000 frames.",
        "",
        "## Severities (albumentations 2.0, the transforms' own arguments, p = 1)",
        "",
        "| corruption | transform | models | severity 1 | severity 2 | severity 3 |",
        "|---|---|---|---|---|---|",
    ]
    for c in (*CORRUPTIONS, *DISTRACTORS):
        if spec["corruptions"] and c.name not in spec["corruptions"]:
            continue
        tr = f"`A.{c.transform}`" if c.kind != "distractor" else c.transform
        lines.append(
            f"| {c.name} | {tr} | {c.summary} | "
            + " | ".join(f"`{_params(c.params[k])}`" for k in SEVERITIES)
            + " |"
        )
    lines += [
        "",
        "## Targets",
        "",
        "Severities 0–2: found ≥ 99.5 % and RMS ≤ 0.1 px; severity 3: found ≥ 95 %; "
        "every severity: false ≤ 0.1 %. Cells (corruption × severity × marker) that meet "
        "them:",
        "",
        "| detector | cells | found | RMS | false | all three | worst cell (found, false, RMS) |",
        "|---|---|---|---|---|---|---|",
    ]
    for d in DETECTORS:
        w = s[d]["worst"]
        lines.append(
            f"| {d} | {s[d]['cells']} | {s[d]['found']} | {s[d]['rms']} | {s[d]['false']} | "
            f"{s[d]['all']} | {_cell_name(w)} ({_pct(w['found_rate'])} %, "
            f"{_pct(w['false_rate'])} %, {_px(w['rms_px'])} px) |"
        )
    failing = s["detector"]["failing"]
    lines += [
        "",
        f"The detector misses a target in {len(failing)} of {s['detector']['cells']} cells"
        + (": " + ", ".join(_cell_name(r) for r in failing) + "." if failing else "."),
        "",
        "## Where the detector fails, and what it does there",
        "",
        "Per corruption, the detector's lowest found rate, highest false rate and highest "
        "RMS over its severities and markers (window_only's false rate beside), and the "
        "mechanism:",
        "",
    ]
    for name in dict.fromkeys(r["corruption"] for r in report["rows"]):
        if name == "none":
            continue
        mine = [
            r for r in report["rows"] if r["detector"] == "detector" and r["corruption"] == name
        ]
        window = [
            r for r in report["rows"] if r["detector"] == "window_only" and r["corruption"] == name
        ]
        if all(all(target_checks(r).values()) for r in mine):
            continue
        found = min((r["found_rate"] or 0.0) for r in mine)
        false = max((r["false_rate"] or 0.0) for r in mine)
        wfalse = max((r["false_rate"] or 0.0) for r in window)
        rms = max((r["rms_px"] for r in mine if r["rms_px"] is not None), default=None)
        lines.append(
            f"- **{name}** (found ≥ {_pct(found)} %, false ≤ {_pct(false)} % "
            f"(window_only {_pct(wfalse)} %), RMS ≤ {_px(rms)} px): "
            f"{_MECHANISMS.get(name, '')}."
        )
    lines += [
        "",
        "## Results",
        "",
        "found and false in %, bias and RMS in px; ✗ marks the detector's missed targets "
        "(f found, r RMS, x false).",
        "",
        "| corruption | sev | marker | found | false | bias | RMS | targets "
        "| window only found | false | baseline found | false | bias | RMS |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    by = {(r["detector"], r["corruption"], r["severity"], r["marker"]): r for r in report["rows"]}
    for r in report["rows"]:
        if r["detector"] != "detector":
            continue
        b = by[("baseline", r["corruption"], r["severity"], r["marker"])]
        w = by[("window_only", r["corruption"], r["severity"], r["marker"])]
        checks = target_checks(r)
        missed = "".join(
            k for k, key in (("f", "found"), ("r", "rms"), ("x", "false")) if not checks[key]
        )
        lines.append(
            f"| {r['corruption']} | {r['severity']} | {r['marker']} | {_pct(r['found_rate'])} | "
            f"{_pct(r['false_rate'])} | {_px(r['bias_px'])} | {_px(r['rms_px'])} | "
            f"{'✗ ' + missed if missed else '✓'} | {_pct(w['found_rate'])} | "
            f"{_pct(w['false_rate'])} | {_pct(b['found_rate'])} | "
            f"{_pct(b['false_rate'])} | {_px(b['bias_px'])} | {_px(b['rms_px'])} |"
        )
    if figure:
        lines += [
            "",
            "## Examples",
            "",
            "One frame per corruption and severity (the first with both markers where the "
            "corruption shows in the crop around them): the truth (green +), the "
            "detector's reports (red ○) and the baseline's (cyan ×).",
            "",
            f"![examples]({figure})",
        ]
    return "\n".join(lines) + "\n"


def write_tiles(report: dict[str, Any], path: Path) -> None:
    """The example tiles: one per corruption and severity, detections drawn (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ["none", *[n for n in corruption_names() if f"{n}/1" in report["tiles"]]]
    fig, axes = plt.subplots(
        len(names), 3, figsize=(9.6, 2.75 * len(names)), squeeze=False, layout="constrained"
    )
    for i, name in enumerate(names):
        for j, sev in enumerate(SEVERITIES):
            ax = axes[i][j]
            ax.set_axis_off()
            key = "none/0" if name == "none" else f"{name}/{sev}"
            if name == "none" and j > 0:
                continue
            tile = report["tiles"].get(key)
            if tile is None:
                continue
            ax.imshow(tile["image"], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
            for m in MARKERS:
                tu, tv = tile["truth"][m]
                ax.plot(tu, tv, "+", color="lime", ms=12, mew=1.2)
                for d, style in (
                    ("detector", dict(marker="o", mfc="none", color="red", ms=16, mew=1.5)),
                    ("baseline", dict(marker="x", color="cyan", ms=8, mew=1.5)),
                ):
                    uv = tile["reports"][d][m]
                    if uv is not None:
                        ax.plot(uv[0], uv[1], linestyle="none", **style)
            ax.set_title("clean (severity 0)" if name == "none" else f"{name}  s{sev}", fontsize=12)
    fig.suptitle(
        "truth: green +   detector: red ○   baseline: cyan ×   (no symbol: reported lost)",
        fontsize=12,
    )
    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=90, format="png")
    plt.close(fig)
    _palette_png(buffer.getvalue(), path)


def _palette_png(png: bytes, path: Path) -> None:
    """``png`` written to ``path`` with a 128-colour palette (grey tiles and four marks;
    maximum coverage keeps the marks' colours): a sixth of the bytes of RGBA."""
    from PIL import Image

    with Image.open(io.BytesIO(png)) as image:
        rgb = image.convert("RGB")
    palette = rgb.quantize(colors=128, method=Image.Quantize.MAXCOVERAGE)
    palette.save(path, optimize=True)
