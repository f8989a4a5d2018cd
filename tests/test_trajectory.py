"""Synchronized trapezoidal trajectories: analytic cases and properties over random moves."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perch.control import ControlConfig, plan, synchronize, trapezoid_times
from perch.geometry import wrap_angle
from perch.messages import RelativePose

CFG = ControlConfig()
V, A = CFG.max_speed, CFG.max_accel


def test_single_axis_trapezoid_times_and_peak():
    # 0.8 m/s, 0.4 m/s2: ramp 2 s covering 0.8 m each way; 4 m leaves 2.4 m cruise = 3 s.
    t1, t2 = trapezoid_times(4.0, 0.8, 0.4)
    assert t1 == pytest.approx(2.0)
    assert t2 == pytest.approx(3.0)
    tr = plan(RelativePose(0, 0, 0, 0), RelativePose(4.0, 0, 0, 0), V, A)
    assert tr.duration_s == pytest.approx(7.0)
    arrays = tr.evaluate(np.linspace(0, 7, 1401))
    assert np.max(arrays.velocity[:, 0]) == pytest.approx(0.8)
    assert tr.sample(1.0).vx_m_s == pytest.approx(0.4)      # a * t on the ramp
    assert tr.sample(1.0).pose.x_m == pytest.approx(0.2)    # a t^2 / 2
    assert tr.sample(3.5).pose.x_m == pytest.approx(2.0)    # symmetric: half way at half time


def test_single_axis_triangle_times_and_peak():
    # 0.4 m < v^2/a = 1.6 m: triangle, t1 = sqrt(d/a) = 1 s, peak a t1 = 0.4 m/s.
    t1, t2 = trapezoid_times(-0.4, 0.8, 0.4)
    assert (t1, t2) == (pytest.approx(1.0), 0.0)
    tr = plan(RelativePose(0, 0, 0, 0), RelativePose(0, -0.4, 0, 0), V, A)
    assert tr.duration_s == pytest.approx(2.0)
    assert tr.sample(1.0).vy_m_s == pytest.approx(-0.4)
    assert tr.t_cruise_s == 0.0


def test_zero_move_is_no_move():
    p = RelativePose(0.3, -0.2, 1.5, 0.7)
    tr = plan(p, p, V, A, t0_s=5.0)
    assert tr.duration_s == 0.0
    s = tr.sample(5.0)
    assert tuple(s.pose.as_dict().values()) == pytest.approx((0.3, -0.2, 1.5, 0.7))
    assert (s.vx_m_s, s.vy_m_s, s.vz_m_s, s.wz_rad_s) == (0, 0, 0, 0)
    assert synchronize([0, 0, 0, 0], V, A) == (0.0, 0.0)
    # A full turn of yaw is no move either.
    tr = plan(p, RelativePose(0.3, -0.2, 1.5, 0.7 + 2 * math.pi), V, A)
    assert tr.duration_s == 0.0


def test_yaw_takes_the_short_way_round():
    tr = plan(RelativePose(0, 0, 2, 3.0), RelativePose(0, 0, 2, -3.0), V, A)
    # 6.0 rad apart as numbers, 2 pi - 6 = 0.283 rad the short way (positive, through pi).
    mid = tr.sample(tr.duration_s / 2)
    assert mid.wz_rad_s > 0
    assert abs(float(wrap_angle(mid.pose.yaw_rad - math.pi))) < 0.2
    assert tr.duration_s == pytest.approx(2 * math.sqrt((2 * math.pi - 6.0) / 0.25))
    assert tr.sample(tr.t_end_s).pose.yaw_rad == pytest.approx(-3.0)


def test_synchronized_duration_equals_slowest_axis_for_table2_limits():
    # The paper's example: p_a -> p_f, (0, 0, 1.5, 0) -> (0, 0.5, 3, pi/2).
    start, goal = RelativePose(0, 0, 1.5, 0), RelativePose(0, 0.5, 3.0, math.pi / 2)
    tr = plan(start, goal, V, A)
    d = [0.0, 0.5, 1.5, math.pi / 2]
    times = [trapezoid_times(*x) for x in zip(d, V, A, strict=True)]
    slowest = max(2 * t1 + t2 for t1, t2 in times)
    assert tr.duration_s == pytest.approx(slowest)  # z: 2 * 0.35/0.17 + (1.5/0.35 - 0.35/0.17)
    end = tr.sample(tr.t_end_s).pose
    assert (end.x_m, end.y_m, end.z_m, end.yaw_rad) == pytest.approx((0, 0.5, 3.0, math.pi / 2))


def test_synchronized_duration_beats_the_paper_rule_when_shapes_differ():
    # x: long ramp (v/a = 10 s) but short move; y: short ramp, long cruise.
    v, a = np.array([1.0, 0.2]), np.array([0.1, 10.0])
    d = np.array([1.0, 1.2])
    t1, t2 = synchronize(d, v, a)
    times = [trapezoid_times(*x) for x in zip(d, v, a, strict=True)]
    paper = 2 * max(t for t, _ in times) + max(t for _, t in times)
    slowest = max(2 * x + y for x, y in times)
    assert slowest - 1e-9 <= 2 * t1 + t2 <= paper + 1e-9
    assert 2 * t1 + t2 < paper - 0.1
    assert np.all(d / (t1 + t2) <= v * (1 + 1e-9))
    assert np.all(d / (t1 * (t1 + t2)) <= a * (1 + 1e-9))


def test_braking_start_keeps_velocity_continuous_and_within_limits():
    v0 = np.array([0.6, -0.3, 0.2, 0.4])
    tr = plan(RelativePose(0, 0, 2, 0), RelativePose(-1, 1, 1, -1), V, A, t0_s=1.0,
              initial_velocity=v0)
    first = tr.evaluate([1.0])
    assert first.velocity[0] == pytest.approx(v0)
    t = np.arange(1.0, tr.t_end_s + 0.01, 0.01)
    arr = tr.evaluate(t)
    assert np.all(np.abs(np.diff(arr.velocity, axis=0)) <= A * 0.01 * (1 + 1e-9) + 1e-12)
    assert np.all(np.abs(arr.acceleration) <= A * (1 + 1e-9))
    assert tuple(tr.sample(tr.t_end_s).pose.as_dict().values()) == pytest.approx((-1, 1, 1, -1))


def test_bad_limits_refused():
    with pytest.raises(ValueError, match="limits"):
        plan(RelativePose(0, 0, 0, 0), RelativePose(1, 0, 0, 0), [0.8, 0.8, 0.0, 0.5], A)
    with pytest.raises(ValueError, match="limits"):
        plan(RelativePose(0, 0, 0, 0), RelativePose(1, 0, 0, 0), V, [0.4, math.nan, 0.1, 0.2])


coord = st.floats(-5, 5, allow_nan=False)
limit = st.floats(0.05, 3.0, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(start=st.tuples(coord, coord, st.floats(0, 5), st.floats(-math.pi, math.pi)),
       goal=st.tuples(coord, coord, st.floats(0, 5), st.floats(-10, 10)),
       v=st.tuples(limit, limit, limit, limit), a=st.tuples(limit, limit, limit, limit))
def test_properties_over_random_moves_and_limits(start, goal, v, a):
    v_max, a_max = np.array(v), np.array(a)
    p0, p1 = RelativePose(*start), RelativePose(*goal)
    tr = plan(p0, p1, v_max, a_max, t0_s=2.0)
    delta = np.array([goal[0] - start[0], goal[1] - start[1], goal[2] - start[2],
                      float(wrap_angle(goal[3] - start[3]))])
    t = np.linspace(tr.t0_s, tr.t_end_s, 801)
    arr = tr.evaluate(t)
    # Limits: every axis within its own speed and acceleration.
    assert np.all(np.abs(arr.velocity) <= v_max * (1 + 1e-9) + 1e-12)
    assert np.all(np.abs(arr.acceleration) <= a_max * (1 + 1e-9) + 1e-12)
    # Never slower than the slowest axis alone.
    slowest = max(2 * t1 + t2 for t1, t2 in
                  (trapezoid_times(*x) for x in zip(delta, v_max, a_max, strict=True)))
    assert tr.duration_s >= slowest - 1e-9
    # All axes end together, at the goal, at rest.
    end = arr.position[-1]
    assert end[:3] == pytest.approx(np.array(goal[:3]), abs=1e-7)
    assert abs(float(wrap_angle(end[3] - goal[3]))) < 1e-7
    assert np.allclose(arr.velocity[-1], 0.0)
    # Straight line: position - start = lambda(t) * delta, lambda rising from 0 to 1.
    offset = arr.position - np.array(start)
    norm = float(np.linalg.norm(delta))
    if norm > 1e-6:
        lam = offset @ delta / norm**2
        assert np.allclose(offset, lam[:, None] * delta, atol=1e-7)
        assert np.all(np.diff(lam) >= -1e-12)
        assert lam[0] == pytest.approx(0, abs=1e-9) and lam[-1] == pytest.approx(1)
    # Continuity: no jump in position or speed between close samples.
    dt = t[1] - t[0]
    assert np.all(np.abs(np.diff(arr.position, axis=0)) <= v_max * dt * (1 + 1e-6) + 1e-9)
    assert np.all(np.abs(np.diff(arr.velocity, axis=0)) <= a_max * dt * (1 + 1e-6) + 1e-9)


def test_synchronize_refuses_a_profile_that_is_not_finite():
    with np.errstate(all="ignore"), pytest.raises(ValueError, match="too extreme"):
        synchronize([1.0], [1e-300], [1e-300])
