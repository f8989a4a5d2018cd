"""Following a robot driving up to 2 m/s (issue 13): feed-forward plus a bounded correction.

The closed loop of ``test_target_feedforward`` (a lagged UAV, a noisy 14 Hz
detector with 80 ms latency) with the robot accelerating at 1 m/s^2, the most a
Jackal does, to 2 m/s, its top speed.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from test_target_feedforward import Robot, fly, rms

from perch.control import ControlConfig, ControlConfigError, TargetConfig


def _speeds_xy(run) -> np.ndarray:
    return np.array([math.hypot(o.setpoint.vx_m_s, o.setpoint.vy_m_s)
                     for o in run.outputs if o.setpoint is not None])


@pytest.mark.parametrize("radius_m", [math.inf, 5.0], ids=["straight", "circle 5 m"])
def test_setpoint_exceeds_the_robot_speed_to_keep_up_at_2_m_s(radius_m):
    speed = 2.0 if math.isinf(radius_m) else 1.5
    run = fly(Robot(speed, radius_m=radius_m, accel_m_s2=1.0), feedforward=True,
              duration_s=25.0)
    sp = _speeds_xy(run)
    # Catching up after the robot's acceleration needs more than the robot's speed;
    # before, the total set-point was clipped to 2.0 m/s per axis.
    assert sp.max() > speed + 0.1, sp.max()
    assert sp.max() <= ControlConfig().max_speed_xy_m_s + 1e-9
    steady = run.t_s >= 12.0
    assert rms(run.err_xy_m[steady]) < 0.12, rms(run.err_xy_m[steady])  # 0.03 (line), 0.09 m
    assert np.max(run.err_xy_m) < 1.2, np.max(run.err_xy_m)  # the pattern stays in view


def test_the_correction_is_bounded_on_top_of_the_feedforward():
    """max_setpoint bounds |v - v_t| per axis, and max_speed_xy_m_s the total norm."""
    cfg = ControlConfig()
    axis = replace(cfg.x, max_speed=0.5, max_setpoint=0.5)
    tight = replace(cfg, x=axis, y=axis, max_speed_xy_m_s=2.2,
                    target=replace(cfg.target, max_speed_m_s=2.1))
    run = fly(Robot(2.0, accel_m_s2=1.0), feedforward=True, duration_s=12.0, config=tight)
    for o in run.outputs:
        if o.setpoint is None or o.feedforward_s is None:
            continue
        assert abs(o.setpoint.vx_m_s - o.feedforward_s.vx_m_s) <= 0.5 + 1e-9 or \
            math.hypot(o.setpoint.vx_m_s, o.setpoint.vy_m_s) >= 2.2 - 1e-9
        assert math.hypot(o.setpoint.vx_m_s, o.setpoint.vy_m_s) <= 2.2 + 1e-9
    assert _speeds_xy(run).max() > 2.1  # the correction adds to the robot's 2 m/s


def test_vehicle_speed_limit_below_the_feedforward_limit_is_refused():
    with pytest.raises(ControlConfigError, match=r"max_speed_xy_m_s.*target\.max_speed_m_s"):
        ControlConfig(max_speed_xy_m_s=2.0, target=TargetConfig(max_speed_m_s=2.5))
    with pytest.raises(ControlConfigError, match="max_speed_xy_m_s"):
        ControlConfig.from_dict({"max_speed_xy_m_s": float("nan")})
