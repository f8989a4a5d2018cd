"""The relative pose estimator: image + attitude -> :class:`PoseEstimate`.

Pipeline per frame:

1. detect the pattern's markers (:class:`~perch.vision.detect.MarkerDetector`,
   tracking around the last pose);
2. solve each marker with IPPE, keeping the solution that agrees with
   gravity (:func:`~perch.vision.marker_pose.solve_marker`), and bring it to
   the stabilized frame ``s`` through ``T_b_c`` and the attitude;
3. reject markers whose own estimate disagrees with the others (position,
   yaw) or whose plane is tilted past ``max_tilt_deg`` (the platform is level);
4. fuse: ``method="board"`` (default) fits position and yaw jointly to all
   corners with gravity known; ``method="paper"`` is eq. 2-4 of the paper.

With several robots (issue 16) each UAV's estimator knows its own robot's pattern and
the others' (``foreign``, disjoint ids of the same dictionary,
:func:`perch.pattern_design.design_patterns`): a detected id of another pattern is
reported in :attr:`FrameResult.foreign_ids` and never used; the pose is always of the
own pattern, also when another robot's pattern shares the view.

See ``docs/estimator.md`` for the figures measured.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from perch.camera import CameraModel
from perch.checks import is_finite_number
from perch.geometry import (
    invert_transform,
    relative_pose_from_transform,
    rotation_s_b,
    transform_from,
    transform_from_relative_pose,
    yaw_from_rotation,
)
from perch.messages import Attitude, MarkerPose, PoseEstimate
from perch.pattern import PAPER_PATTERN, Pattern
from perch.vision.detect import (
    Detections,
    DetectorConfig,
    MarkerDetection,
    MarkerDetector,
    Prediction,
)
from perch.vision.fusion import fit_level_pattern, fuse_paper, reprojection_rms_px
from perch.vision.marker_pose import MarkerSolution, quaternion_xyzw_from_matrix, solve_marker

__all__ = ["METHODS", "DuplicateMarker", "EstimatorConfig", "FrameResult", "PoseEstimator"]

_ZERO3 = np.zeros(3)  # rvec and tvec of the camera frame itself (CameraModel.project)
_ZERO3.setflags(write=False)

METHODS = ("board", "paper")


@dataclass(frozen=True)
class EstimatorConfig:
    """Estimator settings.

    method : ``"board"`` (gravity-aided joint fit, default) or ``"paper"``.
    max_tilt_deg : a marker whose kept IPPE plane is tilted more than this
        from level is rejected (the platform is level; only the ``paper``
        method uses per-marker orientation, but both use this gate).
    outlier_xy_fraction, outlier_z_fraction : a marker whose own pattern
        position differs from the median of all markers by more than this
        fraction of the height (plus ``outlier_distance_min_m``) horizontally,
        or vertically, is rejected. Per-marker IPPE is good horizontally and
        poor in depth for small markers (measured on rendered views up to 4 m:
        99th percentile 0.4 % of the height horizontally, 2.7 % vertically).
    outlier_yaw_deg : the same for yaw, degrees.
    max_residual_px : after the joint fit, the marker with the largest RMS
        corner residual is dropped and the fit redone while that residual
        exceeds this (pixels).
    detector : detection tuning.
    """

    method: Literal["board", "paper"] = "board"
    max_tilt_deg: float = 30.0
    outlier_xy_fraction: float = 0.02
    outlier_z_fraction: float = 0.08
    outlier_distance_min_m: float = 0.02
    outlier_yaw_deg: float = 10.0
    max_residual_px: float = 2.5
    detector: DetectorConfig = field(default_factory=DetectorConfig)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"EstimatorConfig.method must be one of {METHODS}, "
                             f"got {self.method!r}")
        for name in ("max_tilt_deg", "outlier_xy_fraction", "outlier_z_fraction",
                     "outlier_distance_min_m",
                     "outlier_yaw_deg", "max_residual_px"):
            value = getattr(self, name)
            if not (is_finite_number(value) and value > 0):
                raise ValueError(f"EstimatorConfig.{name} must be a positive number, "
                                 f"got {value!r}")


@dataclass(frozen=True)
class DuplicateMarker:
    """A pattern id found at several places in one frame, and what was done.

    marker_id : the id.
    copies_px : the centre (u, v) of each copy, pixels.
    kept_px : the centre of the copy kept, or None when all were dropped.
    action : what was done, in words (``kept the copy consistent with markers
        [...]``, or why all copies were dropped).
    """

    marker_id: int
    copies_px: tuple[tuple[float, float], ...]
    kept_px: tuple[float, float] | None
    action: str

    def as_dict(self) -> dict[str, Any]:
        return {"id": self.marker_id, "copies_px": [list(c) for c in self.copies_px],
                "kept_px": None if self.kept_px is None else list(self.kept_px),
                "action": self.action}


@dataclass(frozen=True)
class FrameResult:
    """Everything the estimator learned from one frame.

    estimate : the fused pose, or None (then ``reason`` says why).
    detections : the markers found (pattern markers and unknown ids).
    duplicates : the pattern ids found more than once and how each was resolved.
    unsolved_ids : markers dropped because their per-marker pose (IPPE) had no
        finite solution in front of the camera; the frame goes on without them.
    foreign_ids : ids detected that belong to another robot's pattern (the estimator's
        ``foreign``), never used; also in ``detections.unknown_ids``.
    """

    t_s: float
    estimate: PoseEstimate | None
    detections: Detections
    reason: str | None = None
    duplicates: tuple[DuplicateMarker, ...] = ()
    unsolved_ids: tuple[int, ...] = ()
    foreign_ids: tuple[int, ...] = ()


@dataclass
class _Diagnostics:
    """What one frame's estimation dropped or resolved, gathered for its FrameResult."""

    duplicates: list[DuplicateMarker] = field(default_factory=list)
    unsolved_ids: set[int] = field(default_factory=set)


def _foreign_ids(own: Pattern, foreign: Sequence[Pattern]) -> frozenset[int]:
    """The ids of the ``foreign`` patterns; ValueError naming the id or dictionary when
    one cannot be told from ``own``."""
    ids: set[int] = set()
    for k, other in enumerate(foreign):
        if not isinstance(other, Pattern):
            raise ValueError(f"foreign[{k}] must be a Pattern, got {type(other).__name__}")
        if other.dictionary != own.dictionary:
            raise ValueError(f"foreign[{k}] uses {other.dictionary}, the own pattern "
                             f"{own.dictionary}: its markers could not be told")
        shared = sorted(set(other.ids) & set(own.ids))
        if shared:
            raise ValueError(f"foreign[{k}] shares marker ids {shared} with the own pattern: "
                             f"use disjoint ids (perch pattern --design)")
        ids |= set(other.ids)
    return frozenset(ids)


def _median(values: Sequence[float]) -> float:
    """The median of a few numbers, as ``np.median`` computes it (the mean of the two
    middle ones for an even count), without its overhead."""
    v = sorted(values)
    n = len(v)
    return v[n // 2] if n % 2 else (v[n // 2 - 1] + v[n // 2]) / 2.0


def _median_pose(positions_s_m: Sequence[Sequence[float]], yaws_rad: Sequence[float]
                 ) -> tuple[list[float], float]:
    """The median position (x, y, z per axis, m) and the yaw (rad) of the median cosine
    and sine of a few per-marker pattern poses: the reference of the outlier check."""
    center = [_median([p[k] for p in positions_s_m]) for k in range(3)]
    yaw = math.atan2(_median([math.sin(y) for y in yaws_rad]),
                     _median([math.cos(y) for y in yaws_rad]))
    return center, yaw


def _as_gray(image: NDArray[Any]) -> NDArray[np.uint8]:
    """The (H, W) uint8 view of an (H, W), (H, W, 1), (H, W, 3) BGR or (H, W, 4) BGRA
    uint8 image; ValueError naming the dtype or shape for anything else (convert
    other depths with :func:`perch.vision.image.uint8_from_image`)."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"image must be 8-bit (uint8), got dtype {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 2:
        gray = img
    elif img.ndim == 3 and img.shape[2] in (3, 4) and img.shape[0] and img.shape[1]:
        code = cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        gray = cv2.cvtColor(np.ascontiguousarray(img), code)
    else:
        raise ValueError(f"image must be (H, W) gray, (H, W, 3) BGR or (H, W, 4) BGRA, "
                         f"got shape {img.shape}")
    return np.ascontiguousarray(gray, dtype=np.uint8)


class PoseEstimator:
    """Estimates the pattern pose in the stabilized frame, one frame at a time.

    Keeps the last pose to track the pattern (:meth:`reset` forgets it).
    Not thread-safe; one instance per camera.

    foreign : the other robots' patterns: their ids are reported as foreign
        (:attr:`FrameResult.foreign_ids`), never used. ValueError when one shares an id
        with ``pattern`` or uses another dictionary (its markers could not be told).
    """

    def __init__(self, camera: CameraModel, pattern: Pattern = PAPER_PATTERN,
                 config: EstimatorConfig | None = None, *,
                 foreign: Sequence[Pattern] = ()) -> None:
        self.camera = camera
        self.pattern = pattern
        self.config = config or EstimatorConfig()
        self.foreign_ids = _foreign_ids(pattern, foreign)
        self.detector = MarkerDetector(pattern, self.config.detector, also_ids=self.foreign_ids)
        self._corners_p = np.array([m.corners_p() for m in pattern.markers])  # (n, 4, 3)
        self._corners_p_by_id = {m.marker_id: self._corners_p[k]
                                 for k, m in enumerate(pattern.markers)}
        self._ids = tuple(m.marker_id for m in pattern.markers)
        # The stacked corners (4 n, 3) in p of each set of marker ids fused so far.
        self._stacked_corners_p: dict[tuple[int, ...], NDArray[np.float64]] = {}
        # The last estimate (pattern in s, the markers used), projected into the
        # next image with that image's own attitude (see :meth:`_predict`).
        self._last: PoseEstimate | None = None
        # Its pattern pose, level (the 4-DOF view, as transform_from_relative_pose gives it).
        self._last_T_s_p: NDArray[np.float64] | None = None
        # Side (px) of the largest marker when the pattern was last seen, and the
        # frames since without a pose: they choose the full-image search
        # (MarkerDetector.detect, recent_side_px).
        self._recent_side_px: float | None = None
        self._lost_frames = 0
        # Consecutive frames with a pose: the window's second threshold pass is due
        # on every DetectorConfig.second_pass_every_frames-th (MarkerDetector).
        self._tracked_frames = 0

    def reset(self) -> None:
        """Forget the tracked pattern (the next frame is searched whole)."""
        self._last = None
        self._last_T_s_p = None
        self._recent_side_px = None
        self._lost_frames = 0
        self._tracked_frames = 0

    def process(self, image: NDArray[Any], attitude: Attitude,
                t_s: float | None = None) -> FrameResult:
        """Estimate from one image taken at ``t_s`` (default: ``attitude.t_s``).

        image : (H, W) gray, (H, W, 3) BGR or (H, W, 4) BGRA uint8 of the camera's size.
        attitude : roll and pitch at the image's capture time.
        Raises ValueError naming what is wrong with the image (dtype, shape, size).
        """
        gray = _as_gray(image)
        if gray.shape != (self.camera.height_px, self.camera.width_px):
            raise ValueError(f"image is {gray.shape[1]}x{gray.shape[0]}, the camera model is "
                             f"{self.camera.width_px}x{self.camera.height_px}")
        t = attitude.t_s if t_s is None else float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"t_s must be finite seconds, got {t_s!r}")
        T_s_c = transform_from(rotation_s_b(attitude), [0.0, 0.0, 0.0]) @ self.camera.T_b_c
        T_c_s = invert_transform(T_s_c)  # once a frame: the prediction and the fit's RMS
        prediction = None
        if self._last is not None and self._last_T_s_p is not None:
            every = self.config.detector.second_pass_every_frames
            prediction = self._predict(self._last, self._last_T_s_p, T_c_s,
                                       both_passes=self._tracked_frames % every == 1 % every)
        detections = self.detector.detect(gray, prediction, self._search_size_px())
        diagnostics = _Diagnostics()
        estimate, reason, T_s_p = self._estimate(detections, T_s_c, T_c_s, t, diagnostics)
        foreign = tuple(i for i in detections.unknown_ids if i in self.foreign_ids)
        if foreign and estimate is None and not detections.markers \
                and not detections.duplicates:
            reason = (f"only other robots' pattern markers (foreign, not used): "
                      f"{list(foreign)}")
        self._tracked_frames = self._tracked_frames + 1 if estimate is not None else 0
        self._last = estimate
        self._last_T_s_p = T_s_p
        if estimate is not None:
            self._recent_side_px = math.sqrt(max(estimate.marker_areas_px))
            self._lost_frames = 0
        else:
            self._lost_frames += 1
        return FrameResult(t_s=t, estimate=estimate, detections=detections, reason=reason,
                           duplicates=tuple(diagnostics.duplicates),
                           unsolved_ids=tuple(sorted(diagnostics.unsolved_ids)),
                           foreign_ids=foreign)

    def _search_size_px(self) -> float | None:
        """The marker side (px) a full-image search may assume this frame
        (:meth:`MarkerDetector.detect`'s ``recent_side_px``), or None for the full search.

        After a loss: the largest marker's side when the pattern was last seen, but
        None on the first frame after a failed quick search and every
        ``full_search_every_frames``-th. Before the pattern is first seen
        (``quick_acquisition``): None on the first frame and every n-th, the quick
        search's own size limit on the others.
        """
        cfg = self.config.detector
        every = cfg.full_search_every_frames
        if self._recent_side_px is not None:
            return self._recent_side_px if self._lost_frames % every != 1 % every else None
        if cfg.quick_acquisition and self._lost_frames % every != 0:
            return cfg.quick_search_min_side_px
        return None

    # -- fusion -------------------------------------------------------------------------------

    def _estimate(self, detections: Detections, T_s_c: NDArray[np.float64],
                  T_c_s: NDArray[np.float64], t_s: float, diagnostics: _Diagnostics
                  ) -> tuple[PoseEstimate | None, str | None, NDArray[np.float64] | None]:
        """The fused estimate, or None and why; and the estimate's level ``T_s_p``
        (its 4-DOF view as a transform: the next frame's prediction)."""
        if not detections.markers and not detections.duplicates:
            if detections.unknown_ids:
                return (None, f"only markers not in the pattern: {list(detections.unknown_ids)}",
                        None)
            return None, "no pattern marker detected", None
        cfg = self.config
        solutions: dict[int, MarkerSolution] = {}
        for det in detections.markers:
            sol = solve_marker(self.pattern.by_id[det.marker_id], det.corners_px, self.camera,
                               T_s_c)
            if sol is not None:
                solutions[det.marker_id] = sol
            else:
                diagnostics.unsolved_ids.add(det.marker_id)
        rejected = self._reject_outliers(solutions)
        markers = list(detections.markers)
        if detections.duplicates:
            chosen = self._resolve_duplicates(detections.duplicates, solutions, rejected, T_s_c,
                                              diagnostics)
            for det, sol in chosen:
                solutions[det.marker_id] = sol
            markers = sorted(markers + [d for d, _ in chosen], key=lambda d: d.marker_id)
        used = [d for d in markers if d.marker_id in solutions
                and d.marker_id not in rejected]
        if not used:
            if not markers and diagnostics.duplicates:
                ids = [d.marker_id for d in diagnostics.duplicates]
                return None, (f"only markers seen at several places {ids}, and no other marker "
                              f"to tell the genuine copy: all copies dropped"), None
            if not solutions:
                return None, (f"no marker has a finite pose solution: "
                              f"{sorted(diagnostics.unsolved_ids)}"), None
            return None, f"all detected markers rejected: {sorted(rejected)}", None
        if cfg.method == "paper":
            T_s_p = fuse_paper([solutions[d.marker_id].T_s_p for d in used],
                               [d.area_px for d in used])
            pixels = np.vstack([d.corners_px for d in used])
        else:
            T_s_p, used, dropped, pixels = self._fit_board(used, T_s_c)
            rejected |= dropped
        points_p = self._points_p(used)
        T_c_p = T_c_s @ T_s_p
        rms = reprojection_rms_px(T_c_p, points_p, pixels, self.camera)
        per_marker = tuple(self._marker_pose(d, solutions[d.marker_id], d.marker_id in rejected)
                           for d in markers if d.marker_id in solutions)
        # Both views are 4-DOF and exact inverses: the platform is level, so a
        # residual roll/pitch of the paper's quaternion mean is noise, and
        # inverting the tilted transform would leak it into x, y (tilt x height).
        pattern_in_s = relative_pose_from_transform(T_s_p)
        T_s_p_level = transform_from_relative_pose(pattern_in_s)
        estimate = PoseEstimate(
            t_s=t_s,
            pattern_in_stabilized=pattern_in_s,
            uav_in_pattern=relative_pose_from_transform(invert_transform(T_s_p_level)),
            method=cfg.method,
            marker_ids=tuple(d.marker_id for d in used),
            marker_areas_px=tuple(d.area_px for d in used),
            reprojection_error_px=rms,
            rejected_ids=tuple(sorted(rejected)),
            per_marker=per_marker,
        )
        return estimate, None, T_s_p_level

    @staticmethod
    def _marker_pose(det: MarkerDetection, sol: MarkerSolution, rejected: bool) -> MarkerPose:
        T = sol.T_s_p
        x, y, z = T[:3, 3].tolist()
        return MarkerPose(
            marker_id=det.marker_id,
            position_s_m=(x, y, z),
            # T_s_p's rotation is a product of Rodrigues matrices: a rotation.
            quaternion_xyzw=quaternion_xyzw_from_matrix(T[:3, :3]),
            yaw_rad=yaw_from_rotation(T[:3, :3]),
            area_px=det.area_px,
            reprojection_error_px=sol.reprojection_error_px,
            rejected=rejected,
        )

    def _reject_outliers(self, solutions: dict[int, MarkerSolution]) -> set[int]:
        cfg = self.config
        rejected = {i for i, s in solutions.items()
                    if s.tilt_rad > math.radians(cfg.max_tilt_deg)}
        ids = [i for i in solutions if i not in rejected]
        if len(ids) < 2:
            return rejected
        positions = [solutions[i].T_s_p[:3, 3].tolist() for i in ids]
        yaws = [yaw_from_rotation(solutions[i].T_s_p[:3, :3]) for i in ids]
        if len(ids) == 2:
            # Two that disagree: trust the physically larger marker.
            k = max(range(2), key=lambda j: self.pattern.by_id[ids[j]].side_m)
            center, yaw_c = positions[k], yaws[k]
        else:
            center, yaw_c = _median_pose(positions, yaws)
        for i, p, y in zip(ids, positions, yaws, strict=True):
            if not self._agrees(p, y, center, yaw_c):
                rejected.add(i)
        return rejected

    def _agrees(self, position_s_m: Sequence[float], yaw_rad: float,
                center_s_m: Sequence[float], yaw_center_rad: float) -> bool:
        """True when a marker's own pattern pose (x, y, z in ``s``, m; yaw, rad) is within
        the outlier limits of a reference."""
        cfg = self.config
        height = abs(float(center_s_m[2]))
        limit_xy = cfg.outlier_distance_min_m + cfg.outlier_xy_fraction * height
        limit_z = cfg.outlier_distance_min_m + cfg.outlier_z_fraction * height
        dyaw = abs(math.remainder(yaw_rad - yaw_center_rad, 2 * math.pi))
        return bool(math.hypot(position_s_m[0] - center_s_m[0],
                               position_s_m[1] - center_s_m[1]) <= limit_xy
                    and abs(position_s_m[2] - center_s_m[2]) <= limit_z
                    and dyaw <= math.radians(cfg.outlier_yaw_deg))

    def _resolve_duplicates(self, duplicates: tuple[MarkerDetection, ...],
                            solutions: dict[int, MarkerSolution], rejected: set[int],
                            T_s_c: NDArray[np.float64], diagnostics: _Diagnostics
                            ) -> list[tuple[MarkerDetection, MarkerSolution]]:
        """Choose, for each id seen at several places, the one copy whose own pattern
        pose agrees with the markers seen once (not rejected); drop every copy when
        there is no such marker, or when none or several copies agree."""
        reference = [i for i in solutions if i not in rejected]
        if reference:
            center, yaw_c = _median_pose(
                [solutions[i].T_s_p[:3, 3].tolist() for i in reference],
                [yaw_from_rotation(solutions[i].T_s_p[:3, :3]) for i in reference])
        by_id: dict[int, list[MarkerDetection]] = {}
        for det in duplicates:
            by_id.setdefault(det.marker_id, []).append(det)
        chosen: list[tuple[MarkerDetection, MarkerSolution]] = []
        for marker_id, copies in sorted(by_id.items()):
            centres = tuple((round(float(c[0]), 1), round(float(c[1]), 1))
                            for c in (d.corners_px.mean(axis=0) for d in copies))
            if not reference:
                diagnostics.duplicates.append(DuplicateMarker(
                    marker_id, centres, None,
                    "dropped all copies: no marker seen once to tell the genuine one"))
                continue
            agreeing = []
            for k, det in enumerate(copies):
                sol = solve_marker(self.pattern.by_id[marker_id], det.corners_px, self.camera,
                                   T_s_c)
                if (sol is not None and sol.tilt_rad <= math.radians(self.config.max_tilt_deg)
                        and self._agrees(sol.T_s_p[:3, 3].tolist(),
                                         yaw_from_rotation(sol.T_s_p[:3, :3]), center, yaw_c)):
                    agreeing.append((k, det, sol))
            if len(agreeing) == 1:
                k, det, sol = agreeing[0]
                chosen.append((det, sol))
                action = f"kept the copy that agrees with markers {sorted(reference)}"
                diagnostics.duplicates.append(DuplicateMarker(marker_id, centres, centres[k],
                                                              action))
            else:
                why = "none agrees" if not agreeing else f"{len(agreeing)} agree"
                diagnostics.duplicates.append(DuplicateMarker(
                    marker_id, centres, None,
                    f"dropped all copies: {why} with markers {sorted(reference)}"))
        return chosen

    def _fit_board(self, used: list[MarkerDetection], T_s_c: NDArray[np.float64]
                   ) -> tuple[NDArray[np.float64], list[MarkerDetection], set[int],
                              NDArray[np.float64]]:
        """The board fit over ``used``, dropping the marker of largest RMS residual while
        it exceeds ``max_residual_px``: ``(T_s_p, used, dropped ids, used corners (4 n, 2))``."""
        dropped: set[int] = set()
        while True:
            points_p = self._points_p(used)
            pixels = np.vstack([d.corners_px for d in used])
            T_s_p, residuals = fit_level_pattern(points_p, pixels, self.camera, T_s_c)
            if len(used) < 2:
                return T_s_p, used, dropped, pixels
            squares = residuals * residuals
            per_marker = np.sqrt(squares.reshape(-1, 4).sum(axis=1) / 4.0)  # RMS per marker
            worst = int(per_marker.argmax())
            if per_marker[worst] <= self.config.max_residual_px:
                return T_s_p, used, dropped, pixels
            dropped.add(used[worst].marker_id)
            used = used[:worst] + used[worst + 1:]

    def _points_p(self, used: list[MarkerDetection]) -> NDArray[np.float64]:
        """The corners in ``p`` (4 n, 3) of these markers, stacked in their order (cached)."""
        ids = tuple(d.marker_id for d in used)
        points = self._stacked_corners_p.get(ids)
        if points is None:
            points = np.vstack([self._corners_p_by_id[i] for i in ids])
            points.setflags(write=False)
            if len(self._stacked_corners_p) < 4096:
                self._stacked_corners_p[ids] = points
        return points

    # -- tracking -----------------------------------------------------------------------------

    def _predict(self, estimate: PoseEstimate, T_s_p: NDArray[np.float64],
                 T_c_s: NDArray[np.float64], both_passes: bool) -> Prediction:
        """Project the whole pattern, at the last frame's pose in ``s`` (level ``T_s_p``),
        into this frame seen with this frame's camera pose (``T_c_s``: its own roll and
        pitch): a change of attitude between frames moves the pattern in the image by
        about the focal length times the angle (30 px for 3 degrees), which the window
        then need not cover. ``both_passes``: :attr:`Prediction.both_passes`."""
        T_c_p = T_c_s @ T_s_p
        pts = self._corners_p.reshape(-1, 3)
        P_c = pts @ T_c_p[:3, :3].T + T_c_p[:3, 3]
        if not P_c[:, 2].min() > 1e-3:  # also for NaN
            return Prediction(np.zeros((0, 2)), {}, frozenset(), both_passes)
        projected, _ = cv2.projectPoints(P_c.reshape(-1, 1, 3), _ZERO3, _ZERO3,
                                         self.camera.camera_matrix, self.camera.distortion)
        pixels = np.asarray(projected, dtype=np.float64).reshape(-1, 4, 2)  # CameraModel.project
        w, h = self.camera.width_px, self.camera.height_px
        ids = self._ids
        by_id = dict(zip(ids, pixels, strict=True))
        margin = 2.0
        inside = np.all((pixels >= margin) & (pixels <= (w - 1 - margin, h - 1 - margin)),
                        axis=(1, 2))
        inside_ids = {i for i, ok in zip(ids, inside.tolist(), strict=True) if ok}
        expected = frozenset(i for i in estimate.marker_ids if i in inside_ids)
        return Prediction(outline_px=pixels.reshape(-1, 2), marker_corners_px=by_id,
                          expected_ids=expected, both_passes=both_passes, corners_px=pixels)
