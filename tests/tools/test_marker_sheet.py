"""The printable markers (csm_console.tools.marker_sheet, ``csm-console markers``): the
sheet's disc, ring and scale bar measured on its 300 dpi raster are their true sizes;
the PDF and SVG are written; a rig file's [markers] sizes are used."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

from csm_console.tools.cli import main
from csm_console.tools.marker_sheet import A4_MM, MarkerSizes, write_marker_sheet

DPI = 300.0
MM_PER_PX = 25.4 / DPI


def _raster(path: Path) -> np.ndarray:
    with Image.open(path) as image:
        return np.asarray(image.convert("L"))


def _white_blobs(grey: np.ndarray) -> list[tuple[float, float, float]]:
    """The white regions enclosed by black (the markers): (area mm², u mm, v mm)."""
    black = grey < 128
    squares, n = ndimage.label(ndimage.binary_fill_holes(black))
    out = []
    for k in range(1, n + 1):
        square = squares == k
        if square.sum() * MM_PER_PX**2 < 100.0:
            continue  # the scale bar's ticks, text
        white = square & ~black
        if not white.any():
            continue  # the scale bar
        vv, uu = np.nonzero(white)
        out.append((white.sum() * MM_PER_PX**2, uu.mean() * MM_PER_PX, vv.mean() * MM_PER_PX))
    return out


@pytest.mark.parametrize("sizes", [MarkerSizes(), MarkerSizes(10.0, 30.0, 16.0)])
def test_markers_and_scale_bar_at_true_size(tmp_path: Path, sizes: MarkerSizes) -> None:
    path = tmp_path / "sheet.png"
    write_marker_sheet(path, sizes)
    grey = _raster(path)
    # the page at 300 dpi (matplotlib truncates to whole pixels)
    assert abs(grey.shape[0] - A4_MM[1] / MM_PER_PX) < 1.0
    assert abs(grey.shape[1] - A4_MM[0] / MM_PER_PX) < 1.0
    blobs = sorted(_white_blobs(grey), key=lambda b: b[0])
    assert len(blobs) == 4  # two discs, two rings
    disc = math.pi * sizes.disc_diameter_mm**2 / 4.0
    ring = math.pi * (sizes.ring_outer_diameter_mm**2 - sizes.ring_inner_diameter_mm**2) / 4.0
    for area, _, _ in blobs[:2]:
        assert area == pytest.approx(disc, rel=0.03)
    for area, _, _ in blobs[2:]:
        assert area == pytest.approx(ring, rel=0.03)
    # the scale bar: the longest black run along a row, 100 mm
    black = grey < 128
    longest = 0
    for row in black[grey.shape[0] // 2 :]:
        labels, n = ndimage.label(row)
        if n:
            longest = max(longest, int(np.bincount(labels)[1:].max()))
    assert longest * MM_PER_PX == pytest.approx(100.0, abs=0.3)


def test_cli_writes_pdf_and_svg_from_a_rig_file(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text(
        "[rig]\nkind = 'sim'\n\n[markers]\ndisc_diameter_mm = 10.0\n"
        "ring_outer_diameter_mm = 30.0\nring_inner_diameter_mm = 16.0\n"
    )
    pdf, svg = tmp_path / "m.pdf", tmp_path / "m.svg"
    assert main(["markers", "--rig", str(rig), "--out", str(pdf)]) == 0
    assert pdf.read_bytes().startswith(b"%PDF") and pdf.stat().st_size > 2000
    assert main(["markers", "--out", str(svg)]) == 0
    text = svg.read_text()
    # A4 in points (595.28 × 841.89 pt): the page is the true page
    assert 'width="595.' in text and 'height="841.' in text
    png = tmp_path / "m.png"
    assert main(["markers", "--rig", str(rig), "--out", str(png)]) == 0
    areas = sorted(b[0] for b in _white_blobs(_raster(png)))
    assert areas[0] == pytest.approx(math.pi * 25.0, rel=0.03)  # the rig's 10 mm disc
    assert main(["markers", "--out", str(tmp_path / "m.jpg")]) == 2


def test_bad_sizes_raise() -> None:
    with pytest.raises(ValueError):
        MarkerSizes(8.0, 14.0, 24.0)
    with pytest.raises(ValueError):
        MarkerSizes(0.0, 24.0, 14.0)
