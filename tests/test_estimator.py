"""The estimator against rendered images with ground truth."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scenes import render_view, yaw_error_rad

from perch.camera import CameraModel
from perch.geometry import relative_pose_from_transform
from perch.messages import Attitude
from perch.pattern import PAPER_PATTERN, Marker, Pattern
from perch.vision import EstimatorConfig, PoseEstimator
from perch.vision.detect import MarkerDetector

CAMERA = CameraModel.paper_default()


def random_poses(n: int, seed: int, heights=(1.0, 4.0), tilt_deg=20.0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        h = float(rng.uniform(*heights))
        yield dict(height_m=h, x_m=float(rng.uniform(-0.1, 0.1) * h),
                   y_m=float(rng.uniform(-0.1, 0.1) * h),
                   yaw_rad=float(rng.uniform(-math.pi, math.pi)),
                   roll_rad=math.radians(float(rng.uniform(-tilt_deg, tilt_deg))) * 0.5,
                   pitch_rad=math.radians(float(rng.uniform(-tilt_deg, tilt_deg))) * 0.5)


def _errors(method: str, n: int, seed: int, noise: float = 1.0):
    estimator = PoseEstimator(CAMERA, config=EstimatorConfig(method=method))
    pos, yaw = [], []
    for k, pose in enumerate(random_poses(n, seed)):
        view = render_view(**pose, noise_sigma=noise, seed=k)
        estimator.reset()
        result = estimator.process(view.image, view.attitude)
        assert result.estimate is not None, (pose, result.reason)
        truth = relative_pose_from_transform(view.T_s_p)
        est = result.estimate.pattern_in_stabilized
        pos.append(math.dist((est.x_m, est.y_m, est.z_m), (truth.x_m, truth.y_m, truth.z_m))
                   / view.height_m)
        yaw.append(math.degrees(yaw_error_rad(est.yaw_rad, truth.yaw_rad)))
    return np.array(pos), np.array(yaw)


def test_board_method_accuracy_over_many_poses():
    pos, yaw = _errors("board", 24, seed=1)
    # Position within 1 % of the height and yaw within 1 degree, for every pose.
    assert pos.max() < 0.01, pos
    assert yaw.max() < 1.0, yaw


def test_paper_method_accuracy_over_many_poses():
    pos, yaw = _errors("paper", 24, seed=2)
    assert np.median(pos) < 0.01 and pos.max() < 0.03, pos
    assert np.median(yaw) < 1.0 and yaw.max() < 3.0, yaw


def test_views_are_inverse_and_metadata_filled():
    view = render_view(2.0, x_m=0.1, y_m=-0.2, yaw_rad=1.0, roll_rad=0.1, pitch_rad=-0.05,
                       t_s=12.5)
    est = PoseEstimator(CAMERA).process(view.image, view.attitude).estimate
    assert est is not None
    assert est.t_s == 12.5
    assert set(est.marker_ids) == {55, 168, 227, 946}
    assert len(est.marker_areas_px) == 4 and all(a > 0 for a in est.marker_areas_px)
    assert 0 < est.reprojection_error_px < 1.0
    u, s = est.uav_in_pattern, est.pattern_in_stabilized
    assert u.z_m == pytest.approx(2.0, abs=0.02) and s.z_m < 0
    assert u.x_m == pytest.approx(0.1, abs=0.02) and u.y_m == pytest.approx(-0.2, abs=0.02)
    assert u.yaw_rad == pytest.approx(1.0, abs=0.01)
    assert math.remainder(u.yaw_rad + s.yaw_rad, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_attitude_sign_matters():
    """With the wrong roll sign the estimate moves by about 2 h tan(roll)."""
    view = render_view(2.0, roll_rad=math.radians(10))
    good = PoseEstimator(CAMERA).process(view.image, view.attitude).estimate
    wrong = PoseEstimator(CAMERA).process(view.image, Attitude(0.0, -view.attitude.roll_rad, 0.0))
    assert good is not None and wrong.estimate is not None
    assert abs(good.uav_in_pattern.y_m) < 0.02
    assert abs(wrong.estimate.uav_in_pattern.y_m) > 0.5


def test_gravity_check_keeps_the_level_ippe_solution():
    """Head-on views of small markers: IPPE's best-fitting solution is often the
    tilted mirror one (the flip); the kept one is the level one."""
    from perch.geometry import rotation_s_b, transform_from
    from perch.vision.marker_pose import solve_marker

    estimator = PoseEstimator(CAMERA)
    kept, naive = [], []
    for k, pose in enumerate(random_poses(12, seed=5, heights=(1.0, 1.6), tilt_deg=4.0)):
        view = render_view(**pose, noise_sigma=2.0, seed=k)
        detections = estimator.detector.detect_full(view.image)
        T_s_c = transform_from(rotation_s_b(view.attitude), [0, 0, 0]) @ CAMERA.T_b_c
        for det in detections.markers:
            marker = PAPER_PATTERN.by_id[det.marker_id]
            sol = solve_marker(marker, det.corners_px, CAMERA, T_s_c)
            assert sol is not None
            _, rvecs, _, _ = cv2.solvePnPGeneric(
                marker.corners_i(), det.corners_px.reshape(4, 1, 2), CAMERA.camera_matrix,
                CAMERA.distortion, flags=cv2.SOLVEPNP_IPPE_SQUARE)
            R_s_i = T_s_c[:3, :3] @ cv2.Rodrigues(rvecs[0])[0]
            kept.append(math.degrees(sol.tilt_rad))
            naive.append(math.degrees(math.acos(min(1.0, R_s_i[2, 2]))))
    kept_a, naive_a = np.array(kept), np.array(naive)
    assert np.all(kept_a <= naive_a + 1e-9)
    assert np.median(kept_a) < 4.0, np.median(kept_a)
    # The flip happens: some best-fitting solutions are tilted far more than the kept ones.
    assert np.sum(naive_a > kept_a + 5.0) >= 3, list(zip(kept, naive, strict=True))


def test_no_pattern_gives_no_estimate_with_reason():
    blank = np.full((480, 848), 128, np.uint8)
    result = PoseEstimator(CAMERA).process(blank, Attitude.level())
    assert result.estimate is None
    assert result.reason == "no pattern marker detected"


def test_unknown_marker_is_ignored_and_counted():
    view = render_view(1.5)
    image = view.image.copy()
    marker = cv2.aruco.generateImageMarker(PAPER_PATTERN.aruco_dictionary(), 7, 60)
    image[20:80, 20:80] = 255
    image[30:70, 30:70] = cv2.resize(marker, (40, 40), interpolation=cv2.INTER_AREA)
    result = PoseEstimator(CAMERA).process(image, view.attitude)
    assert result.detections.unknown_ids == (7,)
    assert result.estimate is not None and 7 not in result.estimate.marker_ids
    assert result.estimate.uav_in_pattern.z_m == pytest.approx(1.5, abs=0.02)


def test_a_marker_that_disagrees_is_rejected():
    """The estimator believes marker 227 is 5 cm off: it is rejected as an outlier."""
    moved = Pattern(tuple(Marker(m.marker_id, m.side_m, m.x_m + (0.05 if m.marker_id == 227
                                                                 else 0.0), m.y_m)
                          for m in PAPER_PATTERN.markers))
    view = render_view(1.2, yaw_rad=0.4)
    for method in ("board", "paper"):
        est = PoseEstimator(CAMERA, moved, EstimatorConfig(method=method)).process(
            view.image, view.attitude).estimate
        assert est is not None
        assert est.rejected_ids == (227,), method
        assert 227 not in est.marker_ids
        tolerance_m = 0.01 if method == "board" else 0.03
        assert est.uav_in_pattern.x_m == pytest.approx(0.0, abs=tolerance_m)


def test_colour_and_gray_images_agree():
    view = render_view(2.5, yaw_rad=-2.0)
    colour = cv2.cvtColor(view.image, cv2.COLOR_GRAY2BGR)
    a = PoseEstimator(CAMERA).process(view.image, view.attitude).estimate
    b = PoseEstimator(CAMERA).process(colour, view.attitude).estimate
    assert a is not None and b is not None
    assert a.pattern_in_stabilized == b.pattern_in_stabilized


def test_bad_images_are_refused_with_a_message():
    est = PoseEstimator(CAMERA)
    with pytest.raises(ValueError, match="640x480"):
        est.process(np.zeros((480, 640), np.uint8), Attitude.level())
    with pytest.raises(ValueError, match="uint8"):
        est.process(np.zeros((480, 848), np.float32), Attitude.level())
    with pytest.raises(ValueError, match="shape"):
        est.process(np.zeros((480, 848, 2), np.uint8), Attitude.level())
    with pytest.raises(ValueError):
        Attitude(0.0, float("nan"), 0.0)


def test_tracking_finds_everything_a_full_detection_finds():
    """A descending, turning, drifting sequence: tracking never misses a marker."""
    estimator = PoseEstimator(CAMERA)
    plain = MarkerDetector(PAPER_PATTERN)
    strategies = set()
    for k in range(40):
        t = k / 30.0
        view = render_view(3.5 - 2.8 * t, x_m=0.3 * math.sin(2 * t), y_m=0.2 * t,
                           yaw_rad=1.5 * t, roll_rad=0.1 * math.sin(5 * t),
                           pitch_rad=0.08 * math.cos(4 * t), noise_sigma=2.0, seed=k)
        result = estimator.process(view.image, view.attitude)
        strategies.add(result.detections.strategy)
        full = plain.detect_full(view.image)
        assert set(full.ids) <= set(result.detections.ids), (k, full.ids, result.detections)
    assert {"roi", "full"} <= strategies or "roi" in strategies


def test_far_pattern_detected_with_upsampling():
    """At 9 m the small markers merge; tracking with upsampling still gives a pose."""
    estimator = PoseEstimator(CAMERA)
    found = 0
    for k in range(6):
        view = render_view(9.0, yaw_rad=0.2 * k, noise_sigma=1.0, seed=k)
        result = estimator.process(view.image, view.attitude)
        if result.estimate is not None:
            found += 1
            assert result.estimate.uav_in_pattern.z_m == pytest.approx(9.0, rel=0.02)
    assert found >= 5
