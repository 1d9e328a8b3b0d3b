"""The adaptive detector (csm_console.controller.vision.adaptive): the fixed detector's
report on clean frames, the markers found where the levels, the blur or the noise
defeat the fixed thresholds, a look-alike in the window read as lost, and its pure
functions on synthetic windows."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from csm_console.controller.sim.camera_model import default_camera_pair
from csm_console.controller.sim.render import (
    DISC,
    RING,
    CameraRenderer,
    MarkerPose,
    RenderConfig,
    marker_normal_towards,
)
from csm_console.controller.vision.adaptive import (
    AdaptiveConfig,
    AdaptiveDetector,
    WindowLevels,
    flatten,
    make_detector,
    normalise,
    relaxed_blob,
    smooth,
    window_levels,
)
from csm_console.controller.vision.detector import DetectorConfig, MarkerDetector, MarkerStatus

CAMERAS = default_camera_pair()
POSITIONS = np.array([c.position for c in CAMERAS])
WINDOW_ONLY = MarkerDetector(DetectorConfig(full_frame_recovery=False))


def scene(
    ring_at: list[float], disc_dx: float = 70.0, seed: int = 0, ring: bool = True
) -> tuple[NDArray[np.uint8], dict[str, NDArray[np.float64]]]:
    """A frame of camera 0 with the disc ``disc_dx`` mm beside the ring, both facing
    the cameras, and the markers' true image points (px)."""
    ren = CameraRenderer(CAMERAS[0], RenderConfig(), rng=seed)
    q = np.array(ring_at)
    p = q + [disc_dx, 0.0, 0.0]
    markers = {
        "disc": MarkerPose(DISC, p, marker_normal_towards(p, POSITIONS)),
        "ring": MarkerPose(RING, q, marker_normal_towards(q, POSITIONS)),
    }
    drawn = [markers["disc"]] + ([markers["ring"]] if ring else [])
    return ren.render(drawn), {k: ren.true_centroid(m) for k, m in markers.items()}


AT = [[0.0, 0.0, -330.0], [80.0, -60.0, -260.0], [-100.0, 90.0, -420.0]]


@pytest.mark.parametrize("at", AT)
def test_clean_frames_give_the_fixed_detectors_report(at: list[float]) -> None:
    image, truth = scene(at)
    hints = truth["disc"] + [0.7, -0.4], truth["ring"] + [-1.1, 0.6]
    mine, fixed = AdaptiveDetector().detect(image, *hints), WINDOW_ONLY.detect(image, *hints)
    for m in ("disc", "ring"):
        a, b = getattr(mine, m), getattr(fixed, m)
        assert a.uv is not None and b.uv is not None
        np.testing.assert_array_equal(a.uv, b.uv)  # stage 1, to the bit
        assert np.hypot(*(a.uv - truth[m])) < 0.1


@pytest.mark.parametrize(("gain", "offset"), [(0.45, -12.0), (1.3, 70.0), (0.6, 40.0)])
def test_exposure_steps_found_where_the_fixed_thresholds_lose_them(
    gain: float, offset: float
) -> None:
    """An exposure or gain step (grey · gain + offset, clipped) moves the levels across
    the fixed thresholds: the fixed detector loses a marker, the adaptive one finds
    both within 0.1 px of where it finds them on the clean frame."""
    image, truth = scene(AT[0])
    hints = truth["disc"] + [0.5, 0.5], truth["ring"] + [-0.5, 1.0]
    clean = AdaptiveDetector().detect(image, *hints)
    dim = np.clip(np.rint(image * gain + offset), 0, 255).astype(np.uint8)
    fixed = WINDOW_ONLY.detect(dim, *hints)
    assert not (fixed.disc.found and fixed.ring.found)
    mine = AdaptiveDetector().detect(dim, *hints)
    for m in ("disc", "ring"):
        a, c = getattr(mine, m).uv, getattr(clean, m).uv
        assert a is not None and c is not None, m
        assert np.hypot(*(a - c)) < 0.1, m
        assert np.hypot(*(a - truth[m])) < 0.15, m


@pytest.mark.parametrize("length", [9, 15])
@pytest.mark.parametrize("angle", [0.0, 35.0, 90.0])
def test_motion_blur_found_on_the_centre(length: int, angle: float) -> None:
    """A centred line kernel (the blur of a marker moving during the exposure) streaks
    the disc beyond the shape tests and fills the ring's hole: the fixed detector loses
    them, the adaptive one finds both within 0.5 px."""
    image, truth = scene(AT[1], seed=3)
    kernel = np.zeros((length, length), np.float32)
    c = length // 2
    dx, dy = np.cos(np.radians(angle)), np.sin(np.radians(angle))
    for t in np.linspace(-c, c, 8 * length):
        kernel[round(c + t * dy), round(c + t * dx)] = 1.0
    kernel = (kernel + kernel[::-1, ::-1]) / (2.0 * kernel.sum())  # centred, symmetric
    blurred = cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REPLICATE)
    hints = truth["disc"] + [1.0, -0.5], truth["ring"] + [0.5, 1.2]
    mine = AdaptiveDetector().detect(blurred, *hints)
    for m in ("disc", "ring"):
        uv = getattr(mine, m).uv
        assert uv is not None, m
        assert np.hypot(*(uv - truth[m])) < 0.5, m
    if length == 15:
        fixed = WINDOW_ONLY.detect(blurred, *hints)
        assert not (fixed.disc.found and fixed.ring.found)


def test_heavy_noise_found() -> None:
    image, truth = scene(AT[2], seed=5)
    rng = np.random.default_rng(1)
    noisy = np.clip(image + rng.normal(0.0, 20.0, image.shape), 0, 255).astype(np.uint8)
    hints = truth["disc"] + [0.3, 0.3], truth["ring"] + [0.3, -0.8]
    mine = AdaptiveDetector().detect(noisy, *hints)
    for m in ("disc", "ring"):
        uv = getattr(mine, m).uv
        assert uv is not None and np.hypot(*(uv - truth[m])) < 1.0, m


def test_a_look_alike_in_the_window_is_not_the_absent_marker() -> None:
    """The ring absent, a second ring 20 px from where it should be: the window-only
    fixed detector reports the second ring; the adaptive one (window only too), gated
    at 8 px, LOST."""
    image, truth = scene(AT[0], ring=False)
    ren = CameraRenderer(CAMERAS[0], RenderConfig(), rng=0)
    at = np.array(AT[0])
    fx = CAMERAS[0].focal_px * 1.0 / float((at - CAMERAS[0].position) @ CAMERAS[0].rotation[2])
    other = at + np.array([20.0 / fx, 0.0, 0.0])  # ~20 px beside it
    look_alike = MarkerPose(RING, other, marker_normal_towards(other, POSITIONS))
    disc_at = at + [70.0, 0.0, 0.0]
    disc = MarkerPose(DISC, disc_at, marker_normal_towards(disc_at, POSITIONS))
    image = ren.render([disc, look_alike])
    hints = truth["disc"], truth["ring"]
    assert 15.0 < np.hypot(*(ren.true_centroid(look_alike) - truth["ring"])) < 30.0
    assert WINDOW_ONLY.detect(image, *hints).ring.found
    base = DetectorConfig(full_frame_recovery=False)
    mine = AdaptiveDetector(AdaptiveConfig(base=base)).detect(image, *hints)
    assert not mine.ring.found and mine.disc.found
    wide = AdaptiveDetector(AdaptiveConfig(base=base, gate_px=40.0)).detect(image, *hints)
    assert wide.ring.found  # the gate, not something else, rejected it
    # with the full-frame recovery on (the default) the one ring in view is a unique
    # match: reported, as a recovery, for the tracker to judge
    recovered = AdaptiveDetector().detect(image, *hints).ring
    assert recovered.status is MarkerStatus.FOUND_FULL_FRAME


def test_noise_alone_is_never_stretched_into_a_marker() -> None:
    rng = np.random.default_rng(2)
    detector = AdaptiveDetector()
    for sigma in (2.0, 8.0, 20.0):
        noise = np.clip(40.0 + rng.normal(0.0, sigma, (240, 320)), 0, 255).astype(np.uint8)
        for _ in range(20):
            hint = rng.uniform([50.0, 50.0], [270.0, 190.0])
            found = detector.detect(noise, hint, hint + [3.0, 0.0])
            assert not found.disc.found and not found.ring.found, sigma


def test_make_detector_and_the_switch() -> None:
    assert isinstance(make_detector(), MarkerDetector)
    assert isinstance(make_detector(DetectorConfig(adaptive=True)), AdaptiveDetector)
    with pytest.raises(ValueError):
        DetectorConfig(adaptive="yes")  # type: ignore[arg-type]


def test_without_hints_the_full_frame_search() -> None:
    image, _ = scene(AT[0])
    mine, fixed = AdaptiveDetector().detect(image), MarkerDetector().detect(image)
    assert mine.disc.uv is not None and fixed.disc.uv is not None
    np.testing.assert_array_equal(mine.disc.uv, fixed.disc.uv)


def test_window_levels_normalise_flatten_smooth() -> None:
    rng = np.random.default_rng(4)
    h, w = 81, 81
    vv, uu = np.mgrid[0:h, 0:w]
    disc = (uu - 40.0) ** 2 + (vv - 41.0) ** 2 <= 16.0
    slope = 0.5 * (uu - 40.0)  # a gradient of 40 levels across the window
    grey = 60.0 + slope + np.where(disc, 100.0, 0.0) + rng.normal(0.0, 3.0, (h, w))
    window = np.clip(np.rint(grey), 0, 255).astype(np.uint8)
    levels = window_levels(window, (40.0, 41.0), 9.0)
    assert abs(levels.background - 60.0) < 1.5
    assert 2.0 < levels.sigma < 4.0  # the slope leaves the neighbours' differences alone
    assert 150.0 < levels.peak < 175.0
    flat, after = flatten(window, (40.0, 41.0), 20.0, levels)
    assert abs(after.background - 60.0) < 0.5
    ring_around = ((uu - 40.0) ** 2 + (vv - 41.0) ** 2 > 49.0) & (
        (uu - 40.0) ** 2 + (vv - 41.0) ** 2 < 256.0
    )
    assert np.std(flat[ring_around]) < 4.0 < np.std(window[ring_around].astype(float))
    norm = normalise(flat, after, 40.0, 250.0)
    assert abs(float(np.median(norm[ring_around])) - 40.0) <= 2.0
    assert float(np.median(norm[disc])) > 230.0
    smoothed, s = smooth(flat, (40.0, 41.0), 9.0, after)
    assert s.sigma < after.sigma and np.std(smoothed[ring_around]) < np.std(flat[ring_around])
    with pytest.raises(ZeroDivisionError):
        normalise(window, WindowLevels(50.0, 1.0, 50.0), 40.0, 250.0)


def test_relaxed_blob_centres_a_streak_and_refuses_a_cut_ring() -> None:
    vv, uu = np.mgrid[0:81, 0:81].astype(np.float64)
    r = np.hypot(uu - 40.3, vv - 39.6)
    ring = ((r >= 7.0) & (r <= 12.0)).astype(np.float32)
    kernel = np.full((1, 13), 1.0 / 13.0, np.float32)
    streak = cv2.filter2D(ring, -1, kernel)
    window = np.clip(np.rint(40.0 + 110.0 * streak / streak.max()), 0, 255).astype(np.uint8)
    args = dict(max_aspect=6.0, streak_px=16.0, tail_px=3, ring=True)
    blob = relaxed_blob(window, (41.0, 40.0), 40.0, 150.0, (6.0, 20.0), **args)
    assert blob is not None and np.hypot(blob[0][0] - 40.3, blob[0][1] - 39.6) < 0.2
    cut = window.copy()
    cut[:, 41:] = 40  # half the ring behind an edge
    assert relaxed_blob(cut, (41.0, 40.0), 40.0, 150.0, (6.0, 20.0), **args) is None


@pytest.mark.parametrize(
    "kwargs",
    [
        {"gate_px": 0.0},
        {"ring_level": 90.0},
        {"disc_level": 190.0},
        {"min_snr": float("nan")},
        {"relaxed_aspect": 0.5},
        {"peak_radius_px": -1.0},
        {"relaxed": 1},
        {"base": "fixed"},
    ],
)
def test_bad_config_raises(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        AdaptiveConfig(**kwargs)  # type: ignore[arg-type]


def test_bad_input_raises() -> None:
    detector = AdaptiveDetector()
    with pytest.raises(ValueError):
        detector.detect(np.zeros((10, 10), np.float32))  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        detector.detect(np.zeros((100, 100), np.uint8), [np.nan, 1.0])
    with pytest.raises(ValueError):
        MarkerDetector().find_marker("cross", np.zeros((10, 10), np.uint8), None)


def test_the_disc_over_the_ring_as_the_fixed_detector_finds_it() -> None:
    """Tracking's own case: the disc in the ring's hole or over its band (0–17 mm off
    its centre). The adaptive detector reports both within 0.35 px, as the fixed one
    does (its gates do not refuse an occluded or a crowded ring)."""
    q = np.array([30.0, -20.0, -380.0])
    ring = MarkerPose(RING, q, marker_normal_towards(q, POSITIONS))
    e1 = np.cross(ring.normal, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(ring.normal, e1)
    detector = AdaptiveDetector()
    for i, cam in enumerate(CAMERAS):
        ren = CameraRenderer(cam, RenderConfig(), rng=i)
        tr = ren.true_centroid(ring)
        for angle in np.linspace(0.0, 2.0 * np.pi, 5, endpoint=False):
            for rho in (0.0, 1.0, 3.0, 6.0, 9.0, 12.0, 17.0):
                at = q + rho * (np.cos(angle) * e1 + np.sin(angle) * e2)
                disc = MarkerPose(DISC, at, ring.normal)
                td = ren.true_centroid(disc)
                found = detector.detect(ren.render([disc, ring]), td, tr)
                assert found.disc.uv is not None and found.ring.uv is not None, (rho, angle)
                assert np.hypot(*(found.disc.uv - td)) < 0.35, (rho, angle)
                assert np.hypot(*(found.ring.uv - tr)) < 0.35, (rho, angle)


def test_the_tracker_builds_the_detector_its_config_asks_for() -> None:
    from csm_console.controller.control.tracking import MarkerTracker
    from csm_console.controller.math.target_filter import TargetFilterConfig

    def tracker(cfg: DetectorConfig) -> MarkerTracker:
        return MarkerTracker(2, cfg, TargetFilterConfig(), coast_s=0.5, filtered_target=False)

    assert all(isinstance(d, MarkerDetector) for d in tracker(DetectorConfig()).detectors)
    adaptive = tracker(DetectorConfig(adaptive=True)).detectors
    assert all(isinstance(d, AdaptiveDetector) for d in adaptive)
