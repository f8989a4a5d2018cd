"""Acquisition before the pattern is first seen (issue 14): an empty view costs a
quick full-image search (one threshold window, constant 15) except on the first
frame and every ``full_search_every_frames``-th, which get the full search."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scenes import render_view

from perch.camera import CameraModel
from perch.vision import DetectorConfig, EstimatorConfig, PoseEstimator

CAMERA = CameraModel.paper_default()


def _pose(result):
    e = result.estimate.pattern_in_stabilized
    return np.array([e.x_m, e.y_m, e.z_m, e.yaw_rad])


def test_empty_views_before_the_first_sighting_are_searched_quickly():
    away = render_view(3.0, x_m=8.0, noise_sigma=2.0, seed=1)  # the pattern out of view
    est = PoseEstimator(CAMERA)
    strategies = [est.process(away.image, away.attitude).detections.strategy
                  for _ in range(21)]
    assert strategies[0] == "full"
    assert strategies[1:10] == ["full-quick"] * 9
    assert strategies[10] == "full"
    assert strategies[11:20] == ["full-quick"] * 9
    assert strategies[20] == "full"
    est.reset()  # forgets the count too: the next frame is searched whole
    assert est.process(away.image, away.attitude).detections.strategy == "full"


def test_a_pattern_coming_into_view_is_found_by_the_quick_search_with_the_full_pose():
    away = render_view(3.0, x_m=8.0, noise_sigma=2.0, seed=1)
    back = render_view(3.0, x_m=0.3, yaw_rad=0.4, noise_sigma=2.0, seed=2)
    est = PoseEstimator(CAMERA)
    est.process(away.image, away.attitude)
    found = est.process(back.image, back.attitude)
    assert found.detections.strategy == "full-quick"
    full = PoseEstimator(CAMERA).process(back.image, back.attitude)
    assert full.detections.strategy == "full"
    # The quick search may find more (here 55 and 168, merged at 3 m in the wider
    # threshold windows), never fewer.
    assert set(full.estimate.marker_ids) <= set(found.estimate.marker_ids)
    a, b = _pose(found), _pose(full)
    assert np.linalg.norm(a[:3] - b[:3]) <= 1.5e-3 * 3.0
    assert abs(math.remainder(a[3] - b[3], 2 * math.pi)) <= math.radians(0.1)


def test_a_far_pattern_waits_for_the_periodic_full_search():
    # At 12 m the largest marker is about 11 px, under the quick search's sure reach
    # (17 px): on this frame only the full search finds it, on the 10th frame.
    away = render_view(12.0, x_m=30.0, noise_sigma=2.0, seed=1)
    far = render_view(12.0, noise_sigma=2.0, seed=3)
    est = PoseEstimator(CAMERA)
    est.process(away.image, away.attitude)
    results = [est.process(far.image, far.attitude) for _ in range(10)]
    assert [r.detections.strategy for r in results] == ["full-quick"] * 9 + ["full"]
    assert all(r.estimate is None for r in results[:-1])
    assert results[-1].estimate is not None
    assert PoseEstimator(CAMERA).process(far.image, far.attitude).estimate is not None


def test_quick_acquisition_off_searches_every_empty_view_whole():
    away = render_view(3.0, x_m=8.0, noise_sigma=2.0, seed=1)
    est = PoseEstimator(CAMERA, config=EstimatorConfig(
        detector=DetectorConfig(quick_acquisition=False)))
    assert {est.process(away.image, away.attitude).detections.strategy
            for _ in range(4)} == {"full"}
    no_quick = PoseEstimator(CAMERA, config=EstimatorConfig(
        detector=DetectorConfig(quick_search_min_side_px=0.0)))
    assert {no_quick.process(away.image, away.attitude).detections.strategy
            for _ in range(4)} == {"full"}


@pytest.mark.parametrize(("field", "value"), [
    ("quick_acquisition", 1), ("quick_acquisition", "yes"), ("tracking", None),
    ("quick_search_threshold_constant", -1.0),
    ("quick_search_threshold_constant", float("inf"))])
def test_bad_acquisition_settings_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        DetectorConfig(**{field: value})
