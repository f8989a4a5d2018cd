"""The ArUco marker pattern on the landing platform.

The pattern frame ``p`` has its origin at the pattern's red cross, x and y in
the platform plane, z up out of it; pattern +y is the ground robot's forward
direction. Each marker ``i`` is a square of side ``side_m`` (the outer black
square) centred at ``(x_m, y_m, 0)`` in ``p`` with axes parallel to ``p``
(ArUco: x right, y up on the printed marker). The paper's pattern (Table 1)
is :data:`PAPER_PATTERN`.

What a pattern must be to be detected (checked when it is built, each error
naming the markers):

- every marker's side at least :data:`MIN_MARKER_SIDE_M` (1 cm: about 15 px at
  the paper's camera from 0.3 m, the lowest height it flies with the markers
  seen; a 10 um marker is not even drawn);
- every marker within :data:`MAX_PATTERN_EXTENT_M` (2 m) of the origin in x and
  y: a landing platform on a ground robot (Table 1's is 0.5 m); a table typed
  in millimetres is refused here instead of printing a page of hundreds of
  metres;
- between any two markers a white gap (the shortest distance between the two
  squares) of at least :data:`MIN_MARKER_GAP_M` (1 mm): markers that touch or
  overlap merge into one black blob and neither is detected, by perch or by
  plain OpenCV. A gap under one module (bit cell, ``side / (bits + 2)``) of
  the smaller marker is accepted but reported by :meth:`Pattern.narrow_gaps`,
  and :func:`load_pattern` warns about it (:class:`PatternWarning`): the gap
  vanishes in the image from a lower height than the markers' size would
  allow. Table 1 has such a gap (2.95 mm between markers 55 and 168, under
  55's 10 mm module; ``shared/DESIGN.md``) and stays the built-in default.
"""

from __future__ import annotations

import csv
import json
import math
import textwrap
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from perch.checks import is_finite_number, whole_number
from perch.configfile import load_json, load_yaml, read_text
from perch.errors import PerchError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "DICTIONARIES",
    "MAX_PATTERN_EXTENT_M",
    "MIN_MARKER_GAP_M",
    "MIN_MARKER_SIDE_M",
    "PAPER_PATTERN",
    "PAPER_SIZES_M",
    "Marker",
    "Pattern",
    "PatternError",
    "PatternWarning",
    "PrintSheet",
    "Tile",
    "TiledSheet",
    "load_pattern",
    "print_sheet",
    "sheet_paths",
    "tile_sheet",
]


class PatternError(PerchError, ValueError):
    """A pattern description is invalid; the message names the offending entry."""


class PatternWarning(UserWarning):
    """A pattern is valid but hard to detect (markers closer than one module)."""


#: Smallest marker side (outer black square), m.
MIN_MARKER_SIDE_M = 0.01
#: Every marker corner lies within this of the pattern's origin in x and in y, m.
MAX_PATTERN_EXTENT_M = 2.0
#: Smallest white gap between two markers, m (they merge when they touch).
MIN_MARKER_GAP_M = 0.001


def _gap_m(a: Marker, b: Marker) -> float:
    """Shortest distance between the squares of ``a`` and ``b`` (0 if they touch or
    overlap), m."""
    gx = abs(a.x_m - b.x_m) - (a.side_m + b.side_m) / 2.0
    gy = abs(a.y_m - b.y_m) - (a.side_m + b.side_m) / 2.0
    return math.hypot(max(gx, 0.0), max(gy, 0.0))


#: ArUco dictionaries by name and their number of ids.
DICTIONARIES: dict[str, int] = {
    name: int(name.rsplit("_", 1)[1])
    for name in (
        "DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_250", "DICT_4X4_1000",
        "DICT_5X5_50", "DICT_5X5_100", "DICT_5X5_250", "DICT_5X5_1000",
        "DICT_6X6_50", "DICT_6X6_100", "DICT_6X6_250", "DICT_6X6_1000",
    )
}


@dataclass(frozen=True)
class Marker:
    """One square marker: ``marker_id``, outer side (m), centre in ``p`` (m)."""

    marker_id: int
    side_m: float
    x_m: float
    y_m: float

    def corners_p(self) -> NDArray[np.float64]:
        """Corners in ``p``, shape (4, 3), in ArUco order: top-left, top-right,
        bottom-right, bottom-left of the printed marker (top = +y)."""
        h = self.side_m / 2.0
        return np.array(
            [
                [self.x_m - h, self.y_m + h, 0.0],
                [self.x_m + h, self.y_m + h, 0.0],
                [self.x_m + h, self.y_m - h, 0.0],
                [self.x_m - h, self.y_m - h, 0.0],
            ]
        )

    def corners_i(self) -> NDArray[np.float64]:
        """Corners in the marker's own frame ``i``, shape (4, 3), ArUco order
        (the object points of ``SOLVEPNP_IPPE_SQUARE``)."""
        h = self.side_m / 2.0
        return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@dataclass(frozen=True)
class Pattern:
    """A validated set of markers from one ArUco dictionary."""

    markers: tuple[Marker, ...]
    dictionary: str = "DICT_4X4_1000"

    def __post_init__(self) -> None:
        _validate(self.markers, self.dictionary)

    @cached_property
    def by_id(self) -> dict[int, Marker]:
        return {m.marker_id: m for m in self.markers}

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(m.marker_id for m in self.markers)

    def aruco_dictionary(self) -> cv2.aruco.Dictionary:
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    @property
    def marker_bits(self) -> int:
        """Inner bits per side (4 for a 4x4 dictionary)."""
        return int(self.dictionary.split("_")[1][0])

    def narrow_gaps(self) -> list[tuple[int, int, float, float]]:
        """Pairs of markers closer than one module of the smaller one:
        ``(id_a, id_b, gap_m, module_m)`` each, in the pattern's order. Valid (the
        hard minimum is :data:`MIN_MARKER_GAP_M`) but the gap vanishes in the
        image from lower heights than the markers' size would allow."""
        cells = self.marker_bits + 2
        out = []
        for i, a in enumerate(self.markers):
            for b in self.markers[i + 1:]:
                gap, module = _gap_m(a, b), min(a.side_m, b.side_m) / cells
                if gap < module:
                    out.append((a.marker_id, b.marker_id, gap, module))
        return out

    def bounds_m(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of all markers in ``p``."""
        corners = np.vstack([m.corners_p() for m in self.markers])
        return (float(corners[:, 0].min()), float(corners[:, 1].min()),
                float(corners[:, 0].max()), float(corners[:, 1].max()))

    def to_dict(self) -> dict[str, Any]:
        return {
            "dictionary": self.dictionary,
            "markers": [
                {"id": m.marker_id, "side_m": m.side_m, "x_m": m.x_m, "y_m": m.y_m}
                for m in self.markers
            ],
        }

    def render(self, px_per_m: float, extent_m: tuple[float, float, float, float] | None = None,
               ) -> tuple[NDArray[np.uint8], tuple[float, float, float, float]]:
        """Grayscale raster of the markers on white (255), for printing or rendering.

        ``extent_m = (x_min, y_min, x_max, y_max)`` in ``p`` (default: the
        markers' bounds). Pixel ``(u, v)`` has its centre at
        ``x = x_min + (u + 0.5) / px_per_m``, ``y = y_max - (v + 0.5) / px_per_m``
        (image rows go down, pattern +y goes up). Each marker is drawn from the
        dictionary's bits with its edges on the nearest pixel boundary.
        Returns the image and the extent actually covered (rounded out to
        whole pixels).
        """
        if not (px_per_m > 0 and math.isfinite(px_per_m)):
            raise ValueError(f"px_per_m must be positive, got {px_per_m!r}")
        x0, y0, x1, y1 = extent_m if extent_m is not None else self.bounds_m()
        width = math.ceil((x1 - x0) * px_per_m)
        height = math.ceil((y1 - y0) * px_per_m)
        x1, y0 = x0 + width / px_per_m, y1 - height / px_per_m
        image = np.full((height, width), 255, np.uint8)
        dictionary = self.aruco_dictionary()
        cells = self.marker_bits + 2
        for m in self.markers:
            h = m.side_m / 2.0
            u0 = round((m.x_m - h - x0) * px_per_m)
            u1 = round((m.x_m + h - x0) * px_per_m)
            v0 = round((y1 - (m.y_m + h)) * px_per_m)
            v1 = round((y1 - (m.y_m - h)) * px_per_m)
            if u1 <= u0 or v1 <= v0:
                continue  # smaller than a pixel: nothing to draw
            cell_img = cv2.aruco.generateImageMarker(dictionary, m.marker_id, cells, borderBits=1)
            resized = cv2.resize(cell_img, (u1 - u0, v1 - v0), interpolation=cv2.INTER_NEAREST)
            cu0, cv0 = max(u0, 0), max(v0, 0)
            cu1, cv1 = min(u1, width), min(v1, height)
            if cu1 > cu0 and cv1 > cv0:
                image[cv0:cv1, cu0:cu1] = resized[cv0 - v0:cv1 - v0, cu0 - u0:cu1 - u0]
        return image, (x0, y0, x1, y1)


def _validate(markers: Sequence[Marker], dictionary: str) -> None:
    if not isinstance(dictionary, str) or dictionary not in DICTIONARIES:
        raise PatternError(f"unknown ArUco dictionary {dictionary!r}; "
                           f"use one of {', '.join(DICTIONARIES)}")
    if not markers:
        raise PatternError("a pattern needs at least one marker")
    n_ids = DICTIONARIES[dictionary]
    seen: dict[int, int] = {}
    for index, m in enumerate(markers):
        where = f"marker #{index + 1} (id {m.marker_id})"
        if not isinstance(m.marker_id, int) or isinstance(m.marker_id, bool):
            raise PatternError(f"{where}: id must be an integer, got {m.marker_id!r}")
        if not 0 <= m.marker_id < n_ids:
            raise PatternError(f"{where}: id outside {dictionary} (ids 0 to {n_ids - 1})")
        if m.marker_id in seen:
            raise PatternError(
                f"{where}: duplicate id, already used by marker #{seen[m.marker_id]}")
        seen[m.marker_id] = index + 1
        for name in ("side_m", "x_m", "y_m"):
            value = getattr(m, name)
            if not is_finite_number(value):
                raise PatternError(f"{where}: {name} must be a finite number, got {value!r}")
        if m.side_m <= 0:
            raise PatternError(f"{where}: side_m must be positive, got {m.side_m!r}")
        if m.side_m < MIN_MARKER_SIDE_M:
            raise PatternError(f"{where}: side_m {m.side_m!r} m is under the "
                               f"{MIN_MARKER_SIDE_M * 1000:g} mm a camera can detect "
                               f"(sizes are in metres)")
        reach = max(abs(m.x_m), abs(m.y_m)) + m.side_m / 2
        if reach > MAX_PATTERN_EXTENT_M:
            raise PatternError(f"{where}: reaches {reach:g} m from the origin, beyond the "
                               f"{MAX_PATTERN_EXTENT_M:g} m of a landing platform (sizes and "
                               f"positions are in metres)")
    for a_index, a in enumerate(markers):
        for b in markers[a_index + 1:]:
            overlap_x = min(a.x_m + a.side_m / 2, b.x_m + b.side_m / 2) - max(
                a.x_m - a.side_m / 2, b.x_m - b.side_m / 2)
            overlap_y = min(a.y_m + a.side_m / 2, b.y_m + b.side_m / 2) - max(
                a.y_m - a.side_m / 2, b.y_m - b.side_m / 2)
            if overlap_x > 1e-9 and overlap_y > 1e-9:
                raise PatternError(
                    f"marker id {a.marker_id} and marker id {b.marker_id} overlap "
                    f"by {overlap_x * 1000:.1f} mm x {overlap_y * 1000:.1f} mm")
            gap = _gap_m(a, b)
            if gap < MIN_MARKER_GAP_M - 1e-9:  # 1e-9: rounding of typed positions
                raise PatternError(
                    f"marker id {a.marker_id} and marker id {b.marker_id} are "
                    f"{gap * 1000:.2f} mm apart, under the {MIN_MARKER_GAP_M * 1000:g} mm "
                    f"minimum: touching markers merge into one blob and neither is detected")


#: Table 1 of the paper: ids 55, 168, 227, 946 of the 4x4 dictionary.
PAPER_PATTERN = Pattern(
    markers=(
        Marker(55, 0.06, -0.06175, 0.06175),
        Marker(168, 0.084, -0.0738, 0.1367),
        Marker(227, 0.147, 0.0735, 0.1053),
        Marker(946, 0.207, 0.0, -0.1035),
    ),
    dictionary="DICT_4X4_1000",
)


_MARKER_KEYS = {"id", "side_m", "x_m", "y_m"}


def _markers_from_rows(rows: Iterable[Any], source: str) -> list[Marker]:
    markers = []
    for index, row in enumerate(rows):
        where = f"{source}: marker #{index + 1}"
        if not isinstance(row, dict):
            raise PatternError(f"{where}: expected a mapping with keys id, side_m, x_m, y_m, "
                               f"got {row!r}")
        if None in row:  # csv.DictReader puts surplus values under the key None
            raise PatternError(f"{where}: more values than the header's columns: {row[None]!r}")
        unknown = set(row) - _MARKER_KEYS
        missing = _MARKER_KEYS - set(row)
        if unknown:
            raise PatternError(f"{where}: unknown key(s) {sorted(unknown)}; "
                               f"expected {sorted(_MARKER_KEYS)}")
        if missing:
            raise PatternError(f"{where}: missing key(s) {sorted(missing)}")
        try:
            marker_id = row["id"]
            if isinstance(marker_id, str):
                marker_id = int(marker_id)
            if isinstance(marker_id, float) and marker_id.is_integer():
                marker_id = int(marker_id)
            values = [float(row[k]) for k in ("side_m", "x_m", "y_m")]
        except (TypeError, ValueError) as exc:
            raise PatternError(f"{where}: {exc}") from None
        markers.append(Marker(marker_id, *values))
    return markers


def load_pattern(path: str | Path) -> Pattern:
    """Read a pattern from YAML, JSON or CSV.

    YAML/JSON: ``{"dictionary": "DICT_4X4_1000", "markers": [{"id": 55,
    "side_m": 0.06, "x_m": -0.06175, "y_m": 0.06175}, ...]}``.
    CSV: a header ``id,side_m,x_m,y_m`` and one marker per row (dictionary
    DICT_4X4_1000). Raises :class:`PatternError` naming the file and entry;
    warns (:class:`PatternWarning`) about markers closer than one module.
    """
    path = Path(path)
    try:
        text = read_text(path, PatternError)
    except OSError as exc:
        raise PatternError(f"{path}: cannot read pattern file: {exc.strerror}") from None
    dictionary = "DICT_4X4_1000"
    if path.suffix.lower() == ".csv":
        reader = csv.DictReader(text.splitlines())
        header = reader.fieldnames or []
        repeated = sorted({h for h in header if header.count(h) > 1})
        if repeated:
            raise PatternError(f"{path}: line 1: column(s) {repeated} given twice in the header")
        rows: Any = list(reader)
    else:
        try:
            data = load_json(text) if path.suffix.lower() == ".json" else load_yaml(text)
        except (json.JSONDecodeError, yaml.YAMLError) as exc:
            raise PatternError(f"{path}: not valid {path.suffix[1:].upper() or 'YAML'}: {exc}") \
                from None
        if not isinstance(data, dict) or "markers" not in data:
            raise PatternError(f"{path}: expected a mapping with a 'markers' list")
        unknown = set(data) - {"dictionary", "markers"}
        if unknown:
            raise PatternError(f"{path}: unknown key(s) {sorted(unknown)}")
        dictionary = data.get("dictionary", dictionary)
        rows = data["markers"]
        if not isinstance(rows, list):
            raise PatternError(f"{path}: 'markers' must be a list")
    markers = _markers_from_rows(rows, str(path))
    try:
        pattern = Pattern(markers=tuple(markers), dictionary=dictionary)
    except PatternError as exc:
        raise PatternError(f"{path}: {exc}") from None
    for id_a, id_b, gap, module in pattern.narrow_gaps():
        warnings.warn(PatternWarning(
            f"{path}: markers {id_a} and {id_b} are {gap * 1000:.2f} mm apart, under one "
            f"module ({module * 1000:.2f} mm) of the smaller: they merge in the image from "
            f"a lower height than their size allows"), stacklevel=2)
    return pattern


# --- print-ready sheet -------------------------------------------------------

_MM = 1e-3
_INCH_M = 0.0254
_PT_M = _INCH_M / 72.0
_CAPTION_PT = 7.0
_LINE_M = 1.45 * _CAPTION_PT * _PT_M
_MIN_CONTENT_WIDTH_M = 0.135  # room for the 10 cm scale bar and the caption lines
_GAP_BELOW_M = 8 * _MM        # white between the lowest marker and the scale bar
_CROSS_CLEARANCE_M = 3 * _MM  # the red axes stop this far from any marker
_CROSS_WIDTH_M = 0.3 * _MM
_SCALE_BAR_M = 0.1


def sheet_paths(base: str | Path) -> tuple[Path, Path]:
    """The PDF and PNG paths a sheet saved as ``base`` is written to: ``base.pdf`` and
    ``base.png``, a ``.pdf`` or ``.png`` suffix of ``base`` (any case) replaced, any other
    kept (``sheet.v2`` -> ``sheet.v2.pdf``)."""
    base = Path(base)
    if base.suffix.lower() in (".pdf", ".png"):
        base = base.with_suffix("")
    return base.with_name(base.name + ".pdf"), base.with_name(base.name + ".png")


@dataclass(frozen=True, eq=False)
class PrintSheet:
    """A print-ready page of a pattern at true scale (see :func:`print_sheet`).

    figure : a matplotlib Figure of exactly ``width_m`` x ``height_m``; its one
        axes spans the whole page with data coordinates in metres of ``p``.
    extent_m : ``(x_min, y_min, x_max, y_max)`` of the page in ``p`` (m).
    dpi : resolution of the PNG; the page is a whole number of pixels at it,
        and pixel ``(u, v)`` has its centre at ``x = x_min + (u + 0.5) * 0.0254 / dpi``,
        ``y = y_max - (v + 0.5) * 0.0254 / dpi`` (the convention of :meth:`Pattern.render`).
    """

    figure: Figure
    extent_m: tuple[float, float, float, float]
    dpi: int
    #: Draws the sheet's content (markers, red axes, scale bar, caption) onto any matplotlib
    #: axes whose data coordinates are metres of ``p`` (:func:`tile_sheet` uses it).
    draw_content: Callable[[Any], None] | None = None
    #: Rectangles ``(x_min, y_min, x_max, y_max)`` in ``p`` (m) that carry ink: each marker
    #: and the scale bar and caption band (where an alignment cross must not go).
    ink_m: tuple[tuple[float, float, float, float], ...] = ()

    @property
    def width_m(self) -> float:
        return self.extent_m[2] - self.extent_m[0]

    @property
    def height_m(self) -> float:
        return self.extent_m[3] - self.extent_m[1]

    @property
    def size_px(self) -> tuple[int, int]:
        """``(width, height)`` of the PNG in pixels."""
        return (round(self.width_m / _INCH_M * self.dpi),
                round(self.height_m / _INCH_M * self.dpi))

    def save(self, base: str | Path) -> tuple[Path, Path]:
        """Write ``base.pdf`` (vector, page = physical size) and ``base.png`` (at
        ``dpi``, with the DPI in its metadata), named by :func:`sheet_paths`.
        Returns both paths."""
        pdf_path, png_path = sheet_paths(base)
        self.figure.savefig(pdf_path, format="pdf", metadata={"Creator": "perch pattern"})
        self.figure.savefig(png_path, format="png", dpi=self.dpi)
        return pdf_path, png_path


def _free_segments(lo: float, hi: float, blocked: Iterable[tuple[float, float]],
                   ) -> list[tuple[float, float]]:
    """Parts of the interval ``[lo, hi]`` outside every ``blocked`` interval."""
    segments = [(lo, hi)]
    for b_lo, b_hi in blocked:
        segments = [piece for a, b in segments
                    for piece in ((a, min(b, b_lo)), (max(a, b_hi), b)) if piece[1] > piece[0]]
    return segments


_MIN_SEGMENT_M = 2 * _MM  # shorter pieces of the red axes are left out (they read as dirt)


def _marker_path(marker: Marker, dictionary: cv2.aruco.Dictionary, cells: int) -> Any:
    """One matplotlib Path holding every black cell of a marker (one fill, no seams)."""
    from matplotlib.path import Path as MplPath

    bits = cv2.aruco.generateImageMarker(dictionary, marker.marker_id, cells, borderBits=1)
    cell_m = marker.side_m / cells
    left, top = marker.x_m - marker.side_m / 2, marker.y_m + marker.side_m / 2
    vertices: list[tuple[float, float]] = []
    codes: list[Any] = []
    for row, col in zip(*np.nonzero(bits == 0), strict=True):
        xa, xb = left + col * cell_m, left + (col + 1) * cell_m
        ya, yb = top - (row + 1) * cell_m, top - row * cell_m  # image rows go down, +y up
        vertices += [(xa, ya), (xb, ya), (xb, yb), (xa, yb), (xa, ya)]
        codes += [MplPath.MOVETO, MplPath.LINETO, MplPath.LINETO, MplPath.LINETO,
                  MplPath.CLOSEPOLY]
    return MplPath(vertices, codes)


def print_sheet(pattern: Pattern, dpi: int = 300, margin_m: float = 0.01) -> PrintSheet:
    """Lay out a pattern for printing at true scale.

    The page holds the markers (vector squares drawn from the dictionary's
    bits) with a white ``margin_m`` around them, the pattern's x and y axes in
    thin red lines that cross at its origin (stopping 3 mm short of every
    marker, so they never touch a marker's outline or bits and cannot break
    its detection), a 10 cm scale bar with 1 cm ticks and a caption
    (dictionary, each marker's id, side and centre, "print at 100 %").
    The page is rounded up to whole pixels at ``dpi``.
    """
    whole_number("dpi", dpi, minimum=10, maximum=2400)
    if not (math.isfinite(margin_m) and 0.0 <= margin_m <= 1.0):
        raise ValueError(f"margin_m must be from 0 to 1 m, got {margin_m!r}")
    from matplotlib.figure import Figure
    from matplotlib.patches import PathPatch

    dpi = int(dpi)
    bx0, by0, bx1, by1 = pattern.bounds_m()  # the page covers the markers, not the origin
    origin_shown = bx0 - margin_m <= 0.0 <= bx1 + margin_m and by0 <= 0.0 <= by1 + margin_m
    inset = max(margin_m, 5 * _MM)
    lines = [
        f"perch marker pattern: {pattern.dictionary}, {len(pattern.markers)} markers "
        f"(sizes are the outer black squares)",
        *(f"id {m.marker_id}: side {m.side_m / _MM:.2f} mm, centre x {m.x_m / _MM:+.2f} mm, "
          f"y {m.y_m / _MM:+.2f} mm" for m in pattern.markers),
        "Red lines: the pattern's x (right) and y (up) axes, crossing at its origin."
        if origin_shown else
        "The pattern's origin is off this page; the centres above are relative to it.",
        "Mount with +y towards the ground robot's front.",
        "Print at 100 % (no 'fit to page') and check the scale bar is 10 cm long.",
    ]
    content_w = bx1 - bx0
    extra_w = max(0.0, _MIN_CONTENT_WIDTH_M - content_w)
    x0 = bx0 - margin_m - extra_w / 2
    y1 = by1 + margin_m
    band_top = by0 - _GAP_BELOW_M
    bar_y0 = band_top - 10 * _MM
    caption_top = bar_y0 - 4 * _MM
    y0 = caption_top - len(lines) * _LINE_M - inset
    px_m = _INCH_M / dpi
    width_px = math.ceil((bx1 + margin_m + extra_w / 2 - x0) / px_m - 1e-9)
    height_px = math.ceil((y1 - y0) / px_m - 1e-9)
    x1, y0 = x0 + width_px * px_m, y1 - height_px * px_m
    # matplotlib truncates the canvas size to whole pixels: nudge up by far less than a pixel.
    figure = Figure(figsize=((width_px + 1e-6) / dpi, (height_px + 1e-6) / dpi), dpi=dpi,
                    facecolor="white")
    ax = figure.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_axis_off()

    dictionary = pattern.aruco_dictionary()
    cells = pattern.marker_bits + 2

    def draw_content(target: Any) -> None:
        for m in pattern.markers:
            target.add_patch(PathPatch(_marker_path(m, dictionary, cells), facecolor="black",
                                       edgecolor="none", linewidth=0.0, snap=False))
        # Red axes through the origin, interrupted around the markers.
        if origin_shown:
            _draw_axes(target, pattern, (x0, y0, x1, y1), by0, margin_m)
        _draw_scale_and_caption(target, x0 + inset, bar_y0, caption_top, lines)

    draw_content(ax)
    ink = (*((m.x_m - m.side_m / 2, m.y_m - m.side_m / 2, m.x_m + m.side_m / 2,
              m.y_m + m.side_m / 2) for m in pattern.markers), (x0, y0, x1, band_top))
    return PrintSheet(figure=figure, extent_m=(x0, y0, x1, y1), dpi=dpi,
                      draw_content=draw_content, ink_m=ink)


def _draw_axes(ax: Any, pattern: Pattern, extent_m: tuple[float, float, float, float],
               by0: float, margin_m: float) -> None:
    """The pattern's red x and y axes through its origin, stopping short of every marker."""
    x0, _, x1, y1 = extent_m
    c = _CROSS_CLEARANCE_M
    grown = [(m.x_m - m.side_m / 2 - c, m.y_m - m.side_m / 2 - c,
              m.x_m + m.side_m / 2 + c, m.y_m + m.side_m / 2 + c) for m in pattern.markers]
    edge = min(2 * _MM, margin_m / 2)
    red: dict[str, Any] = {"color": (0.85, 0.0, 0.0), "linewidth": _CROSS_WIDTH_M / _PT_M,
                           "solid_capstyle": "butt"}
    for a, b in _free_segments(x0 + edge, x1 - edge,
                               [(g[0], g[2]) for g in grown if g[1] < 0.0 < g[3]]):
        if b - a >= _MIN_SEGMENT_M:
            ax.plot([a, b], [0.0, 0.0], **red)
    for a, b in _free_segments(by0 - _GAP_BELOW_M / 2, y1 - edge,
                               [(g[1], g[3]) for g in grown if g[0] < 0.0 < g[2]]):
        if b - a >= _MIN_SEGMENT_M:
            ax.plot([0.0, 0.0], [a, b], **red)
    if margin_m >= 8 * _MM:
        label: dict[str, Any] = {"color": red["color"], "fontsize": _CAPTION_PT}
        ax.text(x1 - edge, 0.5 * _MM, "+x", ha="right", va="bottom", **label)
        ax.text(0.8 * _MM, y1 - edge, "+y", ha="left", va="top", **label)


def _draw_scale_and_caption(ax: Any, sx0: float, bar_y0: float, caption_top: float,
                            lines: list[str]) -> None:
    """Scale bar: 10 cm, ticks every centimetre, longer at 0, 5 and 10 cm; the caption."""
    from matplotlib.patches import Rectangle

    ax.add_patch(Rectangle((sx0, bar_y0), _SCALE_BAR_M, 1.5 * _MM, facecolor="black",
                           edgecolor="none", snap=False))
    for k in range(11):
        tick_x = sx0 + k * _SCALE_BAR_M / 10
        tick_h = (3.0 if k % 5 == 0 else 1.5) * _MM
        ax.add_patch(Rectangle((tick_x - 0.1 * _MM, bar_y0 + 1.5 * _MM), 0.2 * _MM, tick_h,
                               facecolor="black", edgecolor="none", snap=False))
    for k, text in ((0, "0"), (5, "5"), (10, "10 cm")):
        ax.text(sx0 + k * _SCALE_BAR_M / 10, bar_y0 + 5 * _MM, text, ha="center", va="bottom",
                fontsize=_CAPTION_PT)
    for n, text in enumerate(lines):
        ax.text(sx0, caption_top - n * _LINE_M, text, ha="left", va="top",
                fontsize=_CAPTION_PT)


# --- the sheet tiled over ordinary paper --------------------------------------

#: Paper sizes, ``(width, height)`` in metres, portrait (ISO 216 and US Letter).
PAPER_SIZES_M: dict[str, tuple[float, float]] = {
    "a4": (0.210, 0.297),
    "letter": (0.2159, 0.2794),
    "a3": (0.297, 0.420),
}
_PRINTER_MARGIN_M = 7 * _MM   # left unprinted on every page edge (most printers need ~5 mm)
_FOOTER_M = 12 * _MM          # band under the tile: page label and the 10 cm scale bar
_FRAME_M = 13 * _MM           # blank band tiled around the sheet: every seam ends in white
_CROSS_ARM_M = 4 * _MM        # an alignment cross is 8 mm across, with a 2.5 mm circle
_CROSS_CIRCLE_M = 2.5 * _MM
_CROSS_WIDTH_M = 0.25 * _MM
_CROSS_COLOR = (0.0, 0.2, 0.9)
_CROSS_STEP_M = 1 * _MM       # candidate cross positions along a seam
_MIN_OVERLAP_M = 2 * (_CROSS_ARM_M + _MM)
_MAX_OVERLAP_M = 50 * _MM


@dataclass(frozen=True, eq=False)
class Tile:
    """One page of a :class:`TiledSheet`.

    row, col : 0-based place in the grid, row 0 at the top, col 0 at the left (the page
        label says ``row row + 1, col col + 1``).
    window_m : ``(x_min, y_min, x_max, y_max)`` in ``p`` (m): the part of the sheet the
        page shows at true scale, in its content box.
    crosses_m : alignment cross centres ``(x, y)`` in ``p`` (m) drawn on this page; each
        is also on the neighbour it aligns with, centred on the seam's cut line.
    figure : the page, exactly the paper's size.
    """

    row: int
    col: int
    window_m: tuple[float, float, float, float]
    crosses_m: tuple[tuple[float, float], ...]
    figure: Figure


@dataclass(frozen=True, eq=False)
class TiledSheet:
    """A :class:`PrintSheet` tiled over pages of ordinary paper (see :func:`tile_sheet`).

    page_size_m : ``(width, height)`` of every page (m), in the orientation used.
    content_box_m : ``(left, bottom, width, height)`` on the page (m from its lower-left
        corner) where each tile's window is drawn at true scale; the same on every page.
    overlap_m : the strip of the sheet two neighbouring pages both show (m); the cut line
        runs down its middle, through the alignment crosses.
    """

    sheet: PrintSheet
    paper: str
    page_size_m: tuple[float, float]
    content_box_m: tuple[float, float, float, float]
    overlap_m: float
    rows: int
    cols: int
    tiles: tuple[Tile, ...]
    guide: Figure

    @property
    def page_count(self) -> int:
        """Pages in the PDF: the assembly guide, then the tiles row by row."""
        return 1 + len(self.tiles)

    def save(self, path: str | Path) -> Path:
        """Write the guide and the tiles, one page each, to the PDF ``path``."""
        from matplotlib.backends.backend_pdf import PdfPages

        path = Path(path)
        with PdfPages(path, metadata={"Creator": "perch pattern"}) as pdf:
            for figure in (self.guide, *(tile.figure for tile in self.tiles)):
                pdf.savefig(figure)
        return path


def _grid(length_m: float, window_m: float, overlap_m: float) -> int:
    """How many windows of ``window_m``, overlapping by ``overlap_m``, cover ``length_m``."""
    if length_m <= window_m:
        return 1
    return math.ceil((length_m - overlap_m) / (window_m - overlap_m) - 1e-9)


def _clear(x: float, y: float, ink: Sequence[tuple[float, float, float, float]]) -> bool:
    """True when a cross centred at ``(x, y)`` keeps 3 mm from every ink rectangle."""
    r = _CROSS_ARM_M + _CROSS_CLEARANCE_M
    return all(x + r <= a or x - r >= c or y + r <= b or y - r >= d for a, b, c, d in ink)


def _seam_crosses(along: tuple[float, float], at: float, vertical: bool,
                  ink: Sequence[tuple[float, float, float, float]]) -> list[tuple[float, float]]:
    """The two clear cross centres farthest apart on a seam's cut line (``x = at`` for a
    vertical seam, ``y = at`` for a horizontal one) between ``along`` (m), fully on both
    pages; one if only one spot is clear, none if none is."""
    lo, hi = along[0] + _CROSS_ARM_M + _MM, along[1] - _CROSS_ARM_M - _MM
    steps = max(0, math.floor((hi - lo) / _CROSS_STEP_M))
    points = [(at, lo + k * _CROSS_STEP_M) if vertical else (lo + k * _CROSS_STEP_M, at)
              for k in range(steps + 1)]
    clear = [pt for pt in points if _clear(pt[0], pt[1], ink)]
    return clear[:1] + clear[-1:] if len(clear) > 1 else clear


def tile_sheet(sheet: PrintSheet, paper: str, overlap_m: float = 0.015) -> TiledSheet:
    """Tile a print sheet over pages of ``paper`` (``a4``, ``letter``, ``a3``) at true scale.

    The sheet, with a 13 mm blank frame around it, is cut into a grid of windows that
    overlap their neighbours by ``overlap_m``; the orientation giving fewer pages is used
    (portrait on a tie). Each page shows its window in a content box 7 mm inside the paper
    edge, blue alignment crosses on the middle line of every overlap it shares (the cut
    line: cut the right or lower page along it and lay it on its neighbour, crosses on
    crosses), cut ticks in the paper margin at the ends of those lines, and in a footer
    its label ``row r, col c`` and a 10 cm scale bar. The first page is an assembly guide:
    an overview of the tiles on the sheet and the steps. Crosses sit only where the sheet
    is white (3 mm from every marker and from the caption); a seam inside one big marker
    gets none (its pages are aligned by their other seams and the marker's edges). Raises
    ``ValueError`` for an unknown paper, an overlap outside 10 to 50 mm, a sheet without
    its content drawer, or a page left with no white spot for a cross (naming it).
    """
    if paper not in PAPER_SIZES_M:
        raise ValueError(f"paper must be one of {', '.join(PAPER_SIZES_M)}, got {paper!r}")
    if not (math.isfinite(overlap_m) and _MIN_OVERLAP_M <= overlap_m <= _MAX_OVERLAP_M):
        raise ValueError(f"overlap must be from {_MIN_OVERLAP_M / _MM:.0f} to "
                         f"{_MAX_OVERLAP_M / _MM:.0f} mm, got {overlap_m / _MM:g} mm")
    if sheet.draw_content is None:
        raise ValueError("the sheet has no content drawer; make it with print_sheet()")
    sx0, sy0, sx1, sy1 = sheet.extent_m
    cx0, cy0, cx1, cy1 = sx0 - _FRAME_M, sy0 - _FRAME_M, sx1 + _FRAME_M, sy1 + _FRAME_M
    width, height = PAPER_SIZES_M[paper]
    layouts = []
    for page_w, page_h in ((width, height), (height, width)):
        box_w = page_w - 2 * _PRINTER_MARGIN_M
        box_h = page_h - 2 * _PRINTER_MARGIN_M - _FOOTER_M
        cols, rows = _grid(cx1 - cx0, box_w, overlap_m), _grid(cy1 - cy0, box_h, overlap_m)
        layouts.append((rows * cols, (page_w, page_h), box_w, box_h, rows, cols))
    _, (page_w, page_h), box_w, box_h, rows, cols = min(layouts, key=lambda item: item[0])
    step_x, step_y = box_w - overlap_m, box_h - overlap_m
    left = cx0 - (cols * box_w - (cols - 1) * overlap_m - (cx1 - cx0)) / 2
    top = cy1 + (rows * box_h - (rows - 1) * overlap_m - (cy1 - cy0)) / 2
    windows = {(r, c): (left + c * step_x, top - r * step_y - box_h,
                        left + c * step_x + box_w, top - r * step_y)
               for r in range(rows) for c in range(cols)}
    crosses: dict[tuple[int, int], list[tuple[float, float]]] = {key: [] for key in windows}
    for (r, c), (wx0, wy0, wx1, wy1) in windows.items():
        for neighbour, vertical in (((r, c + 1), True), ((r + 1, c), False)):
            if neighbour not in windows:
                continue
            at = wx1 - overlap_m / 2 if vertical else wy0 + overlap_m / 2
            # A seam with no white spot (inside one big marker) is aligned on the marker's
            # edges; the pages' other seams, which end in the frame, carry their crosses.
            found = _seam_crosses((wy0, wy1) if vertical else (wx0, wx1), at, vertical,
                                  sheet.ink_m)
            crosses[(r, c)] += found
            crosses[neighbour] += found
    if len(windows) > 1:
        for (r, c), found in sorted(crosses.items()):
            if not found:
                raise ValueError(f"no white spot for an alignment cross on the page of row "
                                 f"{r + 1}, col {c + 1}; use a larger paper")
    content_box = (_PRINTER_MARGIN_M, _PRINTER_MARGIN_M + _FOOTER_M, box_w, box_h)
    tiles = []
    for (r, c), window in windows.items():
        detail = (f"{rows} x {cols} pages of {_paper_name(paper)}, overlap "
                  f"{overlap_m / _MM:g} mm; page {2 + r * cols + c} of {rows * cols + 1}")
        figure = _tile_page(sheet, (page_w, page_h), content_box, window, crosses[(r, c)],
                            overlap_m, f"row {r + 1}, col {c + 1}", detail,
                            (c > 0, c < cols - 1, r > 0, r < rows - 1))
        tiles.append(Tile(r, c, window, tuple(crosses[(r, c)]), figure))
    guide = _guide_page(sheet, (width, height), paper, windows, rows, cols, overlap_m)
    return TiledSheet(sheet=sheet, paper=paper, page_size_m=(page_w, page_h),
                      content_box_m=content_box, overlap_m=overlap_m, rows=rows, cols=cols,
                      tiles=tuple(tiles), guide=guide)


def _paper_name(paper: str) -> str:
    return "Letter" if paper == "letter" else paper.upper()


def _page_figure(page_m: tuple[float, float]) -> tuple[Figure, Any]:
    """A blank page of ``page_m`` with one axes over all of it in metres from its
    lower-left corner."""
    from matplotlib.figure import Figure

    figure = Figure(figsize=(page_m[0] / _INCH_M, page_m[1] / _INCH_M), facecolor="white")
    ax = figure.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0.0, page_m[0])
    ax.set_ylim(0.0, page_m[1])
    ax.set_axis_off()
    return figure, ax


def _draw_cross(ax: Any, x: float, y: float) -> None:
    from matplotlib.patches import Circle

    style: dict[str, Any] = {"color": _CROSS_COLOR, "linewidth": _CROSS_WIDTH_M / _PT_M,
                             "solid_capstyle": "butt"}
    ax.plot([x - _CROSS_ARM_M, x + _CROSS_ARM_M], [y, y], **style)
    ax.plot([x, x], [y - _CROSS_ARM_M, y + _CROSS_ARM_M], **style)
    ax.add_patch(Circle((x, y), _CROSS_CIRCLE_M, fill=False, edgecolor=_CROSS_COLOR,
                        linewidth=_CROSS_WIDTH_M / _PT_M))


def _tile_page(sheet: PrintSheet, page_m: tuple[float, float],
               box: tuple[float, float, float, float],
               window: tuple[float, float, float, float], crosses: Sequence[tuple[float, float]],
               overlap_m: float, label: str, detail: str,
               seams: tuple[bool, bool, bool, bool]) -> Figure:
    """One tile page: the window at true scale, its crosses, cut ticks at the seams it
    shares (``seams``: left, right, top, bottom) and the footer."""
    assert sheet.draw_content is not None
    figure, page = _page_figure(page_m)
    bx, by, bw, bh = box
    ax = figure.add_axes((bx / page_m[0], by / page_m[1], bw / page_m[0], bh / page_m[1]))
    ax.set_xlim(window[0], window[2])
    ax.set_ylim(window[1], window[3])
    ax.set_axis_off()
    sheet.draw_content(ax)
    for text in ax.texts:
        text.set_clip_on(True)  # the caption stops at the window edge, as the markers do
    for x, y in crosses:
        _draw_cross(ax, x, y)
    # Cut ticks in the paper margin at both ends of every cut line this page shares.
    tick: dict[str, Any] = {"color": "0.35", "linewidth": _CROSS_WIDTH_M / _PT_M}
    gap = 1 * _MM
    left, right, top, bottom = seams
    for x_m in [bx + overlap_m / 2] * left + [bx + bw - overlap_m / 2] * right:
        page.plot([x_m, x_m], [by + bh + gap, page_m[1] - gap], **tick)
        page.plot([x_m, x_m], [by - gap, by - 3 * _MM], **tick)
    for y_m in [by + bh - overlap_m / 2] * top + [by + overlap_m / 2] * bottom:
        page.plot([gap, bx - gap], [y_m, y_m], **tick)
        page.plot([bx + bw + gap, page_m[0] - gap], [y_m, y_m], **tick)
    cuts = [side for side, cut in (("left", left), ("top", top)) if cut]
    how = (f"Cut along the {' and '.join(cuts)} tick line{'s' if len(cuts) > 1 else ''} and "
           f"lay this page on the page{'s' if len(cuts) > 1 else ''} it overlaps, crosses on "
           f"crosses." if cuts else "The first page: the others are laid on it.")
    text_x = bx + _SCALE_BAR_M + 8 * _MM
    columns = max(20, int((bx + bw - text_x) / (1.1 * _MM)))
    _draw_scale_and_caption(page, bx, _PRINTER_MARGIN_M + 1.5 * _MM,
                            _PRINTER_MARGIN_M + 1.5 * _MM, [])
    page.text(text_x, _PRINTER_MARGIN_M + 6.5 * _MM, label, fontsize=10, weight="bold",
              va="bottom")
    page.text(text_x, _PRINTER_MARGIN_M + 6 * _MM,
              "\n".join(textwrap.wrap(f"{detail}. {how}", columns)), fontsize=6, va="top",
              linespacing=1.3)
    return figure


def _guide_page(sheet: PrintSheet, page_m: tuple[float, float], paper: str,
                windows: dict[tuple[int, int], tuple[float, float, float, float]],
                rows: int, cols: int, overlap_m: float) -> Figure:
    """The assembly guide: the tiles over a small picture of the sheet, and the steps."""
    from matplotlib.patches import Rectangle

    assert sheet.draw_content is not None
    figure, page = _page_figure(page_m)
    margin = 15 * _MM
    x0 = min(w[0] for w in windows.values())
    y0 = min(w[1] for w in windows.values())
    x1 = max(w[2] for w in windows.values())
    y1 = max(w[3] for w in windows.values())
    area_w, area_h = page_m[0] - 2 * margin, page_m[1] * 0.6
    scale = min(area_w / (x1 - x0), area_h / (y1 - y0))
    ow, oh = (x1 - x0) * scale, (y1 - y0) * scale
    ox, oy = (page_m[0] - ow) / 2, page_m[1] - margin - 18 * _MM - oh
    ax = figure.add_axes((ox / page_m[0], oy / page_m[1], ow / page_m[0], oh / page_m[1]))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_axis_off()
    sheet.draw_content(ax)
    for text in list(ax.texts):
        text.remove()  # the caption is for the full-size sheet
    sx0, sy0, sx1, sy1 = sheet.extent_m
    ax.add_patch(Rectangle((sx0, sy0), sx1 - sx0, sy1 - sy0, fill=False, edgecolor="0.6",
                           linewidth=0.5))
    for (r, c), (wx0, wy0, wx1, wy1) in sorted(windows.items()):
        colour = ("tab:blue", "tab:orange", "tab:green", "tab:red")[(r + c) % 2 + 2 * (r % 2)]
        ax.add_patch(Rectangle((wx0, wy0), wx1 - wx0, wy1 - wy0, fill=False,
                               edgecolor=colour, linewidth=1.2, linestyle="--"))
        ax.text((wx0 + wx1) / 2, (wy0 + wy1) / 2, f"row {r + 1}, col {c + 1}", color=colour,
                ha="center", va="center", fontsize=11, weight="bold",
                bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8})
    name = _paper_name(paper)
    page.text(margin, page_m[1] - margin,
              f"perch marker pattern: assembly guide ({rows} x {cols} pages of {name})",
              fontsize=13, weight="bold", va="top")
    page.text(margin, page_m[1] - margin - 7 * _MM,
              f"Sheet {(sx1 - sx0) / _MM:.1f} x {(sy1 - sy0) / _MM:.1f} mm at true scale; "
              f"neighbouring pages overlap by {overlap_m / _MM:g} mm.", fontsize=9, va="top")
    steps = [
        f"1. Print pages 2 to {rows * cols + 1} at 100 % (\"actual size\", no \"fit to "
        f"page\"). On every page",
        "   the scale bar must measure 10 cm; if it does not, fix the printer setting first.",
        "2. Lay the pages out as above. Start with row 1, col 1.",
        "3. Each other page has cut ticks in its margin: cut it along the line joining the",
        "   ticks on its left side (col > 1) and top side (row > 1). The line runs through",
        "   the centres of the blue crosses.",
        "4. Lay the cut page on its left and upper neighbours so that each half cross",
        "   completes the cross beneath it; tape it from the back.",
        "5. Glue the sheet flat on the platform, +y (red axis) towards the robot's front,",
        "   and measure one marker: its side must be as the caption says.",
    ]
    page.text(margin, oy - 10 * _MM, "\n".join(steps), fontsize=9, va="top",
              linespacing=1.5, family="monospace")
    return figure
