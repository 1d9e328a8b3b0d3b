"""The vision benchmark's report (docs/vision.md): the targets checked per cell, each
detector's summary and worst cell, the Markdown page, and the figure of example tiles
(one per corruption and severity, with the detections drawn).

The rows it reads are :func:`csm_console.controller.study.vision_bench.run_vision_bench`'s.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

from csm_console.controller.sim.corruptions import (
    CORRUPTIONS,
    DISTRACTORS,
    SEVERITIES,
    corruption_names,
)
from csm_console.controller.study.vision_bench import DETECTORS, MARKERS

__all__ = [
    "FALSE_TARGET",
    "FOUND_TARGET",
    "RMS_TARGET_PX",
    "format_markdown",
    "summary",
    "target_checks",
    "write_tiles",
]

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
