"""The tracked window's second threshold pass (issue 14): run on the first tracked
frame and every ``second_pass_every_frames``-th, and whenever the first pass misses
a marker found the frame before; otherwise the first pass alone."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scenes import render_view

from perch.camera import CameraModel
from perch.vision import DetectorConfig, EstimatorConfig, PoseEstimator

CAMERA = CameraModel.paper_default()


def _sequence(n: int = 8, height_m: float = 2.5):
    return [render_view(height_m, x_m=0.01 * k, yaw_rad=0.05 * k,
                        roll_rad=0.02 * math.sin(k), noise_sigma=2.0, seed=k) for k in range(n)]


def _spy_runs(est: PoseEstimator, fail_first_single: bool = False) -> list[tuple]:
    """Record each ArUco call (threshold window, passes); optionally make the first
    single-pass call of each frame find nothing."""
    calls: list[tuple] = []
    real = est.detector._run

    def run(gray, min_perimeter_px, threshold_window_px=None, passes=2, **kw):
        calls.append((threshold_window_px, passes))
        if fail_first_single and passes == 1 and threshold_window_px is not None and (
                len(calls) < 2 or calls[-2][1] != 1):
            return [], []
        return real(gray, min_perimeter_px, threshold_window_px, passes, **kw)

    est.detector._run = run  # type: ignore[method-assign]
    return calls


def test_second_pass_on_the_first_tracked_frame_and_every_nth():
    est = PoseEstimator(CAMERA, config=EstimatorConfig(
        detector=DetectorConfig(second_pass_every_frames=3)))
    calls = _spy_runs(est)
    per_frame = []
    for view in _sequence(8):
        calls.clear()
        result = est.process(view.image, view.attitude)
        assert result.estimate is not None
        per_frame.append((result.detections.strategy, [p for _, p in calls]))
    assert per_frame[0] == ("full", [2])
    # Tracked frames 1, 4, 7 (the first and every 3rd): both passes in one call.
    assert [p for _, p in per_frame[1:]] == [[2], [1], [1], [2], [1], [1], [2]]
    assert {s for s, _ in per_frame[1:]} == {"roi"}


def test_single_pass_gives_the_two_pass_markers_and_pose():
    fast = PoseEstimator(CAMERA)
    both = PoseEstimator(CAMERA, config=EstimatorConfig(
        detector=DetectorConfig(second_pass_every_frames=1)))
    for view in _sequence(6):
        a = fast.process(view.image, view.attitude).estimate
        b = both.process(view.image, view.attitude).estimate
        assert a.marker_ids == b.marker_ids
        pa, pb = a.pattern_in_stabilized, b.pattern_in_stabilized
        assert math.dist((pa.x_m, pa.y_m, pa.z_m), (pb.x_m, pb.y_m, pb.z_m)) < 1.5e-3 * 2.5
        assert abs(math.remainder(pa.yaw_rad - pb.yaw_rad, 2 * math.pi)) < math.radians(0.1)


def test_a_marker_missed_by_the_first_pass_brings_the_second():
    est = PoseEstimator(CAMERA)
    views = _sequence(3)
    est.process(views[0].image, views[0].attitude)
    est.process(views[1].image, views[1].attitude)  # first tracked frame: both passes
    calls = _spy_runs(est, fail_first_single=True)
    result = est.process(views[2].image, views[2].attitude)
    (w1, p1), (w2, p2) = calls
    assert (p1, p2) == (1, 1) and w2 == w1 + 10
    assert result.detections.strategy == "roi"
    assert result.estimate is not None and len(result.estimate.marker_ids) >= 2


@pytest.mark.parametrize("value", [0, -1, 2.5, True])
def test_bad_second_pass_setting_is_refused_by_name(value):
    with pytest.raises(ValueError, match="second_pass_every_frames"):
        DetectorConfig(second_pass_every_frames=value)


def test_reset_restarts_the_second_pass_count():
    est = PoseEstimator(CAMERA, config=EstimatorConfig(
        detector=DetectorConfig(second_pass_every_frames=4)))
    views = _sequence(4)
    for view in views[:3]:
        est.process(view.image, view.attitude)
    est.reset()
    calls = _spy_runs(est)
    est.process(views[0].image, views[0].attitude)  # full search
    calls.clear()
    est.process(views[1].image, views[1].attitude)
    assert [p for _, p in calls] == [2]
    assert np.isfinite(est._last.pattern_in_stabilized.z_m)
