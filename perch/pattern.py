"""The ArUco marker pattern on the landing platform.

The pattern frame ``p`` has its origin at the pattern's red cross, x and y in
the platform plane, z up out of it; pattern +y is the ground robot's forward
direction. Each marker ``i`` is a square of side ``side_m`` (the outer black
square) centred at ``(x_m, y_m, 0)`` in ``p`` with axes parallel to ``p``
(ArUco: x right, y up on the printed marker). The paper's pattern (Table 1)
is :data:`PAPER_PATTERN`.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

__all__ = [
    "DICTIONARIES",
    "PAPER_PATTERN",
    "Marker",
    "Pattern",
    "PatternError",
    "load_pattern",
]


class PatternError(ValueError):
    """A pattern description is invalid; the message names the offending entry."""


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
            cell_img = cv2.aruco.generateImageMarker(dictionary, m.marker_id, cells, borderBits=1)
            resized = cv2.resize(cell_img, (u1 - u0, v1 - v0), interpolation=cv2.INTER_NEAREST)
            cu0, cv0 = max(u0, 0), max(v0, 0)
            cu1, cv1 = min(u1, width), min(v1, height)
            if cu1 > cu0 and cv1 > cv0:
                image[cv0:cv1, cu0:cu1] = resized[cv0 - v0:cv1 - v0, cu0 - u0:cu1 - u0]
        return image, (x0, y0, x1, y1)


def _validate(markers: Sequence[Marker], dictionary: str) -> None:
    if dictionary not in DICTIONARIES:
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
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise PatternError(f"{where}: {name} must be a finite number, got {value!r}")
        if m.side_m <= 0:
            raise PatternError(f"{where}: side_m must be positive, got {m.side_m!r}")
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
    DICT_4X4_1000). Raises :class:`PatternError` naming the file and entry.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise PatternError(f"{path}: cannot read pattern file: {exc.strerror}") from None
    dictionary = "DICT_4X4_1000"
    if path.suffix.lower() == ".csv":
        rows: Any = list(csv.DictReader(text.splitlines()))
    else:
        try:
            data = json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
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
        return Pattern(markers=tuple(markers), dictionary=dictionary)
    except PatternError as exc:
        raise PatternError(f"{path}: {exc}") from None
