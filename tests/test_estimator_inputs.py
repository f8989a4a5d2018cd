"""The estimator on inputs that used to fool or kill it: a marker id seen twice,
a marker whose IPPE solution is not finite, images of any dtype, size and content."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scenes import render_view

from perch.camera import CameraModel
from perch.geometry import relative_pose_from_transform, rotation_s_b, transform_from
from perch.messages import Attitude
from perch.pattern import PAPER_PATTERN
from perch.vision import PoseEstimator
from perch.vision.detect import MarkerDetector
from perch.vision.image import uint8_from_image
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
    if _ippe(946, corners) != [False, True]:  # OpenCV 4.x's NaN "success"
        pytest.skip(f"OpenCV {cv2.__version__}'s IPPE_SQUARE gives two finite solutions "
                    "for this exactly square marker (the NaN is OpenCV 4's); "
                    "test_a_nan_first_solution_is_dropped_on_any_opencv covers the rule")
    sol = solve_marker(PAPER_PATTERN.by_id[946], corners, CAMERA, T_S_C_LEVEL)
    assert sol is not None
    assert np.isfinite(sol.T_s_p).all() and math.isfinite(sol.tilt_rad)


def test_a_nan_first_solution_is_dropped_on_any_opencv(monkeypatch: pytest.MonkeyPatch) -> None:
    """What OpenCV 4.x's IPPE_SQUARE returns for an exactly square, axis-aligned marker
    (a NaN first solution with success), fed to solve_marker on any OpenCV version: the
    NaN one is dropped and the finite one kept."""
    fx, fy = CAMERA.camera_matrix[0, 0], CAMERA.camera_matrix[1, 1]
    x0, y0, w = 423.5, 100.0, 100.0
    h = w * fy / fx
    corners = np.array([[x0, y0 + h], [x0, y0], [x0 + w, y0], [x0 + w, y0 + h]])
    real = cv2.solvePnPGeneric

    def nan_first(*args: object, **kwargs: object) -> tuple[object, ...]:
        n, rvecs, tvecs, errors = real(*args, **kwargs)
        return (n, (np.full((3, 1), np.nan), *rvecs[1:]), (np.full((3, 1), np.nan), *tvecs[1:]),
                errors)

    monkeypatch.setattr(cv2, "solvePnPGeneric", nan_first)
    sol = solve_marker(PAPER_PATTERN.by_id[946], corners, CAMERA, T_S_C_LEVEL)
    assert sol is not None
    assert np.isfinite(sol.T_s_p).all() and math.isfinite(sol.tilt_rad)
    monkeypatch.setattr(cv2, "solvePnPGeneric", lambda *a, **k: (
        2, (np.full((3, 1), np.nan),) * 2, (np.full((3, 1), np.nan),) * 2, None))
    assert solve_marker(PAPER_PATTERN.by_id[946], corners, CAMERA, T_S_C_LEVEL) is None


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
    if not result.unsolved_ids:
        assert result.estimate is not None and _position_error_m(view, result.estimate) < 0.02
        pytest.skip(f"OpenCV {cv2.__version__}'s IPPE_SQUARE solves this square marker "
                    "(the NaN is OpenCV 4's): the frame's pose checked, the drop not exercised")
    assert result.unsolved_ids == (946,)
    assert result.estimate is not None, result.reason
    assert 946 not in result.estimate.marker_ids
    assert set(result.estimate.marker_ids) >= {227}
    assert _position_error_m(view, result.estimate) < 0.02


# -- images of any dtype, size and content --------------------------------------------------

SMALL_CAMERA = CameraModel.from_fov(32, 24)
DTYPES = [np.uint8, np.uint16, np.int8, np.int32, np.float32, np.float64, np.bool_]


@st.composite
def images(draw: st.DrawFn) -> np.ndarray:
    dtype = draw(st.sampled_from([np.uint8] * len(DTYPES) + DTYPES))  # uint8 half the time
    size = draw(st.sampled_from([(24, 32), (0, 0), (1, 1), (0, 32), (24, 0), (1, 300),
                                 (300, 1), (32, 24), (23, 32)]))
    channels = draw(st.sampled_from([None, 1, 2, 3, 4, 5]))
    shape = size if channels is None else (*size, channels)
    if draw(st.integers(0, 9)) == 0:
        shape = draw(st.sampled_from([(), (5,), (2, 3, 4, 3)]))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    if np.issubdtype(dtype, np.floating):
        image = rng.normal(100.0, 80.0, shape).astype(dtype)
        specials = draw(st.sampled_from([[], [np.nan], [np.inf, -np.inf], [np.nan, np.inf]]))
        if image.size and specials:
            image.flat[rng.integers(0, image.size, len(specials))] = specials
    elif dtype == np.bool_:
        image = rng.random(shape) > 0.5
    else:
        info = np.iinfo(dtype)
        image = rng.integers(info.min, int(info.max) + 1, shape, dtype=dtype)
    return image


def _check_result(result) -> None:
    if result.estimate is None:
        assert result.reason
        return
    for pose in (result.estimate.pattern_in_stabilized, result.estimate.uav_in_pattern):
        assert all(math.isfinite(v) for v in (pose.x_m, pose.y_m, pose.z_m, pose.yaw_rad))


@settings(derandomize=True, deadline=None, max_examples=80)
@given(image=images())
def test_the_estimator_takes_any_image_or_says_what_is_wrong(image):
    estimator = PoseEstimator(SMALL_CAMERA)
    try:
        result = estimator.process(image, Attitude.level())
    except ValueError as exc:
        message = str(exc)
        assert ("dtype" in message or "shape" in message or "camera model is" in message), message
        return
    assert image.dtype == np.uint8 and image.shape[:2] == (24, 32)
    _check_result(result)


@settings(derandomize=True, deadline=None, max_examples=60)
@given(image=images())
def test_uint8_from_image_keeps_the_shape_of_any_numeric_image(image):
    converted = uint8_from_image(image)
    assert converted.dtype == np.uint8 and converted.shape == image.shape
    if image.dtype == np.uint8:
        assert converted is image


@pytest.mark.parametrize("shape", [(0, 0, 3), (0, 32, 3), (24, 0, 4), (0, 0, 1), (0, 0)])
def test_empty_images_are_refused_with_their_shape(shape):
    """OpenCV's colour conversion raised cv2.error on an empty colour image."""
    with pytest.raises(ValueError, match=r"got shape|image is 0x|image is 32x0|image is 0x24"):
        PoseEstimator(SMALL_CAMERA).process(np.zeros(shape, np.uint8), Attitude.level())


def test_a_non_finite_capture_time_is_refused():
    with pytest.raises(ValueError, match="t_s must be finite seconds, got nan"):
        PoseEstimator(SMALL_CAMERA).process(np.zeros((24, 32), np.uint8), Attitude.level(),
                                            t_s=math.nan)


def test_uint8_from_image_ignores_a_hot_pixel_and_refuses_non_numbers():
    ramp = np.tile(np.arange(0, 4096, 16, dtype=np.uint16), (8, 1))  # 12-bit ramp
    ramp[0, 0] = 65535
    out = uint8_from_image(ramp)
    assert out[1].min() == 0 and out[1].max() == 255
    assert np.all(np.diff(out[1].astype(int)) >= 0)  # monotonic
    assert out[4, 128] == pytest.approx(128, abs=3)  # mid-range stays mid-gray
    floats = np.array([[np.nan, 0.0, 1.0, np.inf]])
    assert uint8_from_image(floats).tolist() == [[0, 0, 255, 255]]
    assert uint8_from_image(np.full((2, 2), 7.0)).tolist() == [[0, 0], [0, 0]]
    with pytest.raises(ValueError, match="numeric dtype, got complex128"):
        uint8_from_image(np.zeros((2, 2), complex))


def test_a_rendered_frame_in_any_layout_gives_the_same_pose():
    view = render_view(1.5, yaw_rad=0.2)
    estimator = PoseEstimator(CAMERA)
    reference = estimator.process(view.image, view.attitude).estimate
    assert reference is not None
    bgr = cv2.cvtColor(view.image, cv2.COLOR_GRAY2BGR)
    for image in (view.image[:, :, None], bgr, cv2.cvtColor(bgr, cv2.COLOR_BGR2BGRA),
                  np.asfortranarray(view.image)):
        estimator.reset()
        est = estimator.process(image, view.attitude).estimate
        assert est is not None and est.marker_ids == reference.marker_ids
        assert est.uav_in_pattern.z_m == pytest.approx(reference.uav_in_pattern.z_m, abs=1e-6)
