"""The simulated cameras' images (csm_console.controller.sim.render) and the marker detector
(csm_console.controller.vision.detector) on them: accuracy against ground truth, blur, loss, search
modes."""

from __future__ import annotations

import ast
import math
import timeit
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from csm_console.controller.sim.camera_model import PinholeCamera, default_camera_pair
from csm_console.controller.sim.render import (
    DISC,
    RING,
    CameraRenderer,
    MarkerPose,
    MarkerShape,
    RenderConfig,
    marker_normal_towards,
)
from csm_console.controller.vision import centroids as centroids_module
from csm_console.controller.vision import detector as detector_module
from csm_console.controller.vision.detector import (
    DetectorConfig,
    FrameDetections,
    MarkerDetection,
    MarkerDetector,
    MarkerStatus,
)

CAMERAS = default_camera_pair()
CAMERA_POSITIONS = np.array([c.position for c in CAMERAS])
WORKSPACE_LO = np.array([-125.0, -125.0, -450.0])
WORKSPACE_HI = np.array([125.0, 125.0, -225.0])
NOISE_FREE = RenderConfig(read_noise=0.0)
TOL_PX = 0.2
X60 = np.array([60.0, 0.0, 0.0])  # mm

FloatArray = NDArray[np.float64]


def pose(shape: MarkerShape, centers: NDArray[np.float64] | list[float]) -> MarkerPose:
    """A marker facing the cameras; ``centers`` (3,) or (S, 3), mm, base frame."""
    C = np.asarray(centers, dtype=np.float64)
    mean = C if C.ndim == 1 else C.mean(axis=0)
    return MarkerPose(shape, C, marker_normal_towards(mean, CAMERA_POSITIONS))


def plane_basis(normal: FloatArray) -> tuple[FloatArray, FloatArray]:
    e1 = np.cross(normal, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def point_at_pixel(cam: PinholeCamera, uv: tuple[float, float], depth: float) -> FloatArray:
    """The base-frame point (3,), mm, at camera depth ``depth`` seen at pixel ``uv``."""
    xd = (np.asarray(uv) - [cam.width / 2.0, cam.height / 2.0]) / cam.focal_px
    xn = xd.copy()
    for _ in range(50):
        xn = xd / (1.0 + cam.k1 * float(xn @ xn))
    result: FloatArray = np.asarray(cam.position) + depth * cam.rotation.T @ [xn[0], xn[1], 1.0]
    return result


def error(det: MarkerDetection, truth: FloatArray) -> float:
    assert det.found, det
    assert det.uv is not None
    return float(np.linalg.norm(det.uv - truth))


@pytest.fixture(scope="module")
def clean() -> list[CameraRenderer]:
    return [CameraRenderer(c, NOISE_FREE, rng=i) for i, c in enumerate(CAMERAS)]


@pytest.fixture(scope="module")
def noisy() -> list[CameraRenderer]:
    return [CameraRenderer(c, RenderConfig(), rng=10 + i) for i, c in enumerate(CAMERAS)]


@pytest.fixture(scope="module")
def detector() -> MarkerDetector:
    return MarkerDetector()


# -- accuracy ---------------------------------------------------------------------------


def test_noise_free_centroids_within_tolerance(
    clean: list[CameraRenderer], detector: MarkerDetector
) -> None:
    rng = np.random.default_rng(1)
    worst = {"disc": 0.0, "ring": 0.0, "disc in hole": 0.0, "ring around disc": 0.0}
    n_pairs = 0
    while n_pairs < 60:
        p, q = rng.uniform(WORKSPACE_LO, WORKSPACE_HI, size=(2, 3))
        disc, ring, disc_in = pose(DISC, p), pose(RING, q), pose(DISC, q)
        truths = [(r.true_centroid(disc), r.true_centroid(ring)) for r in clean]
        if any(np.linalg.norm(td - tr) < 35.0 for td, tr in truths):
            continue  # the markers would touch in an image
        n_pairs += 1
        for ren, (td, tr) in zip(clean, truths, strict=True):
            # Apart, found in the full frame (no hints) and in windows (hints off by 3 px).
            image = ren.render([disc, ring])
            for hints in ((None, None), (td + 3.0, tr - 3.0)):
                found = detector.detect(image, *hints)
                worst["disc"] = max(worst["disc"], error(found.disc, td))
                worst["ring"] = max(worst["ring"], error(found.ring, tr))
            # Converged: the disc in the ring's hole, same 3D centre.
            found = detector.detect(ren.render([disc_in, ring]), tr, tr)
            assert found.disc.status is MarkerStatus.FOUND_WINDOW
            assert found.ring.status is MarkerStatus.FOUND_WINDOW
            worst["disc in hole"] = max(worst["disc in hole"], error(found.disc, tr))
            worst["ring around disc"] = max(worst["ring around disc"], error(found.ring, tr))
    print("\nnoise-free max centroid error, px:", {k: round(v, 4) for k, v in worst.items()})
    assert max(worst.values()) < TOL_PX


def test_noisy_centroid_error_std_small(
    noisy: list[CameraRenderer], detector: MarkerDetector
) -> None:
    rng = np.random.default_rng(2)
    errors: dict[str, list[FloatArray]] = {"disc": [], "ring": [], "disc in hole": []}
    for _ in range(8):
        p = rng.uniform(WORKSPACE_LO, WORKSPACE_HI)
        disc, ring = pose(DISC, p + X60), pose(RING, p - X60)
        disc_in = pose(DISC, p - X60)
        for ren in noisy:
            td, tr = ren.true_centroid(disc), ren.true_centroid(ring)
            for _ in range(12):
                found = detector.detect(ren.render([disc, ring]), td, tr)
                assert found.disc.uv is not None and found.ring.uv is not None
                errors["disc"].append(found.disc.uv - td)
                errors["ring"].append(found.ring.uv - tr)
                found = detector.detect(ren.render([disc_in, ring]), tr, tr)
                assert found.disc.uv is not None
                errors["disc in hole"].append(found.disc.uv - tr)
    for name, errs in errors.items():
        e = np.array(errs)
        print(f"\nσ=2 noise, {name}: error std {e.std(axis=0)} px, max |e| {np.abs(e).max():.3f}")
        assert np.all(e.std(axis=0) < 0.1)
        assert np.abs(e).max() < TOL_PX


@settings(max_examples=40)
@given(
    x=st.floats(-125.0, 125.0),
    y=st.floats(-125.0, 125.0),
    z=st.floats(-450.0, -225.0),
    offset=st.floats(0.0, 1.25),
    angle=st.floats(0.0, 2.0 * math.pi),
    seed=st.integers(0, 2**16),
)
def test_near_convergence_both_markers_found(
    x: float, y: float, z: float, offset: float, angle: float, seed: int
) -> None:
    """The disc up to 1.25 mm off the ring's centre (gap ≥ 1.75 mm): both found, right."""
    q = np.array([x, y, z])
    ring = pose(RING, q)
    e1, e2 = plane_basis(ring.normal)
    disc = pose(DISC, q + offset * (math.cos(angle) * e1 + math.sin(angle) * e2))
    detector = MarkerDetector()
    for cam in CAMERAS:
        ren = CameraRenderer(cam, RenderConfig(noise_bank=1), rng=seed)
        td, tr = ren.true_centroid(disc), ren.true_centroid(ring)
        found = detector.detect(ren.render([disc, ring]), tr, tr)
        assert error(found.disc, td) < TOL_PX
        assert error(found.ring, tr) < TOL_PX


def test_otsu_threshold_finds_markers(clean: list[CameraRenderer]) -> None:
    detector = MarkerDetector(DetectorConfig(threshold=None))
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = rng.uniform(WORKSPACE_LO, WORKSPACE_HI)
        disc, ring = pose(DISC, q), pose(RING, q)
        for ren in clean:
            tr = ren.true_centroid(ring)
            found = detector.detect(ren.render([disc, ring]))
            assert error(found.disc, tr) < TOL_PX
            assert error(found.ring, tr) < TOL_PX
    # A frame without markers is not binarised into its noise.
    empty = CameraRenderer(CAMERAS[0], RenderConfig(), rng=0).render([])
    found = detector.detect(empty)
    assert not found.disc.found and not found.ring.found


def test_exposure_blur_centres_on_mean_position(
    clean: list[CameraRenderer], detector: MarkerDetector
) -> None:
    rng = np.random.default_rng(4)
    for _ in range(10):
        p = rng.uniform(WORKSPACE_LO + 10.0, WORKSPACE_HI - 10.0)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        # 4 mm in the 10 ms exposure (400 mm/s), accelerating: sub-positions ∝ t².
        t = np.linspace(0.0, 1.0, 9)
        centers = p + 4.0 * (t**2)[:, None] * direction
        for shape in (DISC, RING):
            marker = pose(shape, centers)
            for ren in clean:
                truth = ren.true_centroid(marker)
                start = ren.camera.project(centers[0])
                found = detector.detect(ren.render([marker]))
                det = found.disc if shape is DISC else found.ring
                assert error(det, truth) < TOL_PX
                # The blur matters: the start position's image is elsewhere.
                if np.linalg.norm(start - truth) > 1.0:
                    assert np.linalg.norm(det.uv - start) > 0.8  # type: ignore[operator]


def test_wide_lens_far_blurred_markers_found(detector: MarkerDetector) -> None:
    """The small end of the size range: a 1200 px lens 1.9 m away (the disc Ø ~5 px)
    and 300 mm/s of motion in the 10 ms exposure — both markers are found, the disc
    within 0.2 px (its blob at the disc threshold measures under 2.5 px in radius)."""
    centre = np.array([0.0, 0.0, -337.5])
    cam = PinholeCamera(
        position=tuple(centre + [-500.0, -1750.0, 500.0]), look_at=tuple(centre), focal_px=1200.0
    )
    ren = CameraRenderer(cam, RenderConfig(), rng=7)
    rng = np.random.default_rng(8)
    for _ in range(10):
        p = rng.uniform(WORKSPACE_LO + 10.0, WORKSPACE_HI - 10.0)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        centers = p + 3.0 * np.linspace(0.0, 1.0, 5)[:, None] * direction
        disc = MarkerPose(DISC, centers, marker_normal_towards(p, [cam.position]))
        ring_at = p + [60.0, 0.0, 0.0]
        ring = MarkerPose(RING, ring_at, marker_normal_towards(ring_at, [cam.position]))
        found = detector.detect(ren.render([disc, ring]))
        assert error(found.disc, ren.true_centroid(disc)) < 0.2
        assert error(found.ring, ren.true_centroid(ring)) < TOL_PX


# -- loss -------------------------------------------------------------------------------


def test_marker_out_of_view_is_lost(detector: MarkerDetector) -> None:
    cam = CAMERAS[0]
    ren = CameraRenderer(cam, RenderConfig(), rng=5)
    outside = point_at_pixel(cam, (-60.0, 240.0), 1500.0)
    behind = np.asarray(cam.position) - 200.0 * cam.rotation[2]
    for p in (outside, behind):
        image = ren.render([pose(DISC, p), pose(RING, p)])
        assert image.max() < 40 + 12  # nothing drawn: noise only
        found = detector.detect(image, (10.0, 240.0), (10.0, 240.0))
        assert found.disc.status is MarkerStatus.LOST and found.disc.uv is None
        assert found.ring.status is MarkerStatus.LOST and found.ring.uv is None
    # Partly outside the image: drawn clipped, but reported LOST, not guessed.
    for uv in ((2.0, 240.0), (320.0, 477.0), (637.5, 3.0)):
        p = point_at_pixel(cam, uv, 1500.0)
        np.testing.assert_allclose(cam.project(p), uv, atol=1e-6)
        for shape in (DISC, RING):
            image = ren.render([pose(shape, p)])
            assert image.max() > 150  # partly drawn
            found = detector.detect(image, uv, uv)
            assert not found.disc.found and not found.ring.found


def test_disc_overlapping_ring_both_found_by_brightness(
    clean: list[CameraRenderer], detector: MarkerDetector
) -> None:
    """The bright disc over the ring's band (as while tracking with a few mm of error):
    the disc is found by its brightness, the ring by circles fitted to its visible edges
    (flagged occluded) — both within 0.3 px, never a merged-blob guess."""
    q = np.array([30.0, -20.0, -380.0])
    ring = pose(RING, q)
    e1, e2 = plane_basis(ring.normal)
    worst = {"disc": 0.0, "ring": 0.0}
    occluded = 0
    for ren in clean:
        tr = ren.true_centroid(ring)
        for angle in np.linspace(0.0, 2.0 * np.pi, 12, endpoint=False):
            direction = math.cos(angle) * e1 + math.sin(angle) * e2
            for rho in np.arange(1.5, 17.51, 0.5):
                disc = pose(DISC, q + rho * direction)
                td = ren.true_centroid(disc)
                found = detector.detect(ren.render([disc, ring]), td, tr)
                assert found.disc.found and found.ring.found, (rho, angle)
                worst["disc"] = max(worst["disc"], error(found.disc, td))
                worst["ring"] = max(worst["ring"], error(found.ring, tr))
                occluded += found.ring.occluded
                if 4.0 <= rho <= 14.0:
                    assert found.ring.occluded, (rho, angle)
    print(
        f"overlap: worst disc {worst['disc']:.3f} px, worst ring {worst['ring']:.3f} px, "
        f"{occluded} occluded ring fits"
    )
    # the occluded-ring fit models the ring as a circle; its ~4 % perspective
    # ellipticity leaves up to ~0.3 px while the disc sits on the band
    assert worst["disc"] < 0.3 and worst["ring"] < 0.35


def test_oblique_views_disc_against_the_hole_edge_ring_found() -> None:
    """Views 90° apart with 25° of elevation between them see the ring ~45° off its
    normal, squeezing the gap around the disc to ~1 px: with the disc anywhere in the
    hole, up to and over its edge (0–4 mm off centre: Ø 8 mm in a Ø 14 mm hole), the
    ring is found every time, within 0.25 px (noise free) — the centre then comes from
    its outer edge, flagged occluded, not from the annulus the disc takes pixels from.
    (Further out, on the band, the occluded-ring fit takes over; its circles leave up
    to ~0.9 px on these ~45° ellipses.)"""
    centre = np.array([0.0, 0.0, -337.5])
    cams = [
        PinholeCamera(position=tuple(centre + off), look_at=tuple(centre))
        for off in ([-1100.0, -1000.0, 250.0], [900.0, -1100.0, 850.0])
    ]
    positions = np.array([c.position for c in cams])
    detector = MarkerDetector()
    worst, outer_edge = 0.0, 0
    for q in ([0.0, 0.0, -337.5], [40.0, -30.0, -300.0], [-50.0, 40.0, -400.0]):
        ring = MarkerPose(RING, np.array(q), marker_normal_towards(q, positions))
        e1, e2 = plane_basis(ring.normal)
        for i, cam in enumerate(cams):
            ren = CameraRenderer(cam, NOISE_FREE, rng=i)
            tr = ren.true_centroid(ring)
            for angle in np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False):
                for rho in (0.0, 1.5, 2.5, 3.0, 3.5, 4.0):
                    at = np.array(q) + rho * (math.cos(angle) * e1 + math.sin(angle) * e2)
                    disc = MarkerPose(DISC, at, ring.normal)
                    found = detector.detect(ren.render([disc, ring]), tr, tr)
                    worst = max(worst, error(found.ring, tr))
                    outer_edge += found.ring.occluded
    print(f"oblique: worst ring {worst:.3f} px, {outer_edge} of 288 from the outer edge")
    assert worst < 0.25
    assert outer_edge > 0  # the case this guards


def test_disc_centroid_is_the_coverage_centroid(clean: list[CameraRenderer]) -> None:
    """On the background, and in the ring's hole while the ring's edge keeps a pixel
    away, the disc's centroid is its anti-aliased coverage's (the level around it
    subtracted, not the disc floor): within 0.04 px noise free, where clipping the edge
    at the floor left up to ~0.1 px (about 0.2 mm of depth at the default cameras'
    baseline); closer to the ring's edge the floor serves, as before."""
    detector = MarkerDetector()
    rng = np.random.default_rng(11)
    alone_err, held_err = [], []
    for _ in range(12):
        q = rng.uniform(WORKSPACE_LO + 10.0, WORKSPACE_HI - 10.0)
        for ren in clean:
            disc, ring = pose(DISC, q + [0.5, 0.0, 0.0]), pose(RING, q)
            td = ren.true_centroid(disc)
            alone = detector.detect(ren.render([disc]), td)
            held = detector.detect(ren.render([disc, ring]), td, ren.true_centroid(ring))
            alone_err.append(error(alone.disc, td))
            held_err.append(error(held.disc, td))
    print(
        f"disc centroid: alone worst {max(alone_err):.3f} px; in the hole mean "
        f"{np.mean(held_err):.3f}, worst {max(held_err):.3f} px"
    )
    assert max(alone_err) < 0.04
    assert np.mean(held_err) < 0.03 and max(held_err) < 0.12


# -- search modes -----------------------------------------------------------------------


def test_window_search_and_full_frame_fallback(
    clean: list[CameraRenderer], detector: MarkerDetector
) -> None:
    ren = clean[1]
    disc, ring = pose(DISC, [-60.0, 0.0, -300.0]), pose(RING, [70.0, 30.0, -400.0])
    td, tr = ren.true_centroid(disc), ren.true_centroid(ring)
    image = ren.render([disc, ring])

    # The blob must fit in the window with a margin: ring radius ~12 px + 5 px.
    near = detector.detect(image, td + np.array([20.0, -15.0]), tr + np.array([-15.0, 10.0]))
    assert near.disc.status is MarkerStatus.FOUND_WINDOW
    assert near.ring.status is MarkerStatus.FOUND_WINDOW

    far = detector.detect(image, td + np.array([150.0, 0.0]), tr + np.array([0.0, -120.0]))
    assert far.disc.status is MarkerStatus.FOUND_FULL_FRAME
    assert far.ring.status is MarkerStatus.FOUND_FULL_FRAME
    assert error(far.disc, td) < TOL_PX and error(far.ring, tr) < TOL_PX

    outside = detector.detect(image, (-500.0, -500.0), (2000.0, 100.0))
    assert outside.disc.status is MarkerStatus.FOUND_FULL_FRAME
    assert outside.ring.status is MarkerStatus.FOUND_FULL_FRAME

    none = detector.detect(image)
    assert none.disc.status is MarkerStatus.FOUND_FULL_FRAME
    assert none.ring.status is MarkerStatus.FOUND_FULL_FRAME
    for a, b in ((near, far), (far, none)):
        np.testing.assert_allclose(a.disc.uv, b.disc.uv, atol=1e-9)  # type: ignore[arg-type]
        np.testing.assert_allclose(a.ring.uv, b.ring.uv, atol=1e-9)  # type: ignore[arg-type]

    # A small window (the ring does not fit) falls back to the full frame.
    small = MarkerDetector(DetectorConfig(window_half_px=12)).detect(image, td, tr)
    assert small.disc.status is MarkerStatus.FOUND_WINDOW
    assert small.ring.status is MarkerStatus.FOUND_FULL_FRAME


def test_ambiguous_markers_need_a_hint(
    clean: list[CameraRenderer], detector: MarkerDetector
) -> None:
    ren = clean[0]
    a, b = pose(DISC, [-80.0, 0.0, -330.0]), pose(DISC, [80.0, 0.0, -330.0])
    ta, tb = ren.true_centroid(a), ren.true_centroid(b)
    image = ren.render([a, b])
    assert not detector.detect(image).disc.found  # two discs, no hint: no guess
    middle = 0.5 * (ta + tb)
    assert error(detector.detect(image, disc_hint=0.6 * ta + 0.4 * tb).disc, ta) < TOL_PX
    assert (
        error(detector.detect(image, disc_hint=middle + np.array([70.0, 150.0])).disc, tb) < TOL_PX
    )


# -- rendering --------------------------------------------------------------------------


def test_same_seed_same_images() -> None:
    markers = [pose(DISC, [0.0, 0.0, -300.0]), pose(RING, [50.0, 20.0, -350.0])]
    r1, r2 = (CameraRenderer(CAMERAS[0], RenderConfig(), rng=42) for _ in range(2))
    r3 = CameraRenderer(CAMERAS[0], RenderConfig(), rng=np.random.default_rng(42))
    r4 = CameraRenderer(CAMERAS[0], RenderConfig(), rng=43)
    for _ in range(4):
        i1, i2, i3, i4 = (r.render(markers) for r in (r1, r2, r3, r4))
        np.testing.assert_array_equal(i1, i2)
        np.testing.assert_array_equal(i1, i3)
        assert not np.array_equal(i1, i4)


def test_render_returns_a_fresh_image() -> None:
    ren = CameraRenderer(CAMERAS[0], RenderConfig(), rng=0)
    first = ren.render([pose(DISC, [0.0, 0.0, -300.0])])
    assert first.dtype == np.uint8 and first.shape == (480, 640)
    kept = first.copy()
    ren.render([pose(RING, [0.0, 0.0, -300.0])])
    np.testing.assert_array_equal(first, kept)


def test_rendered_area_and_levels_match_the_projection() -> None:
    """Integrated coverage = π·R²·|det J| with J the true projection's Jacobian on the
    marker plane (finite differences of camera.project), + π/12 px² from the 1 px
    anti-aliasing ramp on a convex edge (cancelling on a ring), ± pixel sampling;
    levels are exact."""
    cam = CAMERAS[1]
    ren = CameraRenderer(cam, NOISE_FREE, rng=0)
    for p in ([0.0, 0.0, -337.5], [120.0, -110.0, -440.0], [-120.0, 120.0, -230.0]):
        for shape in (DISC, RING):
            marker = pose(shape, p)
            e1, e2 = plane_basis(marker.normal)
            h = 0.01
            J = np.column_stack(
                [
                    (cam.project(np.add(p, h * e)) - cam.project(np.subtract(p, h * e))) / (2 * h)
                    for e in (e1, e2)
                ]
            )
            image = ren.render([marker]).astype(np.float64)
            level = NOISE_FREE.level(shape.kind)
            coverage = (image - 40.0) / (level - 40.0)
            expected = math.pi * (shape.outer_radius_mm**2 - shape.inner_radius_mm**2)
            expected *= abs(np.linalg.det(J))
            expected += math.pi / 12.0 if shape.kind == "disc" else 0.0
            assert coverage.sum() == pytest.approx(expected, abs=1.0)
            assert image.min() == 40.0 and image.max() == level
    # The disc occludes the ring: where they overlap, the disc's level, not a sum.
    overlap = ren.render([pose(RING, [0.0, 0.0, -300.0]), pose(DISC, [9.0, 0.0, -300.0])])
    assert overlap.max() == NOISE_FREE.disc_level


def test_read_noise_level() -> None:
    ren = CameraRenderer(CAMERAS[0], RenderConfig(read_noise=2.0), rng=0)
    image = ren.render([pose(RING, [0.0, 0.0, -337.5])]).astype(np.float64)
    corner = image[:200, :200]
    assert corner.mean() == pytest.approx(40.0, abs=0.05)
    assert corner.std() == pytest.approx(2.0, rel=0.05)


def test_marker_pose_and_normal_helpers() -> None:
    single = MarkerPose(DISC, [1.0, 2.0, 3.0], [0.0, -3.0, 0.0])
    assert single.centers_mm.shape == (1, 3)
    np.testing.assert_allclose(single.normal, [0.0, -1.0, 0.0])
    assert not single.centers_mm.flags.writeable
    n = marker_normal_towards([0.0, 0.0, 0.0], [[1.0, 0.0, 0.0], [1.0, 2.0, 0.0]])
    np.testing.assert_allclose(n, [1.0, 1.0, 0.0] / np.sqrt(2.0))
    ren = CameraRenderer(CAMERAS[0], NOISE_FREE)
    blurred = pose(DISC, [[0.0, 0.0, -300.0], [4.0, 0.0, -300.0]])
    np.testing.assert_allclose(
        ren.true_centroid(blurred), CAMERAS[0].project(blurred.centers_mm).mean(axis=0)
    )


# -- bad input --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make",
    [
        lambda: MarkerShape("square", 8.0),  # type: ignore[arg-type]
        lambda: MarkerShape("disc", 0.0),
        lambda: MarkerShape("disc", float("nan")),
        lambda: MarkerShape("disc", 8.0, 2.0),
        lambda: MarkerShape("ring", 24.0),
        lambda: MarkerShape("ring", 24.0, 24.0),
        lambda: RenderConfig(background=-1.0),
        lambda: RenderConfig(disc_level=30.0),
        lambda: RenderConfig(disc_level=300.0),
        lambda: RenderConfig(ring_level=250.0),
        lambda: RenderConfig(read_noise=-1.0),
        lambda: RenderConfig(read_noise=float("inf")),
        lambda: RenderConfig(noise_bank=0),
        lambda: MarkerPose(DISC, np.zeros((2, 2)), [0.0, 0.0, 1.0]),
        lambda: MarkerPose(DISC, np.zeros((0, 3)), [0.0, 0.0, 1.0]),
        lambda: MarkerPose(DISC, [0.0, float("nan"), 0.0], [0.0, 0.0, 1.0]),
        lambda: MarkerPose(DISC, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
        lambda: MarkerPose(DISC, [0.0, 0.0, 0.0], [0.0, 1.0]),
        lambda: marker_normal_towards([0.0, 0.0, 0.0], [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]),
        lambda: marker_normal_towards([0.0, 0.0], [1.0, 0.0, 0.0]),
        lambda: CameraRenderer("camera"),  # type: ignore[arg-type]
        lambda: CameraRenderer(CAMERAS[0]).render(["disc"]),  # type: ignore[list-item]
        lambda: DetectorConfig(threshold=30.0),
        lambda: DetectorConfig(threshold=float("nan")),
        lambda: DetectorConfig(window_half_px=0),
        lambda: DetectorConfig(window_half_px=4.5),  # type: ignore[arg-type]
        lambda: DetectorConfig(disc_radius_px=(5.0, 3.0)),
        lambda: DetectorConfig(ring_outer_radius_px=(0.0, 10.0)),
        lambda: DetectorConfig(ring_inner_ratio=(0.4, 1.2)),
        lambda: DetectorConfig(max_aspect=0.5),
        lambda: DetectorConfig(dilate_px=-1),
        lambda: MarkerDetection(MarkerStatus.LOST, np.zeros(2)),
        lambda: MarkerDetection(MarkerStatus.FOUND_WINDOW, None),
        lambda: MarkerDetection(MarkerStatus.FOUND_WINDOW, np.array([np.nan, 0.0])),
    ],
)
def test_bad_construction_raises(make: object) -> None:
    with pytest.raises(ValueError):
        make()  # type: ignore[operator]


@pytest.mark.parametrize(
    ("image", "disc_hint", "ring_hint"),
    [
        (np.zeros((480, 640)), None, None),  # float
        (np.zeros((480, 640, 3), np.uint8), None, None),  # colour
        (np.zeros(640, np.uint8), None, None),  # 1-D
        ([[0, 0], [0, 0]], None, None),  # not an array
        (np.zeros((480, 640), np.uint8), (np.nan, 3.0), None),
        (np.zeros((480, 640), np.uint8), None, (1.0, np.inf)),
        (np.zeros((480, 640), np.uint8), (1.0, 2.0, 3.0), None),
    ],
)
def test_detect_bad_input_raises(
    detector: MarkerDetector, image: object, disc_hint: object, ring_hint: object
) -> None:
    with pytest.raises(ValueError):
        detector.detect(image, disc_hint, ring_hint)  # type: ignore[arg-type]


def test_vision_does_not_import_the_simulator() -> None:
    for module in Path(detector_module.__file__).parent.glob("*.py"):
        tree = ast.parse(module.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                assert not (node.module or "").startswith("csm_console.controller.sim")
            elif isinstance(node, ast.Import):
                assert not any(a.name.startswith("csm_console.controller.sim") for a in node.names)


# -- timing (printed with -s; not asserted) ---------------------------------------------


def test_print_timings() -> None:
    ren = CameraRenderer(CAMERAS[0], RenderConfig(), rng=0)
    detector = MarkerDetector()
    p = np.array([20.0, 10.0, -350.0])
    moving = pose(DISC, p + np.linspace(0.0, 3.0, 5)[:, None] * [1.0, 0.0, 0.0])
    markers = [moving, pose(RING, p)]  # converged: the disc (blurred) in the ring's hole
    apart = [moving, pose(RING, p + X60)]

    def per_call_ms(f: object, n: int) -> float:
        return min(timeit.repeat(f, number=n, repeat=3)) / n * 1e3  # type: ignore[arg-type]

    render_ms = per_call_ms(lambda: ren.render(markers), 300)
    lines = [f"render (2 markers, disc blurred S=5): {render_ms:.3f} ms/frame"]
    for name, ms in (("converged", markers), ("apart", apart)):
        image = ren.render(ms)
        hints = (ren.true_centroid(ms[0]), ren.true_centroid(ms[1]))
        found: FrameDetections = detector.detect(image, *hints)
        assert found.disc.status is MarkerStatus.FOUND_WINDOW
        assert found.ring.status is MarkerStatus.FOUND_WINDOW
        window_ms = per_call_ms(lambda: detector.detect(image, *hints), 300)  # noqa: B023
        full_ms = per_call_ms(lambda: detector.detect(image), 50)  # noqa: B023
        lines.append(f"detect {name}: window {window_ms:.3f} ms, full frame {full_ms:.3f} ms")
    print("\n" + "\n".join(lines))


def test_the_detectors_median_is_numpys_bit_for_bit():
    """The background level under a disc (csm_console.controller.vision.centroids._median, without
    np.median's NaN check: a quarter of the detector's time) for odd and even counts."""
    rng = np.random.default_rng(5)
    for n in [*range(1, 40), 101, 400]:
        for values in (
            rng.integers(0, 256, n).astype(np.float32),
            rng.normal(40.0, 9.0, n).astype(np.float32),
        ):
            got, expected = centroids_module._median(values), np.median(values)
            assert got == expected and got.dtype == np.float32
