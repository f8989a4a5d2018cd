"""The estimator's per-frame arrays computed once (issue 14): the cached IPPE object
points, marker offsets, stacked pattern corners and board-fit design matrices give
what a fresh computation gives, for every marker and marker set, and cannot be
changed by a caller (a write would corrupt every later frame)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scenes import render_view

from perch.camera import CameraModel
from perch.geometry import rotation_s_b, transform_from
from perch.pattern import PAPER_PATTERN
from perch.vision import PoseEstimator, fusion
from perch.vision.estimator import _median
from perch.vision.marker_pose import _square_corners_i, _translation_i_p, solve_marker


@settings(derandomize=True, deadline=None, max_examples=60)
@given(st.lists(st.floats(min_value=-50.0, max_value=50.0, allow_nan=False), min_size=1,
                max_size=9))
def test_median_is_numpy_median_to_the_bit(values):
    assert _median(values) == float(np.median(np.array(values)))


def _reference_solution(marker, corners_px, camera, T_s_c):
    """solve_marker as it was written before the caches: Marker.corners_i() per call."""
    ok, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        marker.corners_i(), corners_px.reshape(4, 1, 2), camera.camera_matrix,
        camera.distortion, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    assert ok
    best = None
    for rvec, tvec in zip(rvecs, tvecs, strict=True):
        T_c_i = np.eye(4)
        T_c_i[:3, :3] = cv2.Rodrigues(rvec)[0]
        T_c_i[:3, 3] = tvec.ravel()
        T_s_i = T_s_c @ T_c_i
        if best is None or T_s_i[2, 2] > best[2, 2]:
            best = T_s_i
    T_i_p = np.eye(4)
    T_i_p[:3, 3] = [-marker.x_m, -marker.y_m, 0.0]
    return best @ T_i_p


def test_solve_marker_caches_are_per_marker_side_and_offset():
    # The same image corners solved as each pattern marker in turn (different sides
    # and centres): each answer is the uncached one, so no cache entry leaks into
    # another marker's solution.
    camera = CameraModel.paper_default()
    view = render_view(1.5, x_m=0.05, yaw_rad=0.4, noise_sigma=0.0, seed=0)
    det = PoseEstimator(camera).process(view.image, view.attitude).detections.markers[0]
    T_s_c = transform_from(np.eye(3), [0.0, 0.0, 0.0]) @ camera.T_b_c
    answers = []
    for marker in PAPER_PATTERN.markers:
        sol = solve_marker(marker, det.corners_px, camera, T_s_c)
        assert sol is not None
        np.testing.assert_array_equal(sol.T_s_p,
                                      _reference_solution(marker, det.corners_px, camera, T_s_c))
        answers.append(sol.T_s_p[:3, 3])
    assert len({tuple(a) for a in answers}) == len(PAPER_PATTERN.markers)


def test_cached_arrays_are_read_only():
    marker = PAPER_PATTERN.markers[0]
    estimator = PoseEstimator(CameraModel.paper_default())
    view = render_view(1.5, noise_sigma=0.0, seed=0)
    used = list(estimator.process(view.image, view.attitude).detections.markers)
    X = np.array([m.corners_p() for m in PAPER_PATTERN.markers]).reshape(-1, 3)[:, :2]
    for array in (_square_corners_i(marker.side_m), _translation_i_p(marker.x_m, marker.y_m),
                  estimator._points_p(used), *fusion._similarity_design(X)):
        with pytest.raises(ValueError, match="read-only"):
            array[0, 0] = 1.0


def test_board_fit_design_cache_gives_the_fresh_fit_for_each_marker_set():
    # Fits over different marker subsets, interleaved, then each again with the cache
    # emptied: the same pose to the bit (a design matrix served for the wrong set
    # would move the start and the result).
    camera = CameraModel.paper_default()
    view = render_view(1.2, x_m=-0.03, yaw_rad=1.0, roll_rad=0.05, noise_sigma=1.0, seed=3)
    result = PoseEstimator(camera).process(view.image, view.attitude)
    dets = result.detections.markers
    assert len(dets) >= 3
    by_id = {m.marker_id: m for m in PAPER_PATTERN.markers}
    T_s_c = transform_from(rotation_s_b(view.attitude), [0.0, 0.0, 0.0]) @ camera.T_b_c
    subsets = [dets, dets[:2], dets[1:], dets[::2]]

    def fit(subset):
        points = np.vstack([by_id[d.marker_id].corners_p() for d in subset])
        pixels = np.vstack([d.corners_px for d in subset])
        return fusion.fit_level_pattern(points, pixels, camera, T_s_c)

    cached = [fit(s) for s in subsets] + [fit(s) for s in reversed(subsets)][::-1]
    fusion._DESIGN_CACHE.clear()
    for k, subset in enumerate(subsets):
        fresh = fit(subset)
        fusion._DESIGN_CACHE.clear()
        for got in (cached[k], cached[len(subsets) + k]):
            np.testing.assert_array_equal(got[0], fresh[0])
            np.testing.assert_array_equal(got[1], fresh[1])
    assert len({fit(s)[0][0, 3] for s in subsets}) > 1  # the subsets do give other fits
