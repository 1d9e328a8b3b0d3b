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


# What the adaptive detector does where a corruption still defeats it (its design and
# what the example frames show; the numbers beside each are the run's).
_ADAPTIVE_MECHANISMS = {
    "motion_blur": "at 15 px the ring is two lobes beside a smeared hole and the disc a "
    "streak: the relaxed search (a quarter of the contrast for the ring) takes the "
    "blob; where a lobe falls apart from the other, or the streak's blob leaves the "
    "window, it reads LOST",
    "defocus": "the small disc's peak is spread below the relaxed search's least area",
    "gauss_noise": "σ = 20 on a contrast of 110: even blurred, noise pixels break the "
    "ring's band or fill its hole; the centroid keeps ~0.15 px of RMS",
    "iso_noise": "as Gaussian noise, with hot pixels (the support gate refuses a lone one)",
    "brightness_contrast": "the darkest draws leave the ring ~30 levels over a "
    "background clipped at 0, the brightest saturate ring and disc alike",
    "shadow": "a shadow's edge across a marker: one part at the lit level, one at the "
    "shadow's; the window's levels serve one of them, the other falls under the cut: "
    "the marker is cut (not symmetric: LOST) or its centroid pulled to the lit side "
    "(RMS); a marker wholly in a shadow is found (the local levels)",
    "sun_flare": "the halo's circles are steps, not the plane that the tilt removal "
    "takes out: a step across the ring pulls its centroid (RMS) or cuts it (LOST)",
    "downscale": "a quarter of the resolution spreads the small disc as defocus does; "
    "what is found keeps ~0.2 px of RMS",
    "coarse_dropout": "a hole across the ring's band opens its hole and leaves a C, not "
    "symmetric: LOST; a hole on the disc leaves a smaller blob whose centroid moved "
    "(RMS; false where it moved over 2 px and the rest still looks whole)",
    "bright_blobs": "a highlight within 8 px of the hint is the disc to every test",
    "second_ring": "a second ring within 8 px of the hint is the ring to every test",
    "printed_text": "a printed 'o' within 8 px of the hint is the ring to every test",
}

# The table's history: cells meeting every target, of 86, per change (seed 0).
_HISTORY = [
    "Cells meeting every target (of 86), seed 0, per change of the detector "
    "(`csm-console vision-bench --frames N`):",
    "",
    "| change | frames | adaptive | detector | window_only | baseline |",
    "|---|---|---|---|---|---|",
    "| the fixed detector (bf14fc2) | 1000 | — | 47 | 56 | 11 |",
    "| adaptive: the fixed search, then on the window's own levels, then a relaxed blob "
    "search; 8 px gate | 200 | 69 | 48 | 57 | 12 |",
    "| the blurred ring cut at a quarter of its contrast (its two lobes joined); the "
    "relaxed blob symmetric; the noise σ from neighbours' differences (a shadow's edge "
    "inflated the MAD); the background's tilt taken out | 200 | 69 | 48 | 57 | 12 |",
    "| the fixed search first only where the window's levels are nominal; every report "
    "symmetric about its centre | 200 | 69 | 48 | 57 | 12 |",
    "| a Gaussian blur under heavy noise; a window where fewer pixels than the smallest "
    "marker's stand out holds none (ISO noise's hot pixels) | 200 | 71 | 48 | 57 | 12 |",
    "| retried blurred, then with its shading divided out (a grey-level opening: a "
    "shadow's edge across the marker) | 200 | 72 | 48 | 57 | 12 |",
]


def _cell_name(r: dict[str, Any]) -> str:
    return f"{r['corruption']} s{r['severity']} {r['marker']}"


def _missed(row: dict[str, Any]) -> str:
    """✓, or ✗ and the missed targets' letters (f found, r RMS, x false)."""
    checks = target_checks(row)
    missed = "".join(
        k for k, key in (("f", "found"), ("r", "rms"), ("x", "false")) if not checks[key]
    )
    return "✗ " + missed if missed else "✓"


def _failures(
    report: dict[str, Any], detector: str, beside: str, field: str, mechanisms: dict[str, str]
) -> list[str]:
    """One line per corruption where ``detector`` misses a target: its worst found,
    false and RMS figures, ``beside``'s worst ``field`` ("found" or "false") and the
    mechanism."""
    lines = []
    for name in dict.fromkeys(r["corruption"] for r in report["rows"]):
        if name == "none":
            continue
        mine = [r for r in report["rows"] if r["detector"] == detector and r["corruption"] == name]
        other = [r for r in report["rows"] if r["detector"] == beside and r["corruption"] == name]
        if all(all(target_checks(r).values()) for r in mine):
            continue
        found = min((r["found_rate"] or 0.0) for r in mine)
        false = max((r["false_rate"] or 0.0) for r in mine)
        rms = max((r["rms_px"] for r in mine if r["rms_px"] is not None), default=None)
        if field == "found":
            theirs = f"{beside} ≥ {_pct(min((r['found_rate'] or 0.0) for r in other))} %"
            text = f"found ≥ {_pct(found)} % ({theirs}), false ≤ {_pct(false)} %"
        else:
            theirs = f"{beside} {_pct(max((r['false_rate'] or 0.0) for r in other))} %"
            text = f"found ≥ {_pct(found)} %, false ≤ {_pct(false)} % ({theirs})"
        lines.append(f"- **{name}** ({text}, RMS ≤ {_px(rms)} px): {mechanisms.get(name, '')}.")
    return lines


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
        "- **adaptive**: `DetectorConfig(adaptive=True, full_frame_recovery=False)` "
        "(csm_console/controller/vision/adaptive.py): the fixed thresholds first where the "
        "window's levels are the nominal ones, else the window mapped onto its own "
        "levels (median background, the peak near the hint, the background's tilt "
        "taken out, a Gaussian blur under heavy noise) and searched with the same shape "
        "tests, then a relaxed blob search (a blurred disc's streak, a blurred ring "
        "without its hole, centred by the blob's intensity-weighted centroid if "
        "symmetric); every report gated: within 8 px of the hint, symmetric about its "
        "centre, and a window where nothing stands out of the noise holds no marker. "
        "Off by default: it changes the controller's trials on clean frames as well "
        "(docs/bench.md, 'Corrupted frames and the adaptive detector'), and the "
        "reference trials pin the fixed detector; a rig file switches it on "
        "(`[detector] adaptive = true`).",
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
    for d, label in (("adaptive", "The adaptive detector"), ("detector", "The fixed detector")):
        failing = s[d]["failing"]
        lines += [
            "",
            f"{label} misses a target in {len(failing)} of {s[d]['cells']} cells"
            + (": " + ", ".join(_cell_name(r) for r in failing) + "." if failing else "."),
        ]
    lines += [
        "",
        "## Where the adaptive detector still fails, and what it does there",
        "",
        "Per corruption, its lowest found rate, highest false rate and highest RMS over "
        "its severities and markers (the fixed detector's found rate beside), and the "
        "mechanism:",
        "",
        *_failures(report, "adaptive", "detector", "found", _ADAPTIVE_MECHANISMS),
        "",
        "## Where the fixed detector fails, and what it does there",
        "",
        "Per corruption, the detector's lowest found rate, highest false rate and highest "
        "RMS over its severities and markers (window_only's false rate beside), and the "
        "mechanism:",
        "",
        *_failures(report, "detector", "window_only", "false", _MECHANISMS),
    ]
    lines += [
        "",
        "## Results",
        "",
        "found and false in %, bias and RMS in px; ✗ marks a detector's missed targets "
        "(f found, r RMS, x false).",
        "",
        "| corruption | sev | marker | adaptive found | false | bias | RMS | targets "
        "| detector found | false | RMS | targets | window only found | false "
        "| baseline found | false | RMS |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    by = {(r["detector"], r["corruption"], r["severity"], r["marker"]): r for r in report["rows"]}
    for r in report["rows"]:
        if r["detector"] != "adaptive":
            continue
        key = (r["corruption"], r["severity"], r["marker"])
        f, w, b = (by[(d, *key)] for d in ("detector", "window_only", "baseline"))
        lines.append(
            f"| {r['corruption']} | {r['severity']} | {r['marker']} | {_pct(r['found_rate'])} | "
            f"{_pct(r['false_rate'])} | {_px(r['bias_px'])} | {_px(r['rms_px'])} | "
            f"{_missed(r)} | {_pct(f['found_rate'])} | {_pct(f['false_rate'])} | "
            f"{_px(f['rms_px'])} | {_missed(f)} | {_pct(w['found_rate'])} | "
            f"{_pct(w['false_rate'])} | {_pct(b['found_rate'])} | "
            f"{_pct(b['false_rate'])} | {_px(b['rms_px'])} |"
        )
    lines += ["", "## History", "", *_HISTORY]
    if figure:
        lines += [
            "",
            "## Examples",
            "",
            "One frame per corruption and severity (the first with both markers where the "
            "corruption shows in the crop around them): the truth (green +), the "
            "adaptive detector's reports (yellow □), the fixed detector's (red ○) and the "
            "baseline's (cyan ×).",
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
                    ("adaptive", dict(marker="s", mfc="none", color="yellow", ms=20, mew=1.5)),
                    ("detector", dict(marker="o", mfc="none", color="red", ms=16, mew=1.5)),
                    ("baseline", dict(marker="x", color="cyan", ms=8, mew=1.5)),
                ):
                    uv = tile["reports"][d][m]
                    if uv is not None:
                        ax.plot(uv[0], uv[1], linestyle="none", **style)
            ax.set_title("clean (severity 0)" if name == "none" else f"{name}  s{sev}", fontsize=12)
    fig.suptitle(
        "truth: green +   adaptive: yellow □   detector: red ○   baseline: cyan ×   "
        "(no symbol: reported lost)",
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
