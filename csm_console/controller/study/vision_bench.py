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

The targets (issue 34) are checked per cell, and the page and its figure written, by
:mod:`csm_console.controller.study.vision_report`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from csm_console.controller.arrays import FloatArray
from csm_console.controller.sim.camera_model import PinholeCamera, default_camera_pair
from csm_console.controller.sim.corruptions import (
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
from csm_console.controller.vision.adaptive import make_detector
from csm_console.controller.vision.baseline import GlobalThresholdDetector
from csm_console.controller.vision.detector import MarkerDetector
from csm_console.controller.vision.markers import DetectorConfig, FrameDetections

__all__ = [
    "DETECTORS",
    "FIELDS",
    "MARKERS",
    "VisionBenchSpec",
    "cells",
    "run_vision_bench",
]

WORKSPACE_LO = np.array([-125.0, -125.0, -450.0])
WORKSPACE_HI = np.array([125.0, 125.0, -225.0])
DETECTORS = ("adaptive", "detector", "window_only", "baseline")
"""``adaptive``: :class:`AdaptiveDetector` (local levels, a relaxed blob search and a
gate on the distance from the hint; ``DetectorConfig(adaptive=True,
full_frame_recovery=False)``: the recovery of a marker lost in its window is the
tracker's); ``detector``: :class:`MarkerDetector` with its
defaults; ``window_only``: the same with ``full_frame_recovery=False`` (a hinted marker
not in its window is LOST); ``baseline``: :class:`GlobalThresholdDetector` (global
threshold + centroid)."""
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
        "adaptive": make_detector(DetectorConfig(adaptive=True, full_frame_recovery=False)).detect,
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
