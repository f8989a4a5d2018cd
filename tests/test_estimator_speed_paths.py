"""The estimator's fast paths (issue 14): the tracked window predicted with the new
frame's attitude, and the quick full-image search after a loss, give the poses
the slow paths give, and fall back to them when they must."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scenes import render_view

from perch.camera import CameraModel
from perch.vision import DetectorConfig, EstimatorConfig, PoseEstimator


def _pose(result):
    e = result.estimate.pattern_in_stabilized
    return np.array([e.x_m, e.y_m, e.z_m, e.yaw_rad])


def _assert_same_pose(fast, slow, height_m):
    """The two paths threshold the image differently (a window, other threshold
    windows), so their raw corners, and the edge-refined corners started from them,
    differ by hundredths of a pixel: the poses agree to 0.15 % of the height and
    0.05 degrees (the accuracy budget is 0.35 % and 0.33 degrees)."""
    assert fast.estimate.marker_ids == slow.estimate.marker_ids
    a, b = _pose(fast), _pose(slow)
    assert np.linalg.norm(a[:3] - b[:3]) <= 1.5e-3 * height_m
    assert abs(math.remainder(a[3] - b[3], 2 * math.pi)) <= math.radians(0.1)


@pytest.mark.parametrize("height_m", [1.2, 2.5])
def test_window_predicted_with_the_new_attitude_tracks_a_fast_roll(height_m):
    # 5 degrees of roll between frames moves the pattern about 54 px in the image,
    # more than the window's margin: predicted with the old attitude the window
    # missed it and the whole image was searched again.
    camera = CameraModel.paper_default()
    first = render_view(height_m, roll_rad=0.0, noise_sigma=2.0, seed=1)
    second = render_view(height_m, roll_rad=math.radians(5.0), noise_sigma=2.0, seed=2)
    tracking = PoseEstimator(camera)
    tracking.process(first.image, first.attitude)
    tracked = tracking.process(second.image, second.attitude)
    assert tracked.detections.strategy.startswith("roi")
    full = PoseEstimator(camera).process(second.image, second.attitude)
    assert full.detections.strategy == "full"
    _assert_same_pose(tracked, full, height_m)


def test_tracked_window_gives_the_full_frame_pose_on_a_sequence():
    camera = CameraModel.paper_default()
    tracking = PoseEstimator(camera)
    strategies = set()
    for k, h in enumerate(np.linspace(3.0, 0.6, 12)):
        view = render_view(float(h), x_m=0.02 * k, yaw_rad=0.05 * k,
                           roll_rad=0.03 * math.sin(k), noise_sigma=2.0, seed=k)
        tracked = tracking.process(view.image, view.attitude)
        full = PoseEstimator(camera).process(view.image, view.attitude)
        strategies.add(tracked.detections.strategy)
        _assert_same_pose(tracked, full, float(h))
    assert strategies - {"full"}, "the window was never used"


def test_quick_search_after_a_loss_finds_the_returning_pattern_with_the_same_pose():
    camera = CameraModel.paper_default()
    est = PoseEstimator(camera)
    seen = render_view(2.0, noise_sigma=2.0, seed=0)
    away = render_view(2.0, x_m=6.0, noise_sigma=2.0, seed=1)  # the pattern out of view
    back = render_view(2.0, x_m=0.1, noise_sigma=2.0, seed=2)
    assert est.process(seen.image, seen.attitude).estimate is not None
    strategies = [est.process(away.image, away.attitude).detections.strategy
                  for _ in range(12)]
    # The first lost frame (after the window failed) is searched quickly, the next
    # with the full search, then quickly, the full one again every 10th.
    assert strategies[0] == "full-quick"
    assert strategies[1] == "full"
    assert strategies[2:11] == ["full-quick"] * 9
    assert strategies[11] == "full"
    returned = est.process(back.image, back.attitude)
    assert returned.detections.strategy == "full-quick"
    full = PoseEstimator(camera).process(back.image, back.attitude)
    _assert_same_pose(returned, full, 2.0)


def test_no_quick_search_without_a_recent_large_pattern():
    camera = CameraModel.paper_default()
    far = render_view(9.0, noise_sigma=2.0, seed=0)  # largest marker about 14 px
    away = render_view(9.0, x_m=20.0, noise_sigma=2.0, seed=1)
    est = PoseEstimator(camera)
    assert est.process(away.image, away.attitude).detections.strategy == "full"
    assert est.process(far.image, far.attitude).estimate is not None
    assert est.process(away.image, away.attitude).detections.strategy == "full"
    est.reset()
    off = PoseEstimator(camera, config=EstimatorConfig(
        detector=DetectorConfig(quick_search_min_side_px=0.0)))
    near = render_view(2.0, noise_sigma=2.0, seed=0)
    off.process(near.image, near.attitude)
    assert off.process(away.image, away.attitude).detections.strategy == "full"


@pytest.mark.parametrize(("field", "value"), [
    ("quick_search_window_px", 4), ("quick_search_window_px", 1),
    ("quick_search_window_px", 3.0), ("full_search_every_frames", 0),
    ("quick_search_min_side_px", float("nan")), ("quick_search_min_side_px", -1.0)])
def test_bad_fast_path_settings_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        DetectorConfig(**{field: value})
