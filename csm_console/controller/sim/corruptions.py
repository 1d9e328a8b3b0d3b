"""What real cameras do to the simulated frames: image corruptions and scene distractors,
each at three severities (the vision benchmark, ``csm-console vision-bench``; docs/vision.md).

The renderer (:mod:`csm_console.controller.sim.render`) draws ideal ellipses on a uniform
background with Gaussian read noise. Real frames bring blur, noise, exposure changes,
compression, shadows, glare, resampling, occlusion and clutter that looks like a marker.
This module corrupts a rendered uint8 grey frame in those ways:

- the **corruptions** are `albumentations` 2.0 transforms (imported lazily: only the
  benchmark needs the package, the ``vision-bench`` extra), each severity stated in the
  library's own parameters (:data:`CORRUPTIONS`). Transforms that only take 3-channel
  images (ISO noise, sun flare) are given the grey frame stacked to RGB and their result
  is converted back to grey. Coarse dropout (partial occlusion) acts on each marker's own
  patch (its hole sizes are fractions of that patch): over the whole frame its holes
  would almost never touch a marker ~10–30 px across;
- the **distractors** are drawn into the frame: saturated bright blobs (specular
  highlights), printed text at the ring's grey level; the second ring is a scene
  element, rendered by the caller with the renderer, at the distance stated here.

Everything random comes from the caller's seed: ``A.Compose([...], seed=N)`` for the
library's draws and a ``numpy.random.Generator`` for the distractors, so a benchmark
run is reproducible.

Ground truth is unchanged by design: the motion blur's kernel is centred and symmetric
(``allow_shifted=False``, ``direction_range=(0, 0)``), so the marker's true image point
stays the mean of its exposure, and every other transform leaves geometry alone. The
downscale's factors are ones whose round trip does not shift the image (≤ 0.01 px of
bias measured at 0.75 and 0.5, 640 × 480 px): at 0.33, OpenCV's area resampling of a
non-integer size moved it by ~0.66 px, for every detector alike, so severity 3 is 0.25.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from csm_console.controller.arrays import FloatArray

__all__ = [
    "CORRUPTIONS",
    "DISTRACTORS",
    "SEVERITIES",
    "Corruption",
    "FrameCorruptor",
    "corruption_names",
]

UInt8Array = NDArray[np.uint8]

SEVERITIES = (1, 2, 3)
"""The severities of every corruption and distractor (0 is the clean frame)."""


@dataclass(frozen=True)
class Corruption:
    """One corruption or distractor and its three severities.

    Attributes:
        name: its name in the report (``motion_blur``, …).
        kind: ``"albumentations"`` (``transform`` is an albumentations class name and
            ``params[s]`` its keyword arguments at severity s), ``"patch"`` (the same,
            applied to each marker's patch) or ``"distractor"`` (``params[s]`` the
            drawing's own parameters, see :class:`FrameCorruptor`).
        transform: the albumentations class (or the distractor's name).
        params: keyword arguments per severity 1, 2, 3.
        rgb: the transform only takes 3-channel images.
        summary: what it models, for the report.
    """

    name: str
    kind: str
    transform: str
    params: dict[int, dict[str, Any]]
    summary: str
    rgb: bool = False


def _c(
    name: str,
    transform: str,
    summary: str,
    s1: dict[str, Any],
    s2: dict[str, Any],
    s3: dict[str, Any],
    *,
    kind: str = "albumentations",
    rgb: bool = False,
) -> Corruption:
    return Corruption(name, kind, transform, {1: s1, 2: s2, 3: s3}, summary, rgb)


_BLUR = {"allow_shifted": False, "angle_range": (0.0, 360.0), "direction_range": (0.0, 0.0)}
_SHADOW = {"shadow_roi": (0.0, 0.0, 1.0, 1.0), "num_shadows_limit": (1, 2), "shadow_dimension": 5}
_FLARE = {"flare_roi": (0.0, 0.0, 1.0, 1.0), "src_color": (255, 255, 255), "method": "overlay"}
_UPSCALE = {"downscale": cv2.INTER_AREA, "upscale": cv2.INTER_LINEAR}

CORRUPTIONS: tuple[Corruption, ...] = (
    _c(
        "motion_blur",
        "MotionBlur",
        "motion blur longer than the renderer's exposure model (kernel length, px)",
        {"blur_limit": (5, 5), **_BLUR},
        {"blur_limit": (9, 9), **_BLUR},
        {"blur_limit": (15, 15), **_BLUR},
    ),
    _c(
        "defocus",
        "Defocus",
        "a lens out of focus (disc kernel radius, px)",
        {"radius": (1, 1), "alias_blur": (0.1, 0.3)},
        {"radius": (2, 2), "alias_blur": (0.1, 0.3)},
        {"radius": (3, 3), "alias_blur": (0.1, 0.3)},
    ),
    _c(
        "gauss_noise",
        "GaussNoise",
        "read noise beyond the renderer's σ = 2 (std as a fraction of 255)",
        {"std_range": (0.02, 0.02), "per_channel": False},
        {"std_range": (0.04, 0.04), "per_channel": False},
        {"std_range": (0.08, 0.08), "per_channel": False},
    ),
    _c(
        "iso_noise",
        "ISONoise",
        "sensor (ISO) noise: luminance and colour noise, seen in grey",
        {"color_shift": (0.01, 0.02), "intensity": (0.1, 0.2)},
        {"color_shift": (0.02, 0.04), "intensity": (0.3, 0.5)},
        {"color_shift": (0.04, 0.06), "intensity": (0.6, 0.9)},
        rgb=True,
    ),
    _c(
        "brightness_contrast",
        "RandomBrightnessContrast",
        "exposure and gain steps (auto-exposure): brightness ± and contrast ± (fractions)",
        {"brightness_limit": (-0.1, 0.1), "contrast_limit": (-0.1, 0.1)},
        {"brightness_limit": (-0.2, 0.2), "contrast_limit": (-0.2, 0.2)},
        {"brightness_limit": (-0.3, 0.3), "contrast_limit": (-0.3, 0.3)},
    ),
    _c(
        "gamma",
        "RandomGamma",
        "a camera's tone curve (gamma × 100)",
        {"gamma_limit": (90, 110)},
        {"gamma_limit": (75, 135)},
        {"gamma_limit": (60, 170)},
    ),
    _c(
        "jpeg",
        "ImageCompression",
        "JPEG compression (quality)",
        {"compression_type": "jpeg", "quality_range": (70, 90)},
        {"compression_type": "jpeg", "quality_range": (50, 70)},
        {"compression_type": "jpeg", "quality_range": (30, 50)},
    ),
    _c(
        "shadow",
        "RandomShadow",
        "shadows and uneven light (how much of the light a shadow takes)",
        {**_SHADOW, "shadow_intensity_range": (0.2, 0.3)},
        {**_SHADOW, "shadow_intensity_range": (0.4, 0.5)},
        {**_SHADOW, "shadow_intensity_range": (0.6, 0.7)},
    ),
    _c(
        "sun_flare",
        "RandomSunFlare",
        "glare: a saturating flare source and its halo circles (radius, px)",
        {**_FLARE, "src_radius": 60, "num_flare_circles_range": (1, 3)},
        {**_FLARE, "src_radius": 120, "num_flare_circles_range": (3, 6)},
        {**_FLARE, "src_radius": 200, "num_flare_circles_range": (6, 10)},
        rgb=True,
    ),
    _c(
        "downscale",
        "Downscale",
        "a lower-resolution sensor or binning (scale down, area; back up, bilinear)",
        {"scale_range": (0.75, 0.75), "interpolation_pair": _UPSCALE},
        {"scale_range": (0.5, 0.5), "interpolation_pair": _UPSCALE},
        {"scale_range": (0.25, 0.25), "interpolation_pair": _UPSCALE},
    ),
    _c(
        "coarse_dropout",
        "CoarseDropout",
        "partial occlusion (a hand, a cable): black holes in each marker's own patch "
        "(the marker's box + 4 px; sizes as fractions of it)",
        {
            "num_holes_range": (1, 1),
            "hole_height_range": (0.1, 0.2),
            "hole_width_range": (0.1, 0.2),
        },
        {
            "num_holes_range": (1, 2),
            "hole_height_range": (0.2, 0.3),
            "hole_width_range": (0.2, 0.3),
        },
        {
            "num_holes_range": (2, 3),
            "hole_height_range": (0.3, 0.4),
            "hole_width_range": (0.3, 0.4),
        },
        kind="patch",
    ),
)
"""The albumentations corruptions, at severities 1–3 (the transforms' own arguments;
``p = 1`` always)."""

DISTRACTORS: tuple[Corruption, ...] = (
    _c(
        "bright_blobs",
        "bright blobs",
        "specular highlights: saturated discs (count, radius px, least distance px from "
        "either marker's centre)",
        {"count": 2, "radius_px": (2.0, 6.0), "level": 255, "keep_out_px": 60.0},
        {"count": 4, "radius_px": (2.0, 6.0), "level": 255, "keep_out_px": 40.0},
        {"count": 8, "radius_px": (2.0, 6.0), "level": 255, "keep_out_px": 25.0},
        kind="distractor",
    ),
    _c(
        "second_ring",
        "second ring",
        "a second target ring in view (rendered; least image distance px from either marker)",
        {"count": 1, "keep_out_px": 120.0},
        {"count": 1, "keep_out_px": 80.0},
        {"count": 2, "keep_out_px": 50.0},
        kind="distractor",
    ),
    _c(
        "printed_text",
        "printed text",
        "labels in view: Hershey text at the ring's grey level (lines, font scale, "
        "thickness px, least distance px of its box from either marker's centre)",
        {"count": 1, "font_scale": 0.5, "thickness": 1, "level": 150, "keep_out_px": 60.0},
        {"count": 2, "font_scale": 0.8, "thickness": 1, "level": 150, "keep_out_px": 40.0},
        {"count": 3, "font_scale": 1.2, "thickness": 2, "level": 150, "keep_out_px": 25.0},
        kind="distractor",
    ),
)
"""The distractors in the scene, at severities 1–3 (their own drawing parameters)."""

_WORDS = ("CSM 08", "robot 360", "Delta", "a0b8 e6", "OQ9 DOG", "1200 rpm", "bad80", "@ home")


def corruption_names() -> list[str]:
    """Every corruption's and distractor's name, in the report's order."""
    return [c.name for c in (*CORRUPTIONS, *DISTRACTORS)]


def _by_name(name: str) -> Corruption:
    for c in (*CORRUPTIONS, *DISTRACTORS):
        if c.name == name:
            return c
    raise ValueError(f"unknown corruption {name!r}; known: {', '.join(corruption_names())}")


def _albumentations() -> Any:
    """The albumentations module (lazily: the console runs without it)."""
    os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")  # no version check online
    try:
        import albumentations
    except ImportError as exc:  # pragma: no cover - the extra is installed in CI
        raise RuntimeError(
            "the vision benchmark needs albumentations: pip install 'csm-console[vision-bench]'"
        ) from exc
    return albumentations


@dataclass
class FrameCorruptor:
    """Applies one corruption at one severity to a sequence of frames, reproducibly.

    Args:
        name: a corruption's or distractor's name (:func:`corruption_names`).
        severity: 1, 2 or 3.
        seed: seeds ``A.Compose`` and the distractors' generator.

    :meth:`__call__` corrupts one frame, given the markers' true image points and
    radii (px; the patches of coarse dropout, the distractors' keep-out). The second
    ring is not drawn here: :attr:`spec`'s parameters tell the caller where it may go.
    """

    name: str
    severity: int
    seed: int
    spec: Corruption = field(init=False)
    _compose: Callable[..., dict[str, Any]] | None = field(init=False, default=None)
    _rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        if self.severity not in SEVERITIES:
            raise ValueError(f"severity must be 1, 2 or 3; got {self.severity!r}")
        self.spec = _by_name(self.name)
        self._rng = np.random.default_rng([self.seed, 7])
        if self.spec.kind in ("albumentations", "patch"):
            A = _albumentations()
            transform = getattr(A, self.spec.transform)(**self.params, p=1.0)
            self._compose = A.Compose([transform], seed=self.seed)

    @property
    def params(self) -> dict[str, Any]:
        """The severity's parameters."""
        return dict(self.spec.params[self.severity])

    def __call__(
        self, image: UInt8Array, markers: Sequence[tuple[FloatArray, float]]
    ) -> UInt8Array:
        """A corrupted copy of ``image`` (uint8, (H, W)); ``markers``: each marker's true
        image point (2,) and outer radius, px."""
        spec = self.spec
        if spec.kind == "albumentations":
            return self._apply(image)
        out = image.copy()
        if spec.kind == "patch":
            H, W = image.shape
            for uv, radius in markers:
                half = math.ceil(radius) + 4
                u, v = round(float(uv[0])), round(float(uv[1]))
                u0, v0, u1, v1 = (
                    max(0, u - half),
                    max(0, v - half),
                    min(W, u + half + 1),
                    min(H, v + half + 1),
                )
                if u1 - u0 < 4 or v1 - v0 < 4:
                    continue
                out[v0:v1, u0:u1] = self._apply(np.ascontiguousarray(out[v0:v1, u0:u1]))
            return out
        if spec.transform == "bright blobs":
            self._blobs(out, markers)
        elif spec.transform == "printed text":
            self._text(out, markers)
        return out

    def _apply(self, image: UInt8Array) -> UInt8Array:
        assert self._compose is not None
        if self.spec.rgb:
            rgb = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
            result = self._compose(image=rgb)["image"]
            grey: UInt8Array = cv2.cvtColor(result, cv2.COLOR_RGB2GRAY)
            return grey
        out: UInt8Array = np.ascontiguousarray(self._compose(image=image)["image"])
        return out.reshape(image.shape)

    def _free_point(
        self, shape: tuple[int, int], markers: Sequence[tuple[FloatArray, float]], keep: float
    ) -> tuple[float, float] | None:
        H, W = shape
        for _ in range(200):
            u, v = float(self._rng.uniform(0, W)), float(self._rng.uniform(0, H))
            if all(math.hypot(u - m[0][0], v - m[0][1]) >= keep for m in markers):
                return u, v
        return None

    def _blobs(self, out: UInt8Array, markers: Sequence[tuple[FloatArray, float]]) -> None:
        p = self.params
        for _ in range(int(p["count"])):
            at = self._free_point(out.shape, markers, float(p["keep_out_px"]))
            if at is None:
                continue
            r = float(self._rng.uniform(*p["radius_px"]))
            shift = 4  # sub-pixel centres and radii (cv2's fixed point)
            cv2.circle(
                out,
                (round(at[0] * 16), round(at[1] * 16)),
                round(r * 16),
                int(p["level"]),
                thickness=-1,
                lineType=cv2.LINE_AA,
                shift=shift,
            )

    def _text(self, out: UInt8Array, markers: Sequence[tuple[FloatArray, float]]) -> None:
        p = self.params
        font = cv2.FONT_HERSHEY_SIMPLEX
        scale, thick, keep = float(p["font_scale"]), int(p["thickness"]), float(p["keep_out_px"])
        H, W = out.shape
        for _ in range(int(p["count"])):
            word = _WORDS[int(self._rng.integers(len(_WORDS)))]
            (tw, th), base = cv2.getTextSize(word, font, scale, thick)
            for _ in range(200):
                x = int(self._rng.integers(0, max(1, W - tw)))
                y = int(self._rng.integers(th, max(th + 1, H - base)))
                # the least distance from a marker's centre to the text's box
                near = min(
                    (
                        math.hypot(
                            max(x - m[0][0], 0.0, m[0][0] - (x + tw)),
                            max(y - th - m[0][1], 0.0, m[0][1] - (y + base)),
                        )
                        for m in markers
                    ),
                    default=math.inf,
                )
                if near >= keep:
                    cv2.putText(out, word, (x, y), font, scale, int(p["level"]), thick, cv2.LINE_AA)
                    break

    def ring_keep_out_px(self) -> float:
        """The second ring's least image distance from either marker, px."""
        return float(self.params["keep_out_px"])
