"""Kinematics, limits and scripting of the Jackal-like ground robot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perch.sim.robot import (
    Arc,
    Circle,
    Robot,
    RobotConfig,
    RobotConfigError,
    SegmentError,
    Stop,
    Straight,
    Teleop,
    Waypoints,
    segments_from_dicts,
)

DT = 1.0 / 240.0


def run(robot: Robot, duration_s: float) -> list:
    states = []
    for _ in range(round(duration_s / DT)):
        robot.step()
        states.append(robot.state)
    return states


def test_circle_at_speed_returns_to_its_start_after_2_pi_r_over_v() -> None:
    v, r = 0.5, 4.0
    lap_s = 2.0 * math.pi * r / v
    robot = Robot(RobotConfig(), DT, (Straight(v, duration_s=3.0), Circle(v, r, duration_s=lap_s),
                                      Straight(v, duration_s=1.0)), x_m=2.0, y_m=1.0,
                  heading_rad=0.5)
    states = run(robot, 3.0)
    start = states[-1]
    assert start.speed_m_s == pytest.approx(v)
    half = run(robot, lap_s / 2.0)[-1]
    # Half way round a left circle: 2 r to the left of the start, heading reversed.
    left = (-math.sin(0.5), math.cos(0.5))
    assert (half.x_m, half.y_m) == pytest.approx(
        (start.x_m + 2 * r * left[0], start.y_m + 2 * r * left[1]), abs=0.02)
    end = run(robot, lap_s / 2.0)[-1]
    assert math.hypot(end.x_m - start.x_m, end.y_m - start.y_m) < 0.02
    assert abs(math.remainder(end.heading_rad - start.heading_rad, 2 * math.pi)) < 0.01


def test_circle_by_laps_from_rest_closes_and_stops() -> None:
    robot = Robot(RobotConfig(), DT, (Circle(1.0, -3.0, laps=1.0),))
    states = run(robot, 25.0)
    assert robot.done
    end = states[-1]
    assert math.hypot(end.x_m, end.y_m) < 0.01 and end.speed_m_s == 0.0
    ys = np.array([s.y_m for s in states])
    assert ys.min() == pytest.approx(-6.0, abs=0.01)  # right turn: centre at (0, -3)


def test_speed_acceleration_and_yaw_rate_limits_hold() -> None:
    config = RobotConfig()
    robot = Robot(config, DT, (Straight(5.0, duration_s=4.0), Arc(3.0, 0.5, angle_rad=3.0),
                               Straight(-2.0, distance_m=1.0),
                               Waypoints(((0.0, 0.0), (3.0, 3.0)), 2.0)))
    states = run(robot, 30.0)
    v = np.array([s.speed_m_s for s in states])
    w = np.array([s.yaw_rate_rad_s for s in states])
    assert np.abs(v).max() <= config.top_speed_m_s + 1e-12
    assert np.abs(v).max() > 1.9
    assert np.abs(np.diff(v)).max() <= config.accel_max_m_s2 * DT + 1e-12
    assert np.abs(w).max() <= config.yaw_rate_max_rad_s + 1e-12
    assert np.abs(np.diff(w)).max() <= config.yaw_accel_max_rad_s2 * DT + 1e-12
    wheels = np.abs(v) + np.abs(w) * config.track_width_m / 2
    assert wheels.max() <= config.top_speed_m_s + 1e-12
    assert v.min() < -1.0  # the reverse segment ran


def test_heading_is_the_direction_of_pattern_plus_y_and_of_travel() -> None:
    robot = Robot(RobotConfig(), DT, (Straight(1.0, duration_s=5.0),), heading_rad=2.2)
    before = robot.pattern_origin_w()
    run(robot, 3.0)
    T = robot.T_w_p()
    assert T[:3, 1] == pytest.approx((math.cos(2.2), math.sin(2.2), 0.0))
    assert T[:3, 2] == pytest.approx((0.0, 0.0, 1.0))
    moved = np.subtract(robot.pattern_origin_w(), before)
    assert moved / np.linalg.norm(moved) == pytest.approx(T[:3, 1])
    assert T[2, 3] == pytest.approx(0.40)
    vx, vy = robot.state.velocity_w
    assert (vx, vy) == pytest.approx((math.cos(2.2), math.sin(2.2)))


def test_distance_and_angle_bounded_segments_end_where_asked() -> None:
    robot = Robot(RobotConfig(), DT, (Straight(1.5, distance_m=5.0), Stop(1.0)))
    run(robot, 8.0)
    assert robot.done and robot.state.x_m == pytest.approx(5.0, abs=0.01)
    robot = Robot(RobotConfig(), DT, (Arc(0.5, 2.0, angle_rad=math.pi / 2),))
    run(robot, 10.0)
    s = robot.state
    assert (s.x_m, s.y_m) == pytest.approx((2.0, 2.0), abs=0.01)
    assert s.heading_rad == pytest.approx(math.pi / 2, abs=0.01)


def test_waypoints_are_visited_in_order() -> None:
    points = ((3.0, 0.0), (3.0, 3.0), (0.0, 3.0))
    robot = Robot(RobotConfig(), DT, (Waypoints(points, 1.0),))
    states = run(robot, 30.0)
    assert robot.done
    xy = np.array([(s.x_m, s.y_m) for s in states])
    for p in points:
        assert np.min(np.hypot(*(xy - p).T)) < RobotConfig().waypoint_tolerance_m
    assert np.hypot(*(xy[-1] - points[-1])) < RobotConfig().waypoint_tolerance_m
    assert states[-1].speed_m_s == pytest.approx(0.0, abs=1e-9)


def test_teleop_drives_at_the_given_speeds_within_limits() -> None:
    robot = Robot(RobotConfig(), DT, (Teleop(),))
    robot.set_teleop(1.0, 0.3)
    run(robot, 3.0)
    assert robot.speed_m_s == pytest.approx(1.0) and robot.yaw_rate_rad_s == pytest.approx(0.3)
    robot.set_teleop(9.0, 0.0)
    run(robot, 3.0)
    assert robot.speed_m_s == pytest.approx(2.0)
    assert not robot.done
    with pytest.raises(ValueError, match="finite"):
        robot.set_teleop(float("nan"), 0.0)


def test_platform_footprint_and_point_velocity() -> None:
    robot = Robot(RobotConfig(), DT, (Teleop(),), heading_rad=math.pi / 2)
    # Heading +y: the platform is 0.50 m across (x) and 0.56 m along (y).
    assert robot.platform_contains(0.24, 0.27)
    assert not robot.platform_contains(0.26, 0.0)
    assert not robot.platform_contains(0.0, 0.29)
    robot.set_teleop(0.0, 1.0)
    run(robot, 2.0)
    vx, vy = robot.point_velocity_w(1.0, 0.0)  # pure rotation: v = w x r
    assert (vx, vy) == pytest.approx((0.0, 1.0))


def test_segments_from_dicts_and_their_errors() -> None:
    segs = segments_from_dicts([
        {"type": "stop", "duration_s": 2},
        {"type": "circle", "speed_m_s": 0.5, "radius_m": 4.0, "laps": 1},
        {"type": "waypoints", "points": [[0, 0], [1, 2]], "speed_m_s": 1.0},
    ])
    assert segs == (Stop(2), Circle(0.5, 4.0, laps=1), Waypoints(((0, 0), (1, 2)), 1.0))
    with pytest.raises(SegmentError, match="segment 1: unknown type 'spin'"):
        segments_from_dicts([{"type": "stop", "duration_s": 1}, {"type": "spin"}])
    with pytest.raises(SegmentError, match=r"segment 0 \(straight\): unknown field.*speed"):
        segments_from_dicts([{"type": "straight", "speed": 1.0, "duration_s": 1}])
    with pytest.raises(SegmentError, match="exactly one of duration_s, distance_m"):
        segments_from_dicts([{"type": "straight", "speed_m_s": 1.0}])
    with pytest.raises(SegmentError, match=r"Circle\.radius_m must not be 0"):
        Circle(1.0, 0.0, laps=1)
    with pytest.raises(SegmentError, match=r"points\[1\]"):
        Waypoints(((0.0, 0.0), (1.0, float("inf"))), 1.0)


def test_robot_config_is_validated() -> None:
    with pytest.raises(RobotConfigError, match="top_speed"):
        RobotConfig.from_dict({"top_speed": 2.0})
    with pytest.raises(RobotConfigError, match=r"platform_height_m.*> 0"):
        RobotConfig(platform_height_m=-0.1)
    assert RobotConfig.from_dict({"pattern_offset_y_m": -0.05}).pattern_offset_y_m == -0.05


def test_pattern_offset_moves_the_pattern_in_its_own_axes() -> None:
    robot = Robot(RobotConfig(pattern_offset_x_m=0.1, pattern_offset_y_m=0.02), DT, (),
                  x_m=1.0, heading_rad=math.pi / 2)
    T = robot.T_w_p()
    local = np.linalg.inv(T) @ np.array([1.0, 0.0, 0.4, 1.0])  # robot centre in p
    assert local[:3] == pytest.approx((-0.1, -0.02, 0.0))
