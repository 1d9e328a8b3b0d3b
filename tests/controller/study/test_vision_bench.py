"""The vision benchmark (csm_console.controller.study.vision_bench, ``csm-console
vision-bench``) and its corruptions (csm_console.controller.sim.corruptions): a tiny run's
report has every cell and field, measured values (the baseline worse than the detector
somewhere), reproducible draws; albumentations is imported only by the benchmark."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("albumentations")

from csm_console.controller.sim.corruptions import (
    CORRUPTIONS,
    DISTRACTORS,
    SEVERITIES,
    FrameCorruptor,
    corruption_names,
)
from csm_console.controller.study.vision_bench import (
    DETECTORS,
    FIELDS,
    VisionBenchSpec,
    cells,
    run_vision_bench,
)
from csm_console.controller.study.vision_report import format_markdown, summary, target_checks
from csm_console.tools.cli import main

TINY = VisionBenchSpec(
    frames=16, seed=3, corruptions=("motion_blur", "coarse_dropout", "second_ring")
)


@pytest.fixture(scope="module")
def report() -> dict[str, Any]:
    return run_vision_bench(TINY)


def test_every_cell_and_field(report: dict[str, Any]) -> None:
    rows = report["rows"]
    keys = {(r["detector"], r["corruption"], r["severity"], r["marker"]) for r in rows}
    expected = {(d, n, s, m) for d in DETECTORS for n, s in cells(TINY) for m in ("disc", "ring")}
    assert keys == expected and len(rows) == len(expected) == len(DETECTORS) * 2 * (1 + 3 * 3)
    for r in rows:
        assert set(FIELDS) <= set(r)
        assert r["present"] + r["absent"] == TINY.frames
        assert r["absent"] == TINY.frames // 8  # one frame in 8 lacks each marker
        assert 0.0 <= r["found_rate"] <= 1.0 and 0.0 <= r["false_rate"] <= 1.0
        assert r["found_rate"] == r["found"] / r["present"]
        assert r["false_rate"] == r["false"] / TINY.frames
        if r["found"]:
            # the mean error's norm never exceeds the RMS error
            assert 0.0 <= r["bias_px"] <= r["rms_px"] + 1e-12
        else:
            assert r["bias_px"] is None and r["rms_px"] is None
    # the clean frames: the detector finds both markers, sub-pixel, and nothing false
    for m in ("disc", "ring"):
        (clean,) = [
            r
            for r in rows
            if r["corruption"] == "none" and r["detector"] == "detector" and r["marker"] == m
        ]
        assert clean["found_rate"] == 1.0 and clean["false_rate"] == 0.0
        assert clean["rms_px"] < 0.1
        assert all(target_checks(clean).values())


def test_the_baseline_is_worse_somewhere(report: dict[str, Any]) -> None:
    """Measured, not assumed: in at least one cell the baseline finds less, reports more
    falsely or is less precise than the detector."""
    by = {(r["detector"], r["corruption"], r["severity"], r["marker"]): r for r in report["rows"]}
    worse = []
    for (d, n, s, m), r in by.items():
        if d != "detector":
            continue
        b = by[("baseline", n, s, m)]
        if (
            b["found_rate"] < r["found_rate"]
            or b["false_rate"] > r["false_rate"]
            or (b["rms_px"] is not None and r["rms_px"] is not None and b["rms_px"] > r["rms_px"])
        ):
            worse.append((n, s, m))
    assert worse, "the baseline is nowhere worse than the detector"
    # without the full-frame recovery a marker that is not there is not read off the
    # second ring elsewhere in the frame: fewer false reports, never more
    rings = [(s, m) for s in SEVERITIES for m in ("disc", "ring")]
    false = {
        d: [by[(d, "second_ring", s, m)]["false_rate"] for s, m in rings]
        for d in ("detector", "window_only")
    }
    assert all(w <= d for w, d in zip(false["window_only"], false["detector"], strict=True))
    assert sum(false["window_only"]) < sum(false["detector"])
    # the motion blur's severities order the found rate (the longer kernel loses more)
    blur = [by[("detector", "motion_blur", s, "disc")]["found_rate"] for s in SEVERITIES]
    assert blur[0] >= blur[2]


def test_summary_and_markdown(report: dict[str, Any]) -> None:
    s = summary(report)
    assert set(s) == set(DETECTORS)
    for d in DETECTORS:
        assert s[d]["cells"] == len(cells(TINY)) * 2
        assert 0 <= s[d]["all"] <= min(s[d]["found"], s[d]["rms"], s[d]["false"])
        assert len(s[d]["failing"]) == s[d]["cells"] - s[d]["all"]
    text = format_markdown(report, "csm-console vision-bench --test", "figures/x.png")
    assert "csm-console vision-bench --test" in text
    assert "`A.MotionBlur`" in text and "blur_limit=(5, 5)" in text
    assert "CoarseDropout" in text and "second ring" in text
    assert "A.Defocus" not in text  # only the cells run
    # its row of the severities, then one per severity and marker in the results
    assert text.count("\n| motion_blur | ") == 1 + 3 * 2
    assert "![examples](figures/x.png)" in text


def test_same_seed_same_rows() -> None:
    spec = VisionBenchSpec(frames=8, seed=5, corruptions=("jpeg", "bright_blobs"))
    a, b = run_vision_bench(spec), run_vision_bench(spec, workers=2)
    assert a["rows"] == b["rows"]
    for key in a["tiles"]:
        np.testing.assert_array_equal(a["tiles"][key]["image"], b["tiles"][key]["image"])


def test_quick_has_every_cell() -> None:
    assert len(cells(VisionBenchSpec(frames=48))) == 1 + 3 * len(corruption_names())
    assert len(corruption_names()) == len(CORRUPTIONS) + len(DISTRACTORS) == 14
    with pytest.raises(ValueError):
        VisionBenchSpec(corruptions=("fog",))
    with pytest.raises(ValueError):
        VisionBenchSpec(frames=4)


@pytest.mark.parametrize("name", corruption_names())
def test_each_corruption_reproducible_and_effective(name: str) -> None:
    rng = np.random.default_rng(0)
    image = np.clip(40 + 2 * rng.standard_normal((480, 640)), 0, 255).astype(np.uint8)
    image[230:250, 310:330] = 250
    markers = [(np.array([320.0, 240.0]), 10.0)]
    for sev in SEVERITIES:
        a, b = FrameCorruptor(name, sev, seed=1), FrameCorruptor(name, sev, seed=1)
        out_a, out_b = a(image, markers), b(image, markers)
        assert out_a.dtype == np.uint8 and out_a.shape == image.shape
        np.testing.assert_array_equal(out_a, out_b)
        if name != "second_ring":  # rendered by the benchmark, not drawn here
            assert not np.array_equal(out_a, image), (name, sev)
    with pytest.raises(ValueError):
        FrameCorruptor(name, 4, seed=0)


def test_cli_writes_the_report(tmp_path: Path) -> None:
    out = tmp_path / "rows.json"
    md, fig = tmp_path / "vision.md", tmp_path / "fig" / "tiles.png"
    argv = ["vision-bench", "--frames", "8", "--corruptions", "gamma", "--workers", "1"]
    argv += ["--json", str(out), "--md", str(md), "--figure", str(fig)]
    assert main(argv) == 0
    rows = json.loads(out.read_text())
    assert len(rows) == len(DETECTORS) * 2 * 4
    assert all(set(FIELDS) <= set(r) for r in rows)
    assert all(r["severity"] in (0, 1, 2, 3) for r in rows)
    assert fig.stat().st_size > 10_000
    text = md.read_text()
    assert "](fig/tiles.png)" in text and "--corruptions gamma" in text
    assert all(math.isfinite(r["found_rate"]) for r in rows)


def test_albumentations_is_imported_only_by_the_benchmark() -> None:
    code = (
        "import sys\n"
        "import csm_console.tools.cli, csm_console.app.main\n"
        "import csm_console.controller.sim.corruptions, csm_console.controller.study.vision_bench\n"
        "assert 'albumentations' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_full_frame_recovery_off_keeps_a_lost_marker_lost() -> None:
    """DetectorConfig(full_frame_recovery=False): a hinted marker not in its window is
    LOST, where the default reads it off the full frame (here: the marker itself, far
    from a stale hint)."""
    from csm_console.controller.sim.camera_model import default_camera_pair
    from csm_console.controller.sim.render import (
        DISC,
        RING,
        CameraRenderer,
        MarkerPose,
        RenderConfig,
        marker_normal_towards,
    )
    from csm_console.controller.vision.detector import (
        DetectorConfig,
        MarkerDetector,
        MarkerStatus,
    )

    cam = default_camera_pair()[0]
    ren = CameraRenderer(cam, RenderConfig(), rng=0)
    at = np.array([0.0, 0.0, -330.0])
    markers = [
        MarkerPose(shape, at + dx, marker_normal_towards(at, [cam.position]))
        for shape, dx in ((DISC, [-60.0, 0.0, 0.0]), (RING, [60.0, 0.0, 0.0]))
    ]
    image = ren.render(markers)
    truth = [ren.true_centroid(m) for m in markers]
    stale = [t + [0.0, 150.0] for t in truth]
    default = MarkerDetector().detect(image, *stale)
    assert default.disc.status is MarkerStatus.FOUND_FULL_FRAME
    assert default.ring.status is MarkerStatus.FOUND_FULL_FRAME
    off = MarkerDetector(DetectorConfig(full_frame_recovery=False))
    lost = off.detect(image, *stale)
    assert not lost.disc.found and not lost.ring.found
    near = off.detect(image, *truth)  # in the window: found as before
    assert near.disc.status is MarkerStatus.FOUND_WINDOW
    np.testing.assert_array_equal(near.disc.uv, MarkerDetector().detect(image, *truth).disc.uv)
    assert off.detect(image).disc.status is MarkerStatus.FOUND_FULL_FRAME  # no hint
    with pytest.raises(ValueError):
        DetectorConfig(full_frame_recovery="no")  # type: ignore[arg-type]
