"""Frame conversions, transforms and quaternion averaging (docs/conventions.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from perch.geometry import (
    R_B_C_DOWNWARD,
    average_quaternions,
    check_rotation_matrix,
    check_transform,
    invert_transform,
    relative_pose_from_transform,
    rotation_s_b,
    transform_from,
    transform_from_relative_pose,
    wrap_angle,
    yaw_from_rotation,
)
from perch.messages import Attitude, RelativePose


def assert_quaternion_equal(q1: ArrayLike, q2: ArrayLike, atol: float = 1e-9) -> None:
    """Assert two quaternions are the same rotation: q1 == q2 or q1 == -q2."""
    a, b = np.asarray(q1, dtype=float), np.asarray(q2, dtype=float)
    assert a.shape == b.shape == (4,)
    if not (np.allclose(a, b, atol=atol) or np.allclose(a, -b, atol=atol)):
        raise AssertionError(f"quaternions differ (even up to sign): {a} vs {b}")


def test_quaternion_equality_accepts_q_or_minus_q():
    q = Rotation.from_euler("ZYX", [0.3, -0.2, 0.1]).as_quat()
    assert_quaternion_equal(q, q)
    assert_quaternion_equal(q, -q)
    with pytest.raises(AssertionError):
        assert_quaternion_equal(q, Rotation.from_euler("ZYX", [0.31, -0.2, 0.1]).as_quat())


def random_transforms(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    rotations = Rotation.random(n, random_state=rng)
    translations = rng.uniform(-5.0, 5.0, size=(n, 3))
    return [transform_from(r.as_matrix(), t) for r, t in zip(rotations, translations, strict=True)]


# --- wrap_angle -------------------------------------------------------------

@pytest.mark.parametrize(
    ("angle", "expected"),
    [
        (math.pi, math.pi),
        (-math.pi, math.pi),
        (3 * math.pi, math.pi),
        (-3 * math.pi, math.pi),
        (0.0, 0.0),
        (2 * math.pi, 0.0),
        (1.5 * math.pi, -0.5 * math.pi),
        (-1.5 * math.pi, 0.5 * math.pi),
    ],
)
def test_wrap_angle_known_values(angle, expected):
    assert wrap_angle(angle) == pytest.approx(expected, abs=1e-12)


def test_wrap_angle_just_past_pi_stays_in_range():
    above_pi = float(np.nextafter(math.pi, 4.0))
    assert -math.pi < wrap_angle(above_pi) <= math.pi
    below_minus_pi = float(np.nextafter(-math.pi, -4.0))
    assert wrap_angle(below_minus_pi) == pytest.approx(math.pi)


def test_wrap_angle_array_range_and_equivalence():
    rng = np.random.default_rng(1)
    angles = np.concatenate([rng.uniform(-50.0, 50.0, 1000),
                             np.arange(-7, 8) * math.pi])
    wrapped = np.asarray(wrap_angle(angles))
    assert wrapped.shape == angles.shape
    assert np.all(wrapped > -math.pi) and np.all(wrapped <= math.pi)
    # Same angle: same sine and cosine.
    np.testing.assert_allclose(np.sin(wrapped), np.sin(angles), atol=1e-9)
    np.testing.assert_allclose(np.cos(wrapped), np.cos(angles), atol=1e-9)
    assert isinstance(wrap_angle(1.0), float)


# --- checks and transforms --------------------------------------------------

def test_check_rotation_matrix_refuses_bad_input():
    check_rotation_matrix(np.eye(3))
    with pytest.raises(ValueError, match="shape"):
        check_rotation_matrix(np.eye(4))
    with pytest.raises(ValueError, match="non-finite"):
        check_rotation_matrix(np.full((3, 3), np.nan))
    with pytest.raises(ValueError, match="proper rotation"):
        check_rotation_matrix(np.diag([1.0, 1.0, -1.0]))  # a reflection
    with pytest.raises(ValueError, match="proper rotation"):
        check_rotation_matrix(2.0 * np.eye(3))


def test_check_transform_refuses_bad_input():
    check_transform(np.eye(4))
    with pytest.raises(ValueError, match="shape"):
        check_transform(np.eye(3))
    bad = np.eye(4)
    bad[3, 0] = 1.0
    with pytest.raises(ValueError, match="rigid"):
        check_transform(bad)
    bad = np.eye(4)
    bad[0, 3] = np.inf
    with pytest.raises(ValueError, match="rigid"):
        check_transform(bad)


def test_invert_transform_round_trip():
    for T_a_b in random_transforms(50):
        T_b_a = invert_transform(T_a_b)
        np.testing.assert_allclose(T_a_b @ T_b_a, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(invert_transform(T_b_a), T_a_b, atol=1e-12)
        check_transform(T_b_a)


def test_transform_maps_b_coordinates_to_a():
    # b is a's frame turned 90 deg about z and moved 1 m along a's x.
    T_a_b = transform_from(Rotation.from_euler("z", 90, degrees=True).as_matrix(), [1, 0, 0])
    point_b = np.array([1.0, 0.0, 0.0, 1.0])  # 1 m along b's x = along a's y
    np.testing.assert_allclose(T_a_b @ point_b, [1.0, 1.0, 0.0, 1.0], atol=1e-12)


# --- body, stabilized and camera frames -------------------------------------

X, Y, Z = np.eye(3)


def test_rotation_s_b_level_is_identity():
    np.testing.assert_allclose(rotation_s_b(Attitude.level()), np.eye(3))


def test_roll_right_side_down_raises_the_left_axis():
    R_s_b = rotation_s_b(Attitude(t_s=0.0, roll_rad=math.radians(10.0), pitch_rad=0.0))
    left_s = R_s_b @ Y
    assert left_s[2] == pytest.approx(math.sin(math.radians(10.0)))
    assert left_s[2] > 0
    np.testing.assert_allclose(R_s_b @ X, X, atol=1e-12)  # roll keeps the nose level


def test_flu_pitch_positive_is_nose_down():
    R_s_b = rotation_s_b(Attitude(t_s=0.0, roll_rad=0.0, pitch_rad=math.radians(10.0)))
    forward_s = R_s_b @ X
    assert forward_s[2] == pytest.approx(-math.sin(math.radians(10.0)))


def test_from_autopilot_nose_up_pitch_tilts_forward_axis_up():
    attitude = Attitude.from_autopilot(t_s=1.5, roll_rad=0.0, pitch_rad=math.radians(10.0))
    assert attitude.t_s == 1.5
    assert attitude.pitch_rad == pytest.approx(-math.radians(10.0))
    forward_s = rotation_s_b(attitude) @ X
    assert forward_s[2] == pytest.approx(math.sin(math.radians(10.0)))
    assert forward_s[2] > 0


def test_from_autopilot_roll_keeps_its_sign():
    attitude = Attitude.from_autopilot(t_s=0.0, roll_rad=math.radians(10.0), pitch_rad=0.0)
    assert attitude.roll_rad == pytest.approx(math.radians(10.0))
    assert (rotation_s_b(attitude) @ Y)[2] > 0  # right side down = left side up


def test_rotation_s_b_matches_intrinsic_zyx_and_is_yaw_free():
    rng = np.random.default_rng(2)
    for roll, pitch in rng.uniform(-0.6, 0.6, size=(20, 2)):
        R_s_b = rotation_s_b(Attitude(t_s=0.0, roll_rad=roll, pitch_rad=pitch))
        check_rotation_matrix(R_s_b)
        yaw, pitch_back, roll_back = Rotation.from_matrix(R_s_b).as_euler("ZYX")
        assert yaw == pytest.approx(0.0, abs=1e-12)
        assert pitch_back == pytest.approx(pitch)
        assert roll_back == pytest.approx(roll)
        # Heading kept: the forward axis projects onto +x of s.
        forward_s = R_s_b @ X
        assert math.atan2(forward_s[1], forward_s[0]) == pytest.approx(0.0, abs=1e-12)


def test_downward_camera_axes_in_body():
    check_rotation_matrix(R_B_C_DOWNWARD)
    assert np.linalg.det(R_B_C_DOWNWARD) == pytest.approx(1.0)
    np.testing.assert_allclose(R_B_C_DOWNWARD @ Z, -Z)   # optical axis looks down
    np.testing.assert_allclose(R_B_C_DOWNWARD @ -Y, X)   # image top = body forward
    np.testing.assert_allclose(R_B_C_DOWNWARD @ X, -Y)   # image right = body right


def test_downward_camera_sees_a_point_ahead_in_the_image_top_half():
    # A point 1 m ahead and 3 m below a level UAV lands above the image centre.
    R_c_b = R_B_C_DOWNWARD.T
    point_c = R_c_b @ np.array([1.0, 0.0, -3.0])
    assert point_c[2] == pytest.approx(3.0)  # in front of the camera
    assert point_c[1] < 0  # image y down, so negative y = top half
    assert point_c[0] == pytest.approx(0.0)


# --- yaw and the 4-DOF relative pose ----------------------------------------

def test_yaw_from_rotation_matches_scipy_zyx():
    rng = np.random.default_rng(3)
    rotations = Rotation.from_euler("ZYX", np.column_stack([
        rng.uniform(-math.pi, math.pi, 50), rng.uniform(-1.2, 1.2, 50),
        rng.uniform(-math.pi, math.pi, 50)]))
    for r in rotations:
        assert yaw_from_rotation(r.as_matrix()) == pytest.approx(r.as_euler("ZYX")[0], abs=1e-9)


def test_relative_pose_round_trip():
    rng = np.random.default_rng(4)
    for x, y, z, yaw in rng.uniform([-3, -3, -10, -4], [3, 3, 10, 4], size=(50, 4)):
        pose = RelativePose(x_m=x, y_m=y, z_m=z, yaw_rad=float(wrap_angle(yaw)))
        T = transform_from_relative_pose(pose)
        check_transform(T)
        np.testing.assert_allclose(T[2, :3], [0.0, 0.0, 1.0], atol=1e-12)  # level
        back = relative_pose_from_transform(T)
        assert (back.x_m, back.y_m, back.z_m) == pytest.approx((x, y, z))
        assert back.yaw_rad == pytest.approx(pose.yaw_rad, abs=1e-12)


def test_relative_pose_drops_roll_and_pitch():
    R = Rotation.from_euler("ZYX", [0.7, 0.1, -0.2]).as_matrix()
    pose = relative_pose_from_transform(transform_from(R, [1.0, 2.0, 3.0]))
    assert pose.as_dict() == pytest.approx({"x": 1.0, "y": 2.0, "z": 3.0, "yaw": 0.7})


def test_pattern_in_stabilized_and_uav_in_pattern_are_inverses():
    # The UAV hovers 3 m above the pattern, 0.5 m along pattern +y, heading
    # turned 90 deg (the paper's follow set-point (0, 0.5, 3, pi/2)).
    uav_in_pattern = RelativePose(x_m=0.0, y_m=0.5, z_m=3.0, yaw_rad=math.pi / 2)
    T_p_s = transform_from_relative_pose(uav_in_pattern)
    T_s_p = invert_transform(T_p_s)
    pattern_in_stabilized = relative_pose_from_transform(T_s_p)
    assert pattern_in_stabilized.z_m == pytest.approx(-3.0)  # pattern below: z < 0
    assert pattern_in_stabilized.yaw_rad == pytest.approx(-math.pi / 2)
    # The UAV faces pattern +y from 0.5 m ahead of the origin: the origin is 0.5 m behind it.
    assert (pattern_in_stabilized.x_m, pattern_in_stabilized.y_m) == pytest.approx((-0.5, 0.0))
    # Pattern +y in s is the UAV's heading (the UAV faces the robot's forward direction).
    assert (T_s_p[:3, :3] @ Y) == pytest.approx(X)
    np.testing.assert_allclose(transform_from_relative_pose(pattern_in_stabilized), T_s_p,
                               atol=1e-12)


def test_inverse_of_level_pose_in_closed_form():
    rng = np.random.default_rng(5)
    for x, y, z, yaw in rng.uniform([-3, -3, -10, -3], [3, 3, 0, 3], size=(30, 4)):
        T_s_p = transform_from_relative_pose(RelativePose(x, y, z, yaw))
        inverse = relative_pose_from_transform(invert_transform(T_s_p))
        c, s = math.cos(yaw), math.sin(yaw)
        # p_p_s = -R^T p_s_p, yaw_p_s = -yaw_s_p, height = -z.
        assert inverse.x_m == pytest.approx(-(c * x + s * y))
        assert inverse.y_m == pytest.approx(-(-s * x + c * y))
        assert inverse.z_m == pytest.approx(-z)
        assert inverse.yaw_rad == pytest.approx(float(wrap_angle(-yaw)), abs=1e-12)


# --- average_quaternions ----------------------------------------------------

def close_quaternions(n: int, spread_rad: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centre = Rotation.from_euler("ZYX", [1.0, 0.1, -0.05])
    noise = Rotation.from_rotvec(rng.normal(0.0, spread_rad, size=(n, 3)))
    return np.asarray((centre * noise).as_quat())


def test_average_of_one_is_itself_with_w_non_negative():
    q = Rotation.from_euler("ZYX", [2.0, 0.3, 0.1]).as_quat()
    mean = average_quaternions([-q])
    assert_quaternion_equal(mean, q)
    assert mean[3] >= 0


def test_average_is_unit_with_w_non_negative():
    mean = average_quaternions(close_quaternions(10, 0.05, seed=6) * 3.0)  # not unit
    assert np.linalg.norm(mean) == pytest.approx(1.0)
    assert mean[3] >= 0


def test_average_double_cover_negated_members_give_the_same_mean():
    q = close_quaternions(8, 0.05, seed=7)
    weights = np.arange(1.0, 9.0)
    mean = average_quaternions(q, weights)
    flipped = q.copy()
    flipped[[0, 3, 7]] *= -1.0  # includes the reference (largest weight)
    np.testing.assert_allclose(average_quaternions(flipped, weights), mean, atol=1e-12)
    # Without the fix the naive element-wise mean would be far off.
    naive = (flipped * weights[:, None]).sum(axis=0)
    naive /= np.linalg.norm(naive)
    assert (Rotation.from_quat(naive).inv() * Rotation.from_quat(mean)).magnitude() > 0.05


def test_average_matches_scipy_mean_for_close_quaternions():
    for seed in range(5):
        q = close_quaternions(12, 0.05, seed=seed)
        weights = np.random.default_rng(seed + 100).uniform(0.1, 5.0, 12)
        expected = Rotation.from_quat(q).mean(weights=weights)
        got = Rotation.from_quat(average_quaternions(q, weights))
        assert (expected.inv() * got).magnitude() < 1e-4


def test_average_weights_pull_towards_the_heavier():
    a = Rotation.from_euler("z", 0.0).as_quat()
    b = Rotation.from_euler("z", 0.2).as_quat()
    equal = Rotation.from_quat(average_quaternions([a, b])).as_euler("ZYX")[0]
    heavy_b = Rotation.from_quat(average_quaternions([a, b], [1.0, 3.0])).as_euler("ZYX")[0]
    only_a = average_quaternions([a, b], [1.0, 0.0])
    assert equal == pytest.approx(0.1)
    assert 0.1 < heavy_b < 0.2
    assert_quaternion_equal(only_a, a)


@pytest.mark.parametrize(
    ("quaternions", "weights", "match"),
    [
        (np.zeros((0, 4)), None, "shape"),
        (np.ones(4), None, "shape"),
        (np.ones((2, 3)), None, "shape"),
        ([[0, 0, 0, 1], [0, 0, 0, 1]], [1.0], "weights"),
        ([[0, 0, 0, 1], [0, 0, 0, 1]], [1.0, -1.0], "weights"),
        ([[0, 0, 0, 1], [0, 0, 0, 1]], [0.0, 0.0], "weights"),
        ([[0, 0, 0, 1], [0, 0, 0, 1]], [1.0, np.nan], "weights"),
        ([[0, 0, 0, 1], [0, 0, 0, 0]], None, "non-zero"),
        ([[0, 0, 0, 1], [np.nan, 0, 0, 1]], None, "finite"),
    ],
)
def test_average_refuses_bad_input(quaternions, weights, match):
    with pytest.raises(ValueError, match=match):
        average_quaternions(quaternions, weights)


def test_planar_rotations_are_exact_inverses_and_match_the_matrix() -> None:
    from perch.geometry import (
        pattern_yaw_from_robot_heading,
        rotate_planar,
        rotate_planar_inverse,
        rotation_planar,
    )

    rng = np.random.default_rng(0)
    for x, y, yaw in rng.uniform(-10.0, 10.0, size=(50, 3)):
        c, s = math.cos(yaw), math.sin(yaw)
        # the written-out order the simulator relied on: bit-identical, not just close
        assert rotate_planar(x, y, yaw) == (c * x - s * y, s * x + c * y)
        assert rotate_planar_inverse(x, y, yaw) == (c * x + s * y, -s * x + c * y)
        np.testing.assert_allclose(rotation_planar(yaw) @ [x, y], rotate_planar(x, y, yaw),
                                   atol=1e-12)
        np.testing.assert_allclose(rotate_planar_inverse(*rotate_planar(x, y, yaw), yaw),
                                   (x, y), atol=1e-12)
    # counter-clockwise: +x turned by +90 deg is +y
    np.testing.assert_allclose(rotate_planar(1.0, 0.0, math.pi / 2), (0.0, 1.0), atol=1e-15)
    # pattern +y is the robot's forward: a robot heading along +x has its pattern yawed -90 deg
    assert pattern_yaw_from_robot_heading(0.0) == -math.pi / 2
    assert pattern_yaw_from_robot_heading(math.pi / 2) == 0.0
