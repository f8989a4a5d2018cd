"""The target-loss search on a moving, turning robot goes to its predicted track (issue 13)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perch.messages import PoseEstimate, RelativePose
from perch.mission.config import MissionConfig
from perch.mission.states import Fly, State
from perch.mission.target_loss import TargetLossPolicy

DT = 0.05


def _estimate_under_the_uav(t_s: float) -> PoseEstimate:
    return PoseEstimate(t_s=t_s, pattern_in_stabilized=RelativePose(0.0, 0.0, -3.0, 0.0),
                        uav_in_pattern=RelativePose(0.0, 0.0, 3.0, 0.0), method="simulated",
                        marker_ids=(946,), marker_areas_px=(1000.0,), reprojection_error_px=0.3)


def _search(robot_wz_rad_s: float, lost_for_s: float):
    """A robot seen right under a hovering UAV, driving +x (s) at 2 m/s on a CCW
    circle of 5 m radius, is lost; the policy coasts, then searches."""
    cfg = MissionConfig()
    policy = TargetLossPolicy(cfg)
    u, state = np.zeros(3), State.LOST_COAST
    d = policy.start(0.0, State.GOTO, _estimate_under_the_uav(0.0), np.array([2.0, 0.0]),
                     u, 0.0, robot_wz_rad_s)
    assert d.enter is State.LOST_COAST
    t = 0.0
    for _ in range(round(lost_for_s / DT)):
        t = round(t + DT, 9)
        policy.advance(DT, u, 0.0)  # the UAV hovers (its own motion: none)
        d = policy.step(t, state, seen=False)
        state = d.enter or state
    assert state is State.LOST_SEARCH and d.fly is Fly.SETPOINT
    return policy, d.setpoint, t


@pytest.mark.parametrize("lost_for_s", [1.5, 2.5])
def test_search_goes_to_the_robots_predicted_track_on_a_circle(lost_for_s):
    radius, speed = 5.0, 2.0
    w = speed / radius
    policy, sp, t = _search(w, lost_for_s)
    truth = np.array([radius * math.sin(w * t), radius * (1.0 - math.cos(w * t))])
    pred = policy.prediction
    assert pred is not None
    assert np.linalg.norm(pred.r_s - truth) < 0.05, (pred.r_s, truth)
    # The search flies along the track's tangent now (plus the approach), not the
    # tangent the robot was last seen on.
    tangent = speed * np.array([math.cos(w * t), math.sin(w * t)])
    assert np.allclose(pred.v_s, tangent, atol=1e-6)
    v = np.array([sp.vx_m_s, sp.vy_m_s])
    bearing = math.atan2(truth[1], truth[0])  # of the robot, seen from the UAV
    assert sp.vy_m_s > 0.5 and math.cos(math.atan2(v[1], v[0]) - bearing) > 0.8
    # Straight on (no yaw rate) the prediction would be far off the track: what the
    # yaw rate of the generator's target filter buys.
    straight, _, _ = _search(0.0, lost_for_s)
    assert straight.prediction is not None
    assert np.linalg.norm(straight.prediction.r_s - truth) > 0.4


def test_straight_robot_prediction_is_unchanged_by_a_zero_yaw_rate():
    policy, sp, t = _search(0.0, 2.0)
    assert policy.prediction is not None
    assert np.allclose(policy.prediction.r_s, [2.0 * t, 0.0])
    assert sp.vx_m_s > 2.0 and abs(sp.vy_m_s) < 1e-9  # the robot's speed plus the approach
