"""Each UAV's estimator knows its own pattern and reports other robots' markers as foreign,
never as its own, also when another robot's pattern shares the view (issue 16, part 2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from perch.camera import CameraModel
from perch.geometry import transform_from
from perch.messages import Attitude
from perch.pattern import PAPER_PATTERN
from perch.pattern_design import DesignRequest, design_patterns
from perch.sim.render import Renderer, RenderError
from perch.vision.estimator import PoseEstimator

CAMERA = CameraModel.paper_default()
A, B = design_patterns(DesignRequest(2), CAMERA).patterns
HEIGHT_M = 2.5
T_W_P_A = transform_from(np.eye(3), [0.0, 0.0, 0.4])
T_W_P_B = transform_from(Rotation.from_euler("z", 0.5).as_matrix(), [0.15, 0.85, 0.4])
T_W_B = transform_from(np.eye(3), [0.0, 0.0, 0.4 + HEIGHT_M])  # level, yaw 0, above A
LEVEL = Attitude(0.0, 0.0, 0.0)


def _both_in_view() -> np.ndarray:
    own, other = Renderer(CAMERA, A), Renderer(CAMERA, B)
    return own.render_from_body(T_W_B, T_W_P_A, rng=np.random.default_rng(0),
                                noise_sigma=2.0, others=[(other, T_W_P_B)])


IMAGE = _both_in_view()


def test_the_pose_is_of_the_own_pattern_and_the_others_ids_are_foreign():
    result = PoseEstimator(CAMERA, A, foreign=[B]).process(IMAGE, LEVEL)
    assert result.estimate is not None
    pose = result.estimate.pattern_in_stabilized
    assert (pose.x_m, pose.y_m, pose.z_m) == pytest.approx((0.0, 0.0, -HEIGHT_M), abs=0.03)
    assert abs(math.remainder(pose.yaw_rad, 2 * math.pi)) < 0.02
    assert set(result.estimate.marker_ids) <= set(A.ids)
    assert result.foreign_ids and set(result.foreign_ids) <= set(B.ids)
    assert len(result.foreign_ids) >= 3  # B's markers are seen, and named


def test_the_other_uav_sees_its_own_robot_in_the_same_image():
    # The same image, from the estimator of the UAV that belongs to robot B.
    result = PoseEstimator(CAMERA, B, foreign=[A]).process(IMAGE, LEVEL)
    assert result.estimate is not None
    pose = result.estimate.pattern_in_stabilized
    assert (pose.x_m, pose.y_m) == pytest.approx((0.15, 0.85), abs=0.05)
    assert math.remainder(pose.yaw_rad - 0.5, 2 * math.pi) == pytest.approx(0.0, abs=0.03)
    assert set(result.estimate.marker_ids) <= set(B.ids)
    assert set(result.foreign_ids) <= set(A.ids) and result.foreign_ids


def test_only_a_foreign_pattern_in_view_gives_no_pose_and_says_so():
    image = Renderer(CAMERA, B).render_from_body(T_W_B, T_W_P_A)  # robot B under UAV A
    result = PoseEstimator(CAMERA, A, foreign=[B]).process(image, LEVEL)
    assert result.estimate is None
    assert set(result.foreign_ids) == set(B.ids)
    assert result.reason is not None and "foreign" in result.reason


def test_without_foreign_patterns_nothing_changes():
    result = PoseEstimator(CAMERA, A).process(IMAGE, LEVEL)
    assert result.foreign_ids == ()
    assert set(B.ids) & set(result.detections.unknown_ids)
    assert result.estimate is not None and set(result.estimate.marker_ids) <= set(A.ids)


def test_a_foreign_pattern_that_shares_ids_or_dictionary_is_refused():
    with pytest.raises(ValueError, match=r"shares marker ids \[55, 168, 227, 946\]"):
        PoseEstimator(CAMERA, PAPER_PATTERN, foreign=[PAPER_PATTERN])
    other = design_patterns(DesignRequest(1, dictionary="DICT_5X5_250"), CAMERA).patterns[0]
    with pytest.raises(ValueError, match="uses DICT_5X5_250"):
        PoseEstimator(CAMERA, A, foreign=[other])


def test_other_platforms_need_the_same_camera():
    other = Renderer(CAMERA.scaled(0.5), B)
    with pytest.raises(RenderError, match="another camera"):
        Renderer(CAMERA, A).render_clean(T_W_B @ CAMERA.T_b_c, T_W_P_A,
                                         others=[(other, T_W_P_B)])


def test_no_other_platform_renders_as_before():
    renderer = Renderer(CAMERA, A)
    T_w_c = T_W_B @ CAMERA.T_b_c
    assert np.array_equal(renderer.render_clean(T_w_c, T_W_P_A, others=()),
                          renderer.render_clean(T_w_c, T_W_P_A))
    with_b = renderer.render_clean(T_w_c, T_W_P_A, others=[(Renderer(CAMERA, B), T_W_P_B)])
    assert not np.array_equal(with_b, renderer.render_clean(T_w_c, T_W_P_A))
