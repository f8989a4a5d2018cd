"""ArUco marker detection with tracking, for speed and range.

Strategies, chosen per frame from where the pattern was last seen:

- ``full``: the whole image at full resolution (first frame, after a loss,
  and the fallback of every other strategy).
- ``roi``: a window around the pattern's predicted outline (the whole
  pattern projected with the last pose, plus a margin).
- ``roi-up``: the same window upsampled (``upsample_factor``) when the
  markers are small in the image (far away): the upsampled binarization keeps
  the marker borders and the narrow white gaps between markers apart longer,
  which extends the detection range.
- ``roi-down``: the window downscaled by 2 (or 4) when every marker in view is
  large (low altitude); corners are then refined on the full-resolution image.

A tracked strategy is accepted only if it confirms the prediction (it finds
the largest marker of the previous frame, and every marker near where it was
predicted): the window then holds the whole pattern, so a full-image
detection could not find a pattern marker that the window missed. Otherwise
the frame is detected again with ``full``.

A tracked window looks up only the pattern's ids (and ``also_ids``, the other robots'
patterns) in a small dictionary (:func:`window_dictionary`), when that identifies
exactly as the whole one: the full-image searches report every other id.

Corners are in full-resolution pixel coordinates (pixel centres at integer
coordinates, OpenCV), ArUco order (top-left, top-right, bottom-right,
bottom-left of the printed marker).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from perch.checks import is_finite_number
from perch.pattern import Pattern
from perch.vision.refine import refine_markers_from_edges

__all__ = [
    "Detections",
    "DetectorConfig",
    "MarkerDetection",
    "MarkerDetector",
    "plain_detector_parameters",
    "window_dictionary",
]


@dataclass(frozen=True)
class DetectorConfig:
    """Detector tuning; the defaults are tuned for the paper's pattern and camera.

    tracking : search around the last detection first.
    refine_edges : refine corners from the marker edges
        (:func:`perch.vision.refine.refine_corners_from_edges`, unbiased)
        instead of OpenCV's ``CORNER_REFINE_SUBPIX`` (biased inwards).
    roi_margin : margin added on each side of the predicted pattern outline,
        as a fraction of the outline's larger side.
    roi_margin_min_px : the smallest margin, pixels.
    upsample_below_px : upsample the window when the largest marker expected
        in view has a side shorter than this (pixels).
    upsample_factor : the upsampling factor for ``roi-up``.
    downscale_above_px : detect on a half-size window when the smallest
        marker expected in view has a side longer than this (pixels), on a
        quarter-size one above twice this (0 disables); the corners are then
        refined on the full-resolution image. 40 px keeps Table 1's 2.95 mm gap
        between markers 55 and 168 about a pixel wide in the downscaled window
        (a low window costs 4 to 16 times less: its cost goes with its area).
    min_marker_perimeter_px : the smallest marker perimeter searched for in
        a full-image detection, pixels (OpenCV's default ``minMarkerPerimeterRate``
        of 0.03 is 25 px on an 848 px image; 20 px reaches a 5 px marker).
        In a tracked window it is set from the predicted marker sizes instead
        (``window_perimeter_fraction`` of the smallest predicted perimeter,
        at least 16 px), so the window does not drown in noise contours.
    adaptive_window_min_px / _max_px / _step_px : ArUco adaptive threshold
        window sizes.
    second_pass_every_frames : a window at full or reduced resolution (``roi``,
        ``roi-down``) is searched with its second, wider threshold window on the
        first tracked frame and every this many frames after, and on any frame whose
        first pass misses a marker found the frame before; otherwise the first pass
        alone (0.6 of the window's cost). A marker the first pass cannot find (one
        that comes into view or out of a merge) is then found within this many
        frames. 1: always both passes.
    quick_search_min_side_px : when the pattern was lost a moment ago with its
        largest marker at least this long a side (pixels), the whole image is
        searched with the one threshold window ``quick_search_window_px`` and the
        threshold constant ``quick_search_threshold_constant`` instead of the three
        windows and OpenCV's 7 (7 to 10 times cheaper; on rendered frames it finds
        every marker of 17 px or more that the three find, smaller ones need the
        wider windows). 0 disables the quick search.
    quick_search_window_px : that window (odd, >= 3).
    quick_search_threshold_constant : the quick search's adaptive threshold
        constant, gray levels (a pixel is dark when under its window's mean minus
        this): 15 leaves out most of the ground's texture, whose contours are the
        cost of a search, and keeps a printed marker's black border, about
        100 gray levels under its white surround (20 missed none either on the
        benchmark's frames, 25 missed large ones).
    quick_search_half_size : the quick search also searches the image at half size
        (one 5 px threshold window, constant 10) and keeps what either finds:
        robust to motion blur (on rendered views with 4 to 8 px of blur the
        full-size pass alone finds a third fewer frames' markers than the full
        search, with the half-size one all of them) at about twice the quick
        search's cost. Off by default.
    quick_acquisition : before the pattern is first seen (at the start and after
        :meth:`perch.vision.estimator.PoseEstimator.reset`), the first frame and
        every ``full_search_every_frames``-th are searched with the full search,
        the others with the quick one: an empty view then costs a quick search
        (the full search costs what plain OpenCV does), and a pattern that comes
        into view with markers under ``quick_search_min_side_px`` is found
        within ``full_search_every_frames`` frames.
    full_search_every_frames : while the pattern stays lost, every this many
        frames (the first frame after the loss, then every n-th) the full
        three-window search is made instead of the quick one, so that a pattern
        that came back much smaller (the UAV climbed) is still found.
    """

    tracking: bool = True
    refine_edges: bool = True
    roi_margin: float = 0.15
    roi_margin_min_px: float = 24.0
    upsample_below_px: float = 22.0
    upsample_factor: float = 3.0
    downscale_above_px: float = 40.0
    min_marker_perimeter_px: float = 20.0
    window_perimeter_fraction: float = 0.4
    second_pass_every_frames: int = 5
    adaptive_window_min_px: int = 3
    adaptive_window_max_px: int = 23
    adaptive_window_step_px: int = 10
    quick_search_min_side_px: float = 20.0
    quick_search_window_px: int = 5
    quick_search_threshold_constant: float = 15.0
    quick_search_half_size: bool = False
    quick_acquisition: bool = True
    full_search_every_frames: int = 10

    def __post_init__(self) -> None:
        for name in ("roi_margin", "roi_margin_min_px", "upsample_below_px", "upsample_factor",
                     "downscale_above_px", "min_marker_perimeter_px",
                     "window_perimeter_fraction", "quick_search_min_side_px",
                     "quick_search_threshold_constant"):
            value = getattr(self, name)
            if not (is_finite_number(value) and value >= 0):
                raise ValueError(f"DetectorConfig.{name} must be a finite number >= 0, "
                                 f"got {value!r}")
        if self.upsample_factor < 1:
            raise ValueError(f"DetectorConfig.upsample_factor must be >= 1, "
                             f"got {self.upsample_factor!r}")
        if not 3 <= self.adaptive_window_min_px <= self.adaptive_window_max_px:
            raise ValueError("DetectorConfig adaptive window sizes must satisfy "
                             "3 <= adaptive_window_min_px <= adaptive_window_max_px")
        for name in ("tracking", "refine_edges", "quick_search_half_size", "quick_acquisition"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"DetectorConfig.{name} must be true or false, "
                                 f"got {getattr(self, name)!r}")
        for name in ("full_search_every_frames", "second_pass_every_frames"):
            n = getattr(self, name)
            if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
                raise ValueError(f"DetectorConfig.{name} must be an integer >= 1, got {n!r}")
        q = self.quick_search_window_px
        if not (isinstance(q, int) and q >= 3 and q % 2 == 1):
            raise ValueError(f"DetectorConfig.quick_search_window_px must be an odd "
                             f"integer >= 3, got {q!r}")


@dataclass(frozen=True)
class MarkerDetection:
    """One detected pattern marker: its id and its 4 corners (4, 2), pixels."""

    marker_id: int
    corners_px: NDArray[np.float64]

    @cached_property
    def area_px(self) -> float:
        """Area of the corner quadrilateral, square pixels (computed once)."""
        return float(cv2.contourArea(self.corners_px.astype(np.float32)))


@dataclass(frozen=True)
class Detections:
    """The pattern markers found in one image, and the ids that are not in the pattern.

    markers : the pattern markers seen once, sorted by id.
    unknown_ids : ids found that are not in the pattern.
    strategy : the detection strategy used (``full``, ``full-quick``, ``roi``, ``roi-up``,
        ``roi-down``).
    duplicates : every copy of a pattern id found at two or more places (a
        second pattern, a reflection, a printed spare), sorted by id; those ids
        are not in ``markers``: the estimator chooses between the copies
        (:class:`perch.vision.estimator.PoseEstimator`).
    """

    markers: tuple[MarkerDetection, ...]
    unknown_ids: tuple[int, ...]
    strategy: str
    duplicates: tuple[MarkerDetection, ...] = ()

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(m.marker_id for m in self.markers)


#: OpenCV's default adaptive threshold constant (gray levels), kept by every search
#: but the quick one.
_OPENCV_THRESHOLD_CONSTANT = 7.0

#: The quick search's half-size pass (``quick_search_half_size``): its threshold
#: window (px of the half-size image, about 10 px of the full one) and constant.
_HALF_SIZE_WINDOW_PX = 5
_HALF_SIZE_THRESHOLD_CONSTANT = 10.0

_NEXT_CORNER = np.array([1, 2, 3, 0])  # corner k+1 of 4 (np.roll(-1) without its cost)
_NO_CORNERS = np.zeros((0, 4, 2))
_NO_CORNERS.setflags(write=False)


def _centre_and_side(corners_px: NDArray[np.float64]) -> tuple[float, float, float]:
    """The centre (u, v) and the mean side of 4 corners (4, 2), pixels, in plain Python
    (the same sums as NumPy's means, a tenth of their cost for 4 points)."""
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = corners_px.tolist()
    sides = 0.0
    for dx, dy in ((x0 - x1, y0 - y1), (x1 - x2, y1 - y2), (x2 - x3, y2 - y3),
                   (x3 - x0, y3 - y0)):
        sides += math.sqrt(dx * dx + dy * dy)
    return (x0 + x1 + x2 + x3) / 4.0, (y0 + y1 + y2 + y3) / 4.0, sides / 4.0


def _same_place(a_px: NDArray[np.float64], b_px: NDArray[np.float64]) -> bool:
    """True when two corner sets (4, 2) outline one printed marker: their centres
    are closer than half the smaller one's mean side."""
    ua, va, side_a = _centre_and_side(a_px)
    ub, vb, side_b = _centre_and_side(b_px)
    du, dv = ua - ub, va - vb
    return math.sqrt(du * du + dv * dv) < 0.5 * min(side_a, side_b)


def plain_detector_parameters() -> cv2.aruco.DetectorParameters:
    """OpenCV's default detector parameters (the benchmark's baseline)."""
    return cv2.aruco.DetectorParameters()


@dataclass(frozen=True)
class Prediction:
    """Where the pattern is expected in the next image.

    outline_px : (n, 2) projected pattern corners (all markers), pixels.
    marker_corners_px : predicted corners of each marker, by id.
    expected_ids : markers found last frame and predicted fully inside the image.
    both_passes : search a window (``roi``, ``roi-down``) with both threshold windows;
        when False, the second (10 px wider) only if the first misses an expected
        marker (:attr:`DetectorConfig.second_pass_every_frames`).
    corners_px : (n, 4, 2) the values of ``marker_corners_px`` stacked in their
        order, or None (then stacked when needed).
    """

    outline_px: NDArray[np.float64]
    marker_corners_px: dict[int, NDArray[np.float64]]
    expected_ids: frozenset[int]
    both_passes: bool = True
    corners_px: NDArray[np.float64] | None = None


def window_dictionary(dictionary: cv2.aruco.Dictionary, ids: Sequence[int],
                      error_correction_rate: float
                      ) -> tuple[cv2.aruco.Dictionary, NDArray[np.int64]] | None:
    """The dictionary of only ``ids`` (and the table from its indices to the ids), when
    it identifies every candidate as the whole ``dictionary`` does for these ids: its
    identification is exact (``maxCorrectionBits`` times ``error_correction_rate``
    under 1, as for the 4x4 dictionaries) and no other marker of ``dictionary`` is a
    rotation of one of them (then ArUco returns the lowest id). Otherwise None (use the
    whole dictionary).

    ArUco compares each candidate's bits with every marker of the dictionary in its 4
    rotations, and that is most of a small window's ``detectMarkers`` (1000 markers
    for ``DICT_4X4_1000``): with the pattern's 4 it costs 0.4 of the time. With exact
    identification a candidate is id i in the whole dictionary exactly when it is in
    the small one, unless another marker of the whole one has the same bits in some
    rotation: refused here.
    """
    ids_sorted = sorted(set(int(i) for i in ids))
    if not ids_sorted or int(dictionary.maxCorrectionBits * error_correction_rate) != 0:
        return None
    bytes_list = np.asarray(dictionary.bytesList)  # (n, bytes, 4) as OpenCV shapes it
    if ids_sorted[0] < 0 or ids_sorted[-1] >= len(bytes_list):
        return None
    # OpenCV stores each marker's 4 rotations one after the other in its row (rotation r
    # is bytes r * nbytes to (r + 1) * nbytes, Dictionary::getByteListFromBits), not one
    # per channel: (n, 4 rotations, bytes).
    rotations = bytes_list.reshape(len(bytes_list), 4, -1)
    mine = rotations[ids_sorted]  # (k, 4, bytes)
    # A candidate is marker m when its bits are one of m's 4 stored rotations: two
    # markers collide when a rotation of one is a rotation of the other.
    same = (rotations[None, :, :, None, :] == mine[:, None, None, :, :]).all(axis=-1)
    same[np.arange(len(ids_sorted)), ids_sorted] = False  # (k, n, 4, 4); itself
    if same.any():
        return None
    small = cv2.aruco.Dictionary(np.ascontiguousarray(bytes_list[ids_sorted]),
                                 dictionary.markerSize,
                                 dictionary.maxCorrectionBits)
    return small, np.array(ids_sorted, dtype=np.int64)


class MarkerDetector:
    """Detects the pattern's markers; ``detect(gray, prediction)`` per frame.

    also_ids : ids of the same dictionary that a tracked window must still report
        (the other robots' patterns, :attr:`PoseEstimator.foreign_ids`): a tracked
        window looks up only the pattern's ids and these (:func:`window_dictionary`);
        other ids are reported by the full-image searches.
    """

    def __init__(self, pattern: Pattern, config: DetectorConfig | None = None,
                 also_ids: Iterable[int] = ()) -> None:
        self.pattern = pattern
        self.config = config or DetectorConfig()
        params = cv2.aruco.DetectorParameters()
        # Corners are refined from the marker edges afterwards (perch.vision.refine).
        params.cornerRefinementMethod = (cv2.aruco.CORNER_REFINE_NONE if self.config.refine_edges
                                         else cv2.aruco.CORNER_REFINE_SUBPIX)
        params.adaptiveThreshWinSizeMin = self.config.adaptive_window_min_px
        params.adaptiveThreshWinSizeMax = self.config.adaptive_window_max_px
        params.adaptiveThreshWinSizeStep = self.config.adaptive_window_step_px
        params.minDistanceToBorder = 1
        self._params = params
        dictionary = pattern.aruco_dictionary()
        self._detector = cv2.aruco.ArucoDetector(dictionary, params)
        # The tracked window's detector: the pattern's ids (and also_ids) only, when
        # that finds what the whole dictionary finds for them (window_dictionary).
        small = window_dictionary(dictionary, [*pattern.ids, *also_ids],
                                  params.errorCorrectionRate)
        self._window_ids: NDArray[np.int64] | None = None
        self._window_detector = self._detector
        if small is not None:
            self._window_detector = cv2.aruco.ArucoDetector(small[0], params)
            self._window_ids = small[1]
        # The parameters each detector was last given (a change costs a set-up).
        self._set_params: dict[int, tuple[float, tuple[int, int, int], float]] = {}
        self._cells = pattern.marker_bits + 2  # marker cells per side, black border included

    def _run(self, gray: NDArray[Any], min_perimeter_px: float,
             threshold_window_px: int | None = None, passes: int = 2,
             threshold_constant: float = _OPENCV_THRESHOLD_CONSTANT, window: bool = False
             ) -> tuple[NDArray[np.float64], list[int]]:
        """Run ArUco: the corners (n, 4, 2) and ids of the markers found.

        ``threshold_window_px`` gives the first of ``passes`` (1 or 2)
        adaptive threshold windows, 10 px apart, instead of the configured range;
        ``threshold_constant`` is the adaptive threshold's constant (gray levels);
        ``window``: a tracked window, searched for the pattern's ids (and ``also_ids``)
        only."""
        cfg = self.config
        rate = min_perimeter_px / max(gray.shape[:2])
        if threshold_window_px is None:
            windows = (cfg.adaptive_window_min_px, cfg.adaptive_window_max_px,
                       cfg.adaptive_window_step_px)
        else:
            windows = (threshold_window_px, threshold_window_px + 10 * (passes - 1), 10)
        detector = self._window_detector if window else self._detector
        wanted = (rate, windows, threshold_constant)
        if self._set_params.get(id(detector)) != wanted:
            p = self._params
            p.minMarkerPerimeterRate = rate
            p.adaptiveThreshConstant = threshold_constant
            p.adaptiveThreshWinSizeMin, p.adaptiveThreshWinSizeMax = windows[0], windows[1]
            p.adaptiveThreshWinSizeStep = windows[2]
            detector.setDetectorParameters(p)
            self._set_params[id(detector)] = wanted
        corners, ids, _ = detector.detectMarkers(gray)
        if ids is None:
            return _NO_CORNERS, []
        found = ids.ravel()
        if window and self._window_ids is not None:
            found = self._window_ids[found]
        return (np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2),
                [int(i) for i in found.tolist()])

    def _split(self, corners: NDArray[np.float64], ids: list[int], strategy: str
               ) -> Detections:
        known = self.pattern.by_id
        copies: dict[int, list[MarkerDetection]] = {}
        unknown: list[int] = []
        for c, i in zip(corners, ids, strict=True):
            if i not in known:
                unknown.append(i)
                continue
            det = MarkerDetection(i, c)
            same = [k for k, other in enumerate(copies.setdefault(i, []))
                    if _same_place(det.corners_px, other.corners_px)]
            if not same:
                copies[i].append(det)
            elif det.area_px > copies[i][same[0]].area_px:
                # One printed marker found twice over itself: keep the larger outline.
                copies[i][same[0]] = det
        ordered = tuple(copies[i][0] for i in sorted(copies) if len(copies[i]) == 1)
        duplicates = tuple(d for i in sorted(copies) if len(copies[i]) > 1 for d in copies[i])
        return Detections(ordered, tuple(sorted(unknown)), strategy, duplicates)

    def _refined(self, gray: NDArray[np.uint8], detections: Detections) -> Detections:
        if not self.config.refine_edges:
            return detections
        found = detections.markers + detections.duplicates
        if not found:
            return detections
        refined = refine_markers_from_edges(
            gray, np.array([m.corners_px for m in found]), self._cells)
        markers = tuple(MarkerDetection(m.marker_id, c)
                        for m, c in zip(found, refined, strict=True))
        n = len(detections.markers)
        return Detections(markers[:n], detections.unknown_ids, detections.strategy,
                          markers[n:])

    def detect_full(self, gray: NDArray[np.uint8]) -> Detections:
        """Detect in the whole image at full resolution (no tracking)."""
        corners, ids = self._run(gray, self.config.min_marker_perimeter_px)
        return self._refined(gray, self._split(corners, ids, "full"))

    def detect_quick(self, gray: NDArray[np.uint8]) -> Detections:
        """Detect in the whole image with one adaptive threshold window
        (``quick_search_window_px``, ``quick_search_threshold_constant``): for markers
        expected large enough (``quick_search_min_side_px``), 7 to 10 times cheaper
        than :meth:`detect_full`."""
        cfg = self.config
        corners, ids = self._run(gray, cfg.min_marker_perimeter_px, cfg.quick_search_window_px,
                                 passes=1, threshold_constant=cfg.quick_search_threshold_constant)
        if cfg.quick_search_half_size:
            half = cv2.resize(gray, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
            more_corners, more_ids = self._run(half, cfg.min_marker_perimeter_px,
                                               _HALF_SIZE_WINDOW_PX, passes=1,
                                               threshold_constant=_HALF_SIZE_THRESHOLD_CONSTANT)
            # Two outlines of one marker (both passes found it) are merged by _split.
            corners = np.concatenate([corners, (more_corners + 0.5) * 2.0 - 0.5])
            ids = ids + more_ids
        return self._refined(gray, self._split(corners, ids, "full-quick"))

    def detect(self, gray: NDArray[np.uint8], prediction: Prediction | None = None,
               recent_side_px: float | None = None) -> Detections:
        """Detect pattern markers in a grayscale image (H, W) uint8.

        prediction : where the pattern is expected (tracking), or None.
        recent_side_px : the side (pixels) of the largest marker when the pattern
            was last seen, a moment ago (None: unknown, or too long ago). When it
            is at least ``quick_search_min_side_px``, a full-image search is the
            quick one (:meth:`detect_quick`) and gives the frame's result even
            when it finds nothing: the caller passes None now and then so that a
            pattern that came back much smaller is still found.
        """
        cfg = self.config
        quick = (recent_side_px is not None and cfg.quick_search_min_side_px > 0
                 and recent_side_px >= cfg.quick_search_min_side_px)
        search_full = self.detect_quick if quick else self.detect_full
        if prediction is None or not cfg.tracking or len(prediction.outline_px) == 0:
            return search_full(gray)
        tracked = self._detect_window(gray, prediction)
        if tracked is not None and self._confirms(tracked, prediction):
            return self._refined(gray, tracked)
        return search_full(gray)

    def _confirms(self, tracked: Detections, prediction: Prediction) -> bool:
        """True when the window's detections prove the prediction right.

        The window holds the whole predicted pattern plus a margin, so once a
        marker is found where it was predicted (within the margin), every
        other marker of the pattern lies inside the window too, and a
        full-image detection cannot find one that the window missed. If the
        largest marker seen last frame is missing, or a marker is far from its
        prediction, the pattern moved more than predicted: search the full image.
        """
        if not prediction.expected_ids:
            return bool(tracked.markers)
        largest = max(prediction.expected_ids, key=lambda i: self.pattern.by_id[i].side_m)
        found = {m.marker_id: m for m in tracked.markers}
        if largest not in found:
            return False
        for marker_id, m in found.items():
            predicted = prediction.marker_corners_px.get(marker_id)
            if predicted is None:
                continue
            (x0, y0), (x1, y1) = predicted[:2].tolist()
            side = math.sqrt((x0 - x1) * (x0 - x1) + (y0 - y1) * (y0 - y1))
            if np.abs(m.corners_px - predicted).max() > max(0.5 * side, 8.0):
                return False
        return True

    def _run_passes(self, window: NDArray[Any], min_perimeter_px: float,
                    threshold_window_px: int, prediction: Prediction
                    ) -> tuple[NDArray[np.float64], list[int]]:
        """The window's two threshold passes, the second only when it is due
        (``prediction.both_passes``) or when the first missed a marker found last
        frame (``prediction.expected_ids``); copies of one marker found by both are
        merged by :meth:`_split`."""
        if prediction.both_passes:
            return self._run(window, min_perimeter_px, threshold_window_px, window=True)
        corners, ids = self._run(window, min_perimeter_px, threshold_window_px, passes=1,
                                 window=True)
        if prediction.expected_ids <= set(ids):
            return corners, ids
        more_corners, more_ids = self._run(window, min_perimeter_px, threshold_window_px + 10,
                                           passes=1, window=True)
        both = np.concatenate([np.reshape(corners, (-1, 4, 2)),
                               np.reshape(more_corners, (-1, 4, 2))])
        return both, ids + more_ids

    def _downscale_factor(self, smallest_side_px: float) -> int:
        """The window's downscale factor (1, 2 or 4) for the smallest marker expected
        in it: 2 above ``downscale_above_px``, 4 above twice that."""
        limit = self.config.downscale_above_px
        if limit <= 0 or smallest_side_px <= limit:
            return 1
        return 4 if smallest_side_px > 2.0 * limit else 2

    def _detect_window(self, gray: NDArray[np.uint8], prediction: Prediction
                       ) -> Detections | None:
        cfg = self.config
        h, w = gray.shape
        lo = prediction.outline_px.min(axis=0)
        hi = prediction.outline_px.max(axis=0)
        margin = max(cfg.roi_margin * float((hi - lo).max()), cfg.roi_margin_min_px)
        x0 = max(math.floor(lo[0] - margin), 0)
        y0 = max(math.floor(lo[1] - margin), 0)
        x1 = min(math.ceil(hi[0] + margin) + 1, w)
        y1 = min(math.ceil(hi[1] + margin) + 1, h)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        window = gray[y0:y1, x0:x1]
        predicted = prediction.corners_px  # (n, 4, 2)
        if predicted is None:
            predicted = np.array(list(prediction.marker_corners_px.values()))
        inside = np.all((predicted >= 0) & (predicted < (w, h)), axis=(1, 2))
        if not inside.any():
            return None
        corners_in = predicted[inside]
        d = corners_in - corners_in[:, _NEXT_CORNER]
        sides = np.sqrt((d * d).sum(axis=2)).sum(axis=1) / 4.0  # mean side, as norm and mean
        smallest = float(sides.min())
        min_perimeter = max(16.0, cfg.window_perimeter_fraction * 4.0 * smallest)
        # Two adaptive threshold passes, the first window about 1.5 cells of the
        # smallest marker (odd, 3..23 px; narrow enough to keep the gaps between
        # markers open), the second 10 px wider, instead of the three passes.
        cell_px = smallest / self._cells

        def threshold_window(scale: float) -> int:
            size = min(max(int(1.5 * cell_px * scale), 3), 23)
            return size if size % 2 else size + 1

        if sides.max() < cfg.upsample_below_px and cfg.upsample_factor > 1:
            f = cfg.upsample_factor
            big = cv2.resize(window, None, fx=f, fy=f, interpolation=cv2.INTER_CUBIC)
            corners, ids = self._run(big, min_perimeter * f, threshold_window(f), window=True)
            corners = (corners + 0.5) / f - 0.5
            strategy = "roi-up"
        elif (f := self._downscale_factor(smallest)) > 1:
            small = cv2.resize(window, None, fx=1.0 / f, fy=1.0 / f,
                               interpolation=cv2.INTER_AREA)
            corners, ids = self._run_passes(small, min_perimeter / f, threshold_window(1.0 / f),
                                            prediction)
            corners = (corners + 0.5) * f - 0.5
            strategy = "roi-down"
        else:
            corners, ids = self._run_passes(window, min_perimeter, threshold_window(1.0),
                                            prediction)
            strategy = "roi"
        return self._split(corners + np.array([x0, y0], dtype=np.float64), ids, strategy)
