"""The printable markers (``csm-console markers``, docs/vision.md): the end-effector disc
and the target ring at true scale on an A4 sheet, with a scale bar to check the print.

The markers are drawn as the cameras must see them: white on a black square (the
detector looks for bright markers on a darker background), the disc a filled circle,
the ring an annulus. Each comes twice (a spare), with its sizes printed beside it. The
page is laid out in millimetres: a figure of 210 × 297 mm whose one axes spans the page
with one data unit per millimetre, so the PDF's or SVG's geometry is the markers' true
size as long as it is printed at 100 % (no "fit to page").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["A4_MM", "MarkerSizes", "marker_sheet", "write_marker_sheet"]

A4_MM = (210.0, 297.0)
"""The page, width × height, mm (portrait)."""

_MM_PER_INCH = 25.4
_SCALE_BAR_MM = 100.0
_BORDER_MM = 6.0  # black around each marker, beyond its outer edge


@dataclass(frozen=True)
class MarkerSizes:
    """The markers' diameters, mm (a rig file's ``[markers]``).

    Attributes:
        disc_diameter_mm: the end-effector disc's.
        ring_outer_diameter_mm, ring_inner_diameter_mm: the target ring's outer edge and
            hole.
    """

    disc_diameter_mm: float = 8.0
    ring_outer_diameter_mm: float = 24.0
    ring_inner_diameter_mm: float = 14.0

    def __post_init__(self) -> None:
        d, o, i = self.disc_diameter_mm, self.ring_outer_diameter_mm, self.ring_inner_diameter_mm
        if not (0.0 < d <= 80.0 and 0.0 < i < o <= 80.0):
            raise ValueError(
                "need 0 < disc ≤ 80 mm and 0 < ring's hole < ring's outer diameter ≤ 80 mm; "
                f"got {d}, {o}, {i}"
            )


def marker_sheet(sizes: MarkerSizes, title: str = "") -> Any:
    """The sheet as a matplotlib figure (A4, one data unit per mm, y up from the page's
    bottom edge): two discs and two rings, white on black squares, their sizes, a
    100 mm scale bar with 10 mm ticks and the printing instructions."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.patches import Annulus, Circle, Rectangle

    w, h = A4_MM
    fig = Figure(figsize=(w / _MM_PER_INCH, h / _MM_PER_INCH))
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0.0, w)
    ax.set_ylim(0.0, h)
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.text(20.0, h - 20.0, title or "csm-console markers", fontsize=14, va="top")
    ax.text(
        20.0,
        h - 28.0,
        "Print at 100 % (actual size, no 'fit to page'); check the scale bar with a ruler.",
        fontsize=9,
        va="top",
    )
    d = sizes.disc_diameter_mm
    ro, ri = 0.5 * sizes.ring_outer_diameter_mm, 0.5 * sizes.ring_inner_diameter_mm
    row_disc, row_ring = h - 75.0, h - 145.0
    for k in range(2):
        x = 55.0 + 100.0 * k
        half = 0.5 * d + _BORDER_MM
        ax.add_patch(Rectangle((x - half, row_disc - half), 2 * half, 2 * half, color="black"))
        ax.add_patch(Circle((x, row_disc), 0.5 * d, color="white", lw=0))
        ax.text(x, row_disc - half - 4.0, f"disc Ø {d:g} mm", ha="center", va="top", fontsize=9)
        half = ro + _BORDER_MM
        ax.add_patch(Rectangle((x - half, row_ring - half), 2 * half, 2 * half, color="black"))
        ax.add_patch(Annulus((x, row_ring), ro, ro - ri, color="white", lw=0))
        ax.text(
            x,
            row_ring - half - 4.0,
            f"ring Ø {2 * ro:g} mm, hole Ø {2 * ri:g} mm",
            ha="center",
            va="top",
            fontsize=9,
        )
    # the scale bar: 100 mm, ticks every 10 mm
    x0, y0 = 55.0, 60.0
    ax.add_patch(Rectangle((x0, y0), _SCALE_BAR_MM, 2.0, color="black", lw=0))
    for k in range(11):
        tick = 6.0 if k % 5 == 0 else 4.0
        ax.add_patch(Rectangle((x0 + 10.0 * k - 0.15, y0), 0.3, tick, color="black", lw=0))
        ax.text(x0 + 10.0 * k, y0 + 7.0, f"{10 * k}", ha="center", fontsize=7)
    ax.text(x0 + 50.0, y0 - 3.0, "100 mm", ha="center", va="top", fontsize=9)
    ax.text(
        20.0,
        30.0,
        "Mount the disc on the platform, facing the cameras; the ring flat on the target. "
        "Matt paper: a glossy print can glare.",
        fontsize=8,
    )
    return fig


def write_marker_sheet(path: Path, sizes: MarkerSizes, title: str = "") -> None:
    """Write the sheet to ``path``: PDF, SVG or PNG by its suffix (PNG at 300 dpi)."""
    suffix = path.suffix.lower()
    if suffix not in (".pdf", ".svg", ".png"):
        raise ValueError(f"the sheet is a .pdf, .svg or .png; got {path.name!r}")
    fig = marker_sheet(sizes, title)
    fig.savefig(path, format=suffix[1:], dpi=300 if suffix == ".png" else None)
