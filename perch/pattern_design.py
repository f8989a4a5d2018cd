"""Designing k marker patterns that cannot be confused (issue 16): ``perch pattern --design``.

Each pattern is the pattern file format :func:`perch.pattern.load_pattern` reads; the k
patterns share one layout and differ in their marker ids.

Ids. The ids of all k patterns together are disjoint and every two of them are at least
``min_hamming`` bits apart, the distance ArUco uses to tell markers: the number of inner
bits that differ, minimised over the four rotations of one marker (OpenCV's dictionary
bytes, ``cv2.aruco.Dictionary.getBitsFromByteList``). They are chosen farthest first:
each next id is the one farthest from those chosen (ties: the lowest id), so the
smallest distance is as large as the dictionary allows for this many ids, not just the
one asked for.

Layout. The markers spiral out from the smallest (a square spiral, each marker as long
as the side of the markers placed before it, to the right, above, left, below, ...), with
one white gap ``g`` between neighbours; the spiral is centred on the platform (the
pattern origin, where the UAV lands) and scaled to fill it less an edge margin.

The gap rule (why ``g``). Two markers merge into one black blob, and neither is
detected, when the white gap between them is under about one pixel in the image: the
gap is then a gray line that the adaptive threshold turns black (motion blur of a pixel
or two does the same sooner). Table 1's 2.95 mm between markers 55 and 168 is one pixel
of the paper's camera (f = 617 px) at 617 * 0.00295 / 1 = 1.82 m, the "merge above ~1.9
m" of the issue; rendered with 1.5 px of motion blur the two are lost from 1.8-2.0 m up,
while their size alone would allow about 3 m. A designed gap is at least
``gap_px`` (default 2) pixels at the highest altitude asked for, so no two markers merge
below it even with that blur, and at least one module (bit cell) of the smaller
marker, so :func:`~perch.pattern.load_pattern` does not warn.

Sizing. The largest marker must show a module of at least :data:`MIN_MODULE_PX` pixels
at the highest altitude (Table 1's 207 mm marker is still detected at 12 m with 1.8 px
modules); the smallest must lie, corners and all, within the part of the image the
camera sees around the origin at the lowest altitude, whatever the UAV's heading.
A request that cannot meet both on the platform is refused, naming what to change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from perch.camera import CameraModel
from perch.errors import PerchError
from perch.pattern import DICTIONARIES, Marker, Pattern

__all__ = [
    "MERGE_GAP_PX",
    "MIN_MODULE_PX",
    "DesignRequest",
    "PatternDesign",
    "PatternDesignError",
    "design_patterns",
    "hamming_distance",
    "merge_altitude_m",
    "min_gap_m",
    "mission_heights_m",
    "mission_heights_problem",
    "view_height_m",
    "write_pattern",
]

#: Below this white gap in the image (pixels), two markers merge into one blob.
MERGE_GAP_PX = 1.0
#: The smallest module (bit cell) in the image that ArUco decodes reliably, pixels.
MIN_MODULE_PX = 1.75
#: Resolution of the designed sizes and positions, m (0.1 mm: what a print keeps).
_UNIT_M = 1e-4


class PatternDesignError(PerchError, ValueError):
    """A pattern design request that cannot be met; the message names the option."""


@dataclass(frozen=True)
class DesignRequest:
    """What to design.

    count : number of patterns (one per robot), >= 1.
    min_altitude_m, max_altitude_m : heights above the platform (m) between which a
        pattern must give a pose: the lowest the UAV flies with the markers seen (the
        smallest marker whole in view), the highest it follows from.
    platform_m : ``(x, y)`` size of the landing platform (m), pattern +y forward.
    markers : markers per pattern, >= 1.
    dictionary : the ArUco dictionary (:data:`perch.pattern.DICTIONARIES`).
    min_hamming : the smallest distance (bits) allowed between any two ids of all patterns.
    gap_px : the smallest white gap between markers in the image at ``max_altitude_m``.
    edge_m : white border kept free on the platform's edges (m).
    """

    count: int
    min_altitude_m: float = 0.5
    max_altitude_m: float = 6.0
    platform_m: tuple[float, float] = (0.50, 0.56)
    markers: int = 4
    dictionary: str = "DICT_4X4_1000"
    min_hamming: int = 3
    gap_px: float = 2.0
    edge_m: float = 0.01

    def __post_init__(self) -> None:
        for name in ("count", "markers", "min_hamming"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise PatternDesignError(f"{name} must be a whole number >= 1, got {value!r}")
        for name in ("min_altitude_m", "max_altitude_m", "gap_px"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise PatternDesignError(f"{name} must be a positive number, got {value!r}")
        if self.min_altitude_m >= self.max_altitude_m:
            raise PatternDesignError(f"min_altitude_m {self.min_altitude_m:g} must be under "
                                     f"max_altitude_m {self.max_altitude_m:g}")
        size = tuple(self.platform_m)
        if len(size) != 2 or not all(isinstance(v, int | float) and math.isfinite(v)
                                     and 0 < v <= 4.0 for v in size):
            raise PatternDesignError(f"platform_m must be two sizes from 0 to 4 m, "
                                     f"got {self.platform_m!r}")
        if not (math.isfinite(self.edge_m) and 0 <= self.edge_m < min(size) / 2):
            raise PatternDesignError(f"edge_m must be from 0 to half the platform, "
                                     f"got {self.edge_m!r}")
        if self.dictionary not in DICTIONARIES:
            raise PatternDesignError(f"unknown ArUco dictionary {self.dictionary!r}; use one "
                                     f"of {', '.join(DICTIONARIES)}")
        bits = int(self.dictionary.split("_")[1][0])
        if self.min_hamming > bits * bits:
            raise PatternDesignError(f"min_hamming {self.min_hamming} exceeds the "
                                     f"{bits * bits} bits of a {self.dictionary} marker")


@dataclass(frozen=True)
class PatternDesign:
    """The designed patterns and the figures they were designed to.

    patterns : one per robot, same layout, disjoint ids.
    min_hamming : the smallest distance (bits) between any two ids of all patterns.
    gap_m : the smallest white gap between two markers (m).
    merge_altitude_m : the height above which the closest two markers merge
        (:func:`merge_altitude_m`), m.
    """

    patterns: tuple[Pattern, ...]
    min_hamming: int
    gap_m: float
    merge_altitude_m: float


@cache
def _rotated_bits(dictionary: str) -> NDArray[np.bool_]:
    """Inner bits of every id of ``dictionary`` in its four rotations, shape (n, 4, bits²)."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    bits = int(d.markerSize)
    n = DICTIONARIES[dictionary]
    out = np.empty((n, 4, bits * bits), bool)
    for i in range(n):
        cells = cv2.aruco.Dictionary.getBitsFromByteList(d.bytesList[i:i + 1], bits)
        for r in range(4):
            out[i, r] = np.rot90(cells, r).ravel().astype(bool)
    return out


def _distances_to(dictionary: str, marker_id: int) -> NDArray[np.int64]:
    """Distance (bits, over rotations) from ``marker_id`` to every id of ``dictionary``."""
    rotated = _rotated_bits(dictionary)
    return np.asarray((rotated != rotated[marker_id, 0]).sum(axis=2).min(axis=1))


def hamming_distance(dictionary: str, id_a: int, id_b: int) -> int:
    """Bits that differ between markers ``id_a`` and ``id_b`` of ``dictionary``, minimised
    over the four rotations of ``id_b`` (how ArUco tells two markers apart)."""
    return int(_distances_to(dictionary, id_a)[id_b])


def _choose_ids(request: DesignRequest) -> tuple[list[int], int]:
    """``count * markers`` ids farthest first, and their smallest pairwise distance."""
    need = request.count * request.markers
    n = DICTIONARIES[request.dictionary]
    if need > n:
        raise PatternDesignError(f"{request.count} patterns of {request.markers} markers need "
                                 f"{need} ids; {request.dictionary} has {n}")
    chosen = [0]
    nearest = _distances_to(request.dictionary, 0).copy()
    nearest[0] = -1
    while len(chosen) < need:
        best = int(np.argmax(nearest))  # the lowest id among the farthest
        if nearest[best] < request.min_hamming:
            raise PatternDesignError(
                f"{request.dictionary} has only {len(chosen)} ids at least "
                f"{request.min_hamming} bits apart, {need} needed: ask for a lower "
                f"--min-hamming, fewer patterns or markers, or a larger dictionary "
                f"(5x5, 6x6)")
        chosen.append(best)
        nearest = np.minimum(nearest, _distances_to(request.dictionary, best))
        nearest[chosen] = -1
    smallest = min(hamming_distance(request.dictionary, a, b)
                   for k, a in enumerate(chosen) for b in chosen[k + 1:]) if need > 1 else 16
    return chosen, smallest


def _spiral(n: int, s: int, gap: int, cells: int) -> list[tuple[int, int, int]]:
    """``(side, x_min, y_min)`` of ``n`` squares spiralling out from one of side ``s``
    (integer units): right, up, left, down, right, ... Each square keeps from the squares
    before it a gap of ``gap`` and of one module (``side / cells``) of the square placed
    just before it, the largest it borders (the gap of :meth:`Pattern.narrow_gaps`)."""
    squares = [(s, 0, 0)]
    x0, y0, x1, y1 = 0, 0, s, s
    for i in range(1, n):
        g = max(gap, math.ceil(squares[-1][0] / cells) + 1)  # +1: clear of rounding
        direction = (i - 1) % 4
        if direction == 0:      # right: as tall as the spiral
            side = y1 - y0
            squares.append((side, x1 + g, y0))
            x1 += g + side
        elif direction == 1:    # up: as wide as the spiral
            side = x1 - x0
            squares.append((side, x0, y1 + g))
            y1 += g + side
        elif direction == 2:    # left
            side = y1 - y0
            squares.append((side, x0 - g - side, y0))
            x0 -= g + side
        else:                   # down
            side = x1 - x0
            squares.append((side, x0, y0 - g - side))
            y0 -= g + side
    return squares


def _extent(squares: list[tuple[int, int, int]]) -> tuple[int, int]:
    x0 = min(x for _, x, _ in squares)
    y0 = min(y for _, _, y in squares)
    x1 = max(x + s for s, x, _ in squares)
    y1 = max(y + s for s, _, y in squares)
    return x1 - x0, y1 - y0


def _largest_spiral(n: int, g: int, cells: int, room: tuple[int, int], swap: bool) -> int:
    """The largest smallest side (units) whose spiral (:func:`_spiral`) fits ``room``
    (0: none)."""
    lo, hi = 0, max(room)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        w, h = _extent(_spiral(n, mid, g, cells))
        if swap:
            w, h = h, w
        if w <= room[0] and h <= room[1]:
            lo = mid
        else:
            hi = mid - 1
    return lo


def min_gap_m(pattern: Pattern) -> tuple[float, int, int]:
    """The smallest white gap between two markers (m) and the two ids; ``(inf, -1, -1)``
    for a one-marker pattern."""
    best = (math.inf, -1, -1)
    for k, a in enumerate(pattern.markers):
        for b in pattern.markers[k + 1:]:
            gx = abs(a.x_m - b.x_m) - (a.side_m + b.side_m) / 2.0
            gy = abs(a.y_m - b.y_m) - (a.side_m + b.side_m) / 2.0
            gap = math.hypot(max(gx, 0.0), max(gy, 0.0))
            if gap < best[0]:
                best = (gap, a.marker_id, b.marker_id)
    return best


def merge_altitude_m(pattern: Pattern, camera: CameraModel) -> float:
    """Height (m) above which the pattern's closest two markers merge: where their white
    gap is :data:`MERGE_GAP_PX` in the image (the larger focal length; module docstring)."""
    gap, _, _ = min_gap_m(pattern)
    focal_px = float(max(camera.camera_matrix[0, 0], camera.camera_matrix[1, 1]))
    return gap * focal_px / MERGE_GAP_PX


def _view_half_m(camera: CameraModel, height_m: float) -> float:
    """Half the narrower side of what a level, downward camera sees at ``height_m`` (m),
    less 5 % for the detector's border."""
    K = camera.camera_matrix
    half_u = min(K[0, 2], camera.width_px - 1 - K[0, 2]) / K[0, 0]
    half_v = min(K[1, 2], camera.height_px - 1 - K[1, 2]) / K[1, 1]
    return 0.95 * height_m * float(min(half_u, half_v))


def view_height_m(pattern: Pattern, camera: CameraModel, offset_m: float = 0.0,
                  land_xy_m: tuple[float, float] = (0.0, 0.0)) -> float:
    """The lowest height (m) at which some marker of ``pattern`` lies wholly in a level,
    downward ``camera``'s view with the camera ``offset_m`` (m, any direction) from the
    landing point ``land_xy_m`` (pattern frame): the designer's rule for the smallest
    marker (the narrower half of the view less 5 %, so whatever the heading along the
    pattern's axes), over every marker. Table 1 with the paper's camera: 0.25 m centred,
    0.47 m 8 cm off; the designed ``fleet-*.yaml``: 0.44 m and 0.65 m."""
    per_m = _view_half_m(camera, 1.0)
    lx, ly = land_xy_m
    return min((max(abs(m.x_m - lx), abs(m.y_m - ly)) + m.side_m / 2.0 + offset_m) / per_m
               for m in pattern.markers)


def mission_heights_m(pattern: Pattern, camera: CameraModel, final_xy_max_m: float = 0.08,
                      land_xy_m: tuple[float, float] = (0.0, 0.0)) -> dict[str, float]:
    """The lowest mission heights (m, up to the next 5 cm) that ``pattern`` allows:
    ``marker_min_height_m``, where a marker is in view level and centred over the landing
    point, and ``final_gate_height_m``, where it still is with the UAV ``final_xy_max_m``
    off (a backed-up final descent climbs there to see the pattern again;
    :class:`perch.mission.config.MissionConfig`)."""
    def up(h: float) -> float:
        return math.ceil(h / 0.05 - 1e-9) * 0.05
    return {"marker_min_height_m": round(up(view_height_m(pattern, camera, 0.0, land_xy_m)), 2),
            "final_gate_height_m": round(up(view_height_m(pattern, camera, final_xy_max_m,
                                                          land_xy_m)), 2)}


def suggested_mission_heights_m(pattern: Pattern, camera: CameraModel, mission: Any
                                ) -> dict[str, float]:
    """:func:`mission_heights_m` for ``mission``'s landing point and ``final_xy_max_m``
    (a :class:`perch.mission.config.MissionConfig`), never below its own heights: what
    to set."""
    need = mission_heights_m(pattern, camera, float(mission.final_xy_max_m),
                             (float(mission.land_x_m), float(mission.land_y_m)))
    return {name: max(value, float(getattr(mission, name))) for name, value in need.items()}


def mission_heights_problem(pattern: Pattern, camera: CameraModel, mission: Any) -> str:
    """What is wrong with ``mission``'s heights (a
    :class:`perch.mission.config.MissionConfig`) for ``pattern`` seen by ``camera`` (""
    when nothing): ``marker_min_height_m`` below :func:`view_height_m` level and centred
    over the landing point (no marker is whole in view there), or, when the final descent
    may back up (``final_backups_max`` > 0), ``final_gate_height_m`` below it
    ``final_xy_max_m`` off (a back-up climbs to the gate to see the pattern again, and
    fails on the lost pattern where it cannot). The text names the fields and the heights
    to set."""
    land_xy_m = (float(mission.land_x_m), float(mission.land_y_m))
    xy_max_m = float(mission.final_xy_max_m)
    low = []
    centred = view_height_m(pattern, camera, 0.0, land_xy_m)
    if mission.marker_min_height_m < centred - 1e-9:
        low.append(f"marker_min_height_m {mission.marker_min_height_m:g} m is below "
                   f"{centred:.2f} m, the lowest height at which one of the pattern's "
                   f"markers is wholly in view level and centred over the landing point")
    off = view_height_m(pattern, camera, xy_max_m, land_xy_m)
    if mission.final_backups_max > 0 and mission.final_gate_height_m < off - 1e-9:
        low.append(f"final_gate_height_m {mission.final_gate_height_m:g} m is below "
                   f"{off:.2f} m, where one is still in view with the UAV final_xy_max_m "
                   f"{xy_max_m:g} m off (a backed-up final descent climbs to the gate to see "
                   f"the pattern again)")
    if not low:
        return ""
    need = suggested_mission_heights_m(pattern, camera, mission)
    return ("; ".join(low) + f": set mission: {{marker_min_height_m: "
            f"{need['marker_min_height_m']:g}, final_gate_height_m: "
            f"{need['final_gate_height_m']:g}}}")


def design_patterns(request: DesignRequest, camera: CameraModel | None = None
                    ) -> PatternDesign:
    """Design ``request.count`` patterns (module docstring); ``camera`` defaults to the
    paper's. Raises :class:`PatternDesignError` naming what to change when the platform
    cannot carry markers for the altitude range, or the dictionary has too few ids."""
    camera = camera if camera is not None else CameraModel.paper_default()
    focal_px = float(max(camera.camera_matrix[0, 0], camera.camera_matrix[1, 1]))
    cells = int(request.dictionary.split("_")[1][0]) + 2
    ids, smallest = _choose_ids(request)
    room = (math.floor((request.platform_m[0] - 2 * request.edge_m) / _UNIT_M + 1e-9),
            math.floor((request.platform_m[1] - 2 * request.edge_m) / _UNIT_M + 1e-9))
    gap_floor = math.ceil(request.gap_px * request.max_altitude_m / focal_px / _UNIT_M - 1e-9)
    best: tuple[int, bool] | None = None
    for swap in (False, True):
        s = _largest_spiral(request.markers, gap_floor, cells, (room[0], room[1]), swap)
        if s > 0 and (best is None or s > best[0]):
            best = (s, swap)
    if best is None:
        raise PatternDesignError(
            f"--platform {request.platform_m[0]:g} x {request.platform_m[1]:g} m cannot hold "
            f"{request.markers} markers with the {gap_floor * _UNIT_M * 1000:.1f} mm gaps that "
            f"--max-altitude {request.max_altitude_m:g} m needs")
    s, swap = best
    squares = _spiral(request.markers, s, gap_floor, cells)
    if swap:  # turn the spiral a quarter (x, y) -> (y, -x) to fit a long platform
        squares = [(side, y, -x - side) for side, x, y in squares]
    x0 = min(x for _, x, _ in squares)
    y0 = min(y for _, _, y in squares)
    w, h = _extent(squares)
    # Centre on the origin (half units: 0.05 mm), largest marker first in the file.
    placed = sorted(((side, 2 * (x - x0) + side - w, 2 * (y - y0) + side - h)
                     for side, x, y in squares), key=lambda q: -q[0])
    largest_m = placed[0][0] * _UNIT_M
    need_m = cells * MIN_MODULE_PX * request.max_altitude_m / focal_px
    if largest_m < need_m - 1e-12:
        raise PatternDesignError(
            f"--max-altitude {request.max_altitude_m:g} m needs a largest marker of "
            f"{need_m * 1000:.0f} mm ({MIN_MODULE_PX:g} px modules); the "
            f"{request.platform_m[0]:g} x {request.platform_m[1]:g} m platform holds "
            f"{largest_m * 1000:.0f} mm: lower --max-altitude, use fewer --markers or a "
            f"larger --platform")
    reach_m = min(max(abs(x2), abs(y2)) / 2 + side / 2
                  for side, x2, y2 in placed if side == placed[-1][0]) * _UNIT_M
    sees_m = _view_half_m(camera, request.min_altitude_m)
    if reach_m > sees_m:
        raise PatternDesignError(
            f"--min-altitude {request.min_altitude_m:g} m: the camera sees {sees_m:.3f} m "
            f"around the origin there, the smallest marker reaches {reach_m:.3f} m from it: "
            f"raise --min-altitude to {request.min_altitude_m * reach_m / sees_m:.2f} m or "
            f"use more --markers")
    patterns = []
    for k in range(request.count):
        these = ids[k * request.markers:(k + 1) * request.markers]
        markers = tuple(Marker(marker_id, round(side * _UNIT_M, 6),
                               round(x2 * _UNIT_M / 2, 6), round(y2 * _UNIT_M / 2, 6))
                        for marker_id, (side, x2, y2) in zip(these, placed, strict=True))
        patterns.append(Pattern(markers=markers, dictionary=request.dictionary))
    return PatternDesign(patterns=tuple(patterns), min_hamming=smallest,
                         gap_m=min_gap_m(patterns[0])[0],
                         merge_altitude_m=merge_altitude_m(patterns[0], camera))


def write_pattern(pattern: Pattern, path: str | Path, comment: str = "") -> Path:
    """Write ``pattern`` as a YAML pattern file (:func:`perch.pattern.load_pattern`),
    ``comment`` as ``#`` lines first."""
    path = Path(path)
    header = "".join(f"# {line}\n" for line in comment.splitlines())
    path.write_text(header + yaml.safe_dump(pattern.to_dict(), sort_keys=False),
                    encoding="utf-8")
    return path
