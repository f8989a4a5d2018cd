"""Low-altitude speed path (issue 14): the tracked window detected at a half or a
quarter of the resolution, its corners refined at full resolution, and the edge
refinement that makes that possible (samples at most 1 px apart across an edge).

Ground truth is the renderer's: the pattern's corners projected with the true pose.
Markers 55 and 168 are left out of the corner checks: their facing corners sit
2.95 mm apart (DESIGN.md, errata), and the search across those edges reaches into
the neighbour whatever the path.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scenes import render_view

from perch.camera import CameraModel
from perch.geometry import invert_transform, rotation_s_b, transform_from
from perch.pattern import PAPER_PATTERN
from perch.vision import DetectorConfig, EstimatorConfig, PoseEstimator
from perch.vision.refine import refine_markers_from_edges

CAMERA = CameraModel.paper_default()
FREE_IDS = (227, 946)  # markers with white all around them


def _true_corners_px(view) -> dict[int, np.ndarray]:
    T_s_c = transform_from(rotation_s_b(view.attitude), [0.0, 0.0, 0.0]) @ CAMERA.T_b_c
    T_c_p = invert_transform(T_s_c) @ view.T_s_p
    return {m.marker_id: CAMERA.project(m.corners_p() @ T_c_p[:3, :3].T + T_c_p[:3, 3])
            for m in PAPER_PATTERN.markers}


def _inside(corners_px: np.ndarray, margin_px: float = 3.0) -> bool:
    return bool((corners_px >= margin_px).all()
                and (corners_px <= (CAMERA.width_px - 1 - margin_px,
                                    CAMERA.height_px - 1 - margin_px)).all())


def _views(height_m: float, n: int = 4, x_m: float = 0.0, y_m: float = 0.0):
    return [render_view(height_m * (1 + 0.02 * k), x_m=x_m + 0.01 * k, y_m=y_m,
                        yaw_rad=0.3 + 0.1 * k,
                        roll_rad=0.03 * math.sin(k), noise_sigma=2.0, seed=k)
            for k in range(n)]


@pytest.mark.parametrize(("height_m", "x_m", "y_m", "factor"),
                         [(0.8, 0.0, 0.0, 2), (0.42, 0.0735, 0.1053, 4)])
def test_downscaled_window_corners_are_the_true_corners(height_m, x_m, y_m, factor):
    # At 0.8 m over the pattern's origin 55's side is about 46 px, the smallest: a
    # half-size window. At 0.42 m over marker 227, 55 (88 px), 168 and 227 are in
    # view: a quarter-size one.
    views = _views(height_m, x_m=x_m, y_m=y_m)
    est = PoseEstimator(CAMERA)
    factors: list[int] = []
    downscale_factor = est.detector._downscale_factor

    def spy(smallest_side_px: float) -> int:
        factors.append(downscale_factor(smallest_side_px))
        return factors[-1]

    est.detector._downscale_factor = spy  # type: ignore[method-assign]
    full = PoseEstimator(CAMERA, config=EstimatorConfig(
        detector=DetectorConfig(downscale_above_px=0.0)))
    checked = 0
    for k, view in enumerate(views):
        result = est.process(view.image, view.attitude)
        reference = full.process(view.image, view.attitude)
        if k == 0:
            continue  # the first frame is a full-image search
        assert result.detections.strategy == "roi-down"
        assert factors[-1] == factor
        assert reference.detections.strategy == "roi"
        truth = _true_corners_px(view)
        for m in result.detections.markers:
            if m.marker_id in FREE_IDS and _inside(truth[m.marker_id]):
                assert np.abs(m.corners_px - truth[m.marker_id]).max() < 0.3, m.marker_id
                checked += 1
        a, b = result.estimate.pattern_in_stabilized, reference.estimate.pattern_in_stabilized
        assert math.dist((a.x_m, a.y_m, a.z_m), (b.x_m, b.y_m, b.z_m)) < 1.5e-3 * height_m
        assert abs(math.remainder(a.yaw_rad - b.yaw_rad, 2 * math.pi)) < math.radians(0.1)
    assert checked >= 2


def test_downscale_factor_follows_the_smallest_marker():
    est = PoseEstimator(CAMERA, config=EstimatorConfig(
        detector=DetectorConfig(downscale_above_px=40.0)))
    factors = [est.detector._downscale_factor(s) for s in (10.0, 40.0, 41.0, 80.0, 81.0, 300.0)]
    assert factors == [1, 1, 2, 2, 4, 4]
    off = PoseEstimator(CAMERA, config=EstimatorConfig(
        detector=DetectorConfig(downscale_above_px=0.0)))
    assert off.detector._downscale_factor(500.0) == 1


@pytest.mark.parametrize("height_m", [0.45, 0.6, 1.0, 2.0])
def test_edge_refinement_converges_from_corners_3_px_off(height_m):
    # Before the samples across an edge were capped at 1 px apart, the refined
    # corners of large markers depended on where they started: 1 to 2.7 px RMS
    # off the truth at 0.35 to 0.6 m, 0.3 px at 1 m.
    rng = np.random.default_rng(0)
    errors = []
    for view in _views(height_m, n=3, x_m=0.04, y_m=0.0):
        truth = _true_corners_px(view)
        for marker_id in FREE_IDS:
            c = truth[marker_id]
            if not _inside(c):
                continue
            start = c + rng.uniform(-3.0, 3.0, c.shape)
            refined = refine_markers_from_edges(view.image, start[None], 6)[0]
            errors.append(float(np.sqrt(((refined - c) ** 2).sum(axis=1).mean())))
    assert len(errors) >= 2
    assert max(errors) < 0.3, errors
