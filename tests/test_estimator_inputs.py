"""The estimator on inputs that used to fool or kill it: a marker id seen twice,
a marker whose IPPE solution is not finite, images of any dtype, size and content."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scenes import render_view

from perch.camera import CameraModel
from perch.geometry import relative_pose_from_transform, rotation_s_b, transform_from
from perch.messages import Attitude
from perch.pattern import PAPER_PATTERN
from perch.vision import PoseEstimator
from perch.vision.detect import MarkerDetector
from perch.vision.marker_pose import solve_marker

CAMERA = CameraModel.paper_default()


def _paste_marker(image: np.ndarray, marker_id: int, top_left: tuple[int, int],
                  side_px: int) -> np.ndarray:
    """A printed copy of a pattern marker, with its white quiet zone, pasted into ``image``."""
    out = image.copy()
    marker = cv2.aruco.generateImageMarker(PAPER_PATTERN.aruco_dictionary(), marker_id, side_px)
    x, y = top_left
    quiet = side_px // 8
    out[y - quiet:y + side_px + quiet, x - quiet:x + side_px + quiet] = 255
    out[y:y + side_px, x:x + side_px] = marker
    return out


def _position_error_m(view, estimate) -> float:
    truth = relative_pose_from_transform(view.T_s_p)
    est = estimate.pattern_in_stabilized
    return math.dist((est.x_m, est.y_m, est.z_m), (truth.x_m, truth.y_m, truth.z_m))


# -- a marker id seen twice --------------------------------------------------------------------


@pytest.mark.parametrize("height_m", [2.5, 3.0])
def test_a_pasted_copy_of_a_marker_does_not_move_the_pose(height_m):
    """A larger printed copy of 946 in a corner: the old detector kept the larger copy and
    the pose jumped 0.9 m (at 3 m, 227 alone was then 'rejected'). The copy that agrees
    with the markers seen once is kept, and the result says so."""
    view = render_view(height_m, yaw_rad=0.4, x_m=0.05)
    image = _paste_marker(view.image, 946, (22, 22), 96)
    result = PoseEstimator(CAMERA).process(image, view.attitude)
    est = result.estimate
    assert est is not None, result.reason
    assert _position_error_m(view, est) < 0.01 * height_m
    assert 946 in est.marker_ids and 946 not in est.rejected_ids
    (dup,) = result.duplicates
    assert dup.marker_id == 946 and len(dup.copies_px) == 2
    assert (69.5, 69.5) in dup.copies_px  # the pasted copy's centre
    assert dup.kept_px is not None and math.dist(dup.kept_px, (69.5, 69.5)) > 100
    assert dup.action.startswith("kept the copy that agrees with markers")


def test_copies_with_no_other_marker_are_all_dropped_with_the_reason():
    blank = np.full((480, 848), 128, np.uint8)
    image = _paste_marker(_paste_marker(blank, 946, (100, 100), 90), 946, (500, 200), 120)
    result = PoseEstimator(CAMERA).process(image, Attitude.level())
    assert result.estimate is None
    assert "seen at several places [946]" in (result.reason or "")
    (dup,) = result.duplicates
    assert dup.kept_px is None and len(dup.copies_px) == 2
    assert dup.action.startswith("dropped all copies")


def test_copies_that_both_disagree_are_all_dropped():
    """Two pasted copies of 946 and the genuine one hidden (with parts of its neighbours):
    both copies disagree with what is left of the pattern."""
    view = render_view(2.0, yaw_rad=0.4)
    estimator = PoseEstimator(CAMERA)
    genuine = estimator.process(view.image, view.attitude).detections
    corners = next(m.corners_px for m in genuine.markers if m.marker_id == 946)
    image = view.image.copy()
    lo, hi = corners.min(axis=0).astype(int) - 2, corners.max(axis=0).astype(int) + 3
    image[lo[1]:hi[1], lo[0]:hi[0]] = 128  # hide the genuine 946
    image = _paste_marker(_paste_marker(image, 946, (40, 40), 80), 946, (700, 330), 80)
    estimator.reset()
    result = estimator.process(image, view.attitude)
    assert result.estimate is not None and 946 not in result.estimate.marker_ids
    assert _position_error_m(view, result.estimate) < 0.05  # a copy would be ~1 m off
    (dup,) = result.duplicates
    assert dup.kept_px is None and "none agrees" in dup.action


def test_one_marker_found_twice_over_itself_is_one_marker():
    """Two outlines of the same printed marker (centres 1 px apart) are not a duplicate."""
    detector = MarkerDetector(PAPER_PATTERN)
    square = np.array([[100.0, 100.0], [160.0, 100.0], [160.0, 160.0], [100.0, 160.0]])
    larger = square + np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    found = detector._split([square, larger], [946, 946], "full")
    assert found.duplicates == () and found.ids == (946,)
    assert found.markers[0].corners_px[0].tolist() == [99.0, 99.0]  # the larger outline
    apart = detector._split([square, square + 200.0], [946, 946], "full")
    assert apart.markers == () and len(apart.duplicates) == 2


# -- a marker whose IPPE solution is not finite --------------------------------------------


def _ippe(marker_id: int, corners_px: np.ndarray) -> list[bool]:
    """Which of IPPE_SQUARE's solutions are finite."""
    _, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        PAPER_PATTERN.by_id[marker_id].corners_i(), corners_px.reshape(4, 1, 2),
        CAMERA.camera_matrix, CAMERA.distortion, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    return [bool(np.isfinite(r).all() and np.isfinite(t).all())
            for r, t in zip(rvecs, tvecs, strict=True)]


T_S_C_LEVEL = transform_from(rotation_s_b(Attitude.level()), [0.0, 0.0, 0.0]) @ CAMERA.T_b_c


def test_a_nonfinite_ippe_solution_is_dropped_and_the_finite_one_kept():
    """946 exactly square in normalized coordinates and axis-aligned (straight above,
    level, yaw 0): IPPE's first solution is NaN with success; it used to be kept."""
    fx, fy = CAMERA.camera_matrix[0, 0], CAMERA.camera_matrix[1, 1]
    x0, y0, w = 423.5, 100.0, 100.0
    h = w * fy / fx
    corners = np.array([[x0, y0 + h], [x0, y0], [x0 + w, y0], [x0 + w, y0 + h]])
    assert _ippe(946, corners) == [False, True]  # OpenCV's NaN "success"
    sol = solve_marker(PAPER_PATTERN.by_id[946], corners, CAMERA, T_S_C_LEVEL)
    assert sol is not None
    assert np.isfinite(sol.T_s_p).all() and math.isfinite(sol.tilt_rad)


def test_a_marker_with_no_finite_ippe_solution_is_none():
    """946's corners as the renderer draws them at 2.2 m straight above, yaw 0."""
    x0, y0, x1, y1 = 423.40579212454213, 210.01948924731184, 481.61855158730145, 268.9805107526882
    corners = np.array([[x0, y1], [x0, y0], [x1, y0], [x1, y1]])
    assert _ippe(946, corners) == [False, False]
    assert solve_marker(PAPER_PATTERN.by_id[946], corners, CAMERA, T_S_C_LEVEL) is None


def test_a_rendered_frame_with_one_nonfinite_marker_keeps_the_others():
    """Straight above, level, yaw 0 at 2.2 m: 946's corners come out exactly square and
    IPPE returns NaN; the frame used to die with 'SVD did not converge'."""
    view = render_view(2.2)
    result = PoseEstimator(CAMERA).process(view.image, view.attitude)
    assert result.unsolved_ids == (946,)
    assert result.estimate is not None, result.reason
    assert 946 not in result.estimate.marker_ids
    assert set(result.estimate.marker_ids) >= {227}
    assert _position_error_m(view, result.estimate) < 0.02
