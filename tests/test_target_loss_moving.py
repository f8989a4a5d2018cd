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


def _lose_accelerating(a_s: np.ndarray | None, v0: float = 0.8):
    cfg = MissionConfig()
    policy = TargetLossPolicy(cfg)
    policy.start(0.0, State.GOTO, _estimate_under_the_uav(0.0), np.array([v0, 0.0]),
                 np.zeros(3), 0.0, 0.0, robot_a_s=a_s)
    return policy, cfg


def test_a_robot_lost_while_speeding_up_is_predicted_to_go_on_speeding_up():
    """Lost at 0.8 m/s while accelerating at 1 m/s^2 towards a 1.5 m/s cruise (the
    land-moving-gusty robot leaving rest): the prediction speeds up, its acceleration
    fading (search_robot_accel_tau_s), and stays far closer to the robot than the
    constant-velocity one, which fell behind it by over a metre."""
    a = np.array([1.0, 0.0])
    with_a, cfg = _lose_accelerating(a)
    without, _ = _lose_accelerating(None)
    t, x_true, v_true = 0.0, 0.0, 0.8
    for _ in range(round(2.5 / DT)):
        for p in (with_a, without):
            p.advance(DT, np.zeros(3), 0.0)
        x_true += v_true * DT
        v_true = min(v_true + 1.0 * DT, 1.5)
        t += DT
    assert with_a.prediction is not None and without.prediction is not None
    err_a = abs(with_a.prediction.r_s[0] - x_true)
    err_cv = abs(without.prediction.r_s[0] - x_true)
    assert err_cv > 1.0 and err_a < 0.35 * err_cv, (err_a, err_cv)
    tau = cfg.search_robot_accel_tau_s
    assert with_a.prediction.v_s[0] == pytest.approx(0.8 + 1.0 * tau * (1 - math.exp(-t / tau)),
                                                     abs=0.03)


def test_an_accelerated_prediction_keeps_to_the_top_speed_and_never_reverses():
    fast, cfg = _lose_accelerating(np.array([3.0, 0.0]), v0=2.0)
    stopping, _ = _lose_accelerating(np.array([-2.0, 0.0]), v0=0.5)
    for _ in range(round(5.0 / DT)):
        fast.advance(DT, np.zeros(3), 0.0)
        stopping.advance(DT, np.zeros(3), 0.0)
    assert fast.prediction is not None and stopping.prediction is not None
    assert np.hypot(*fast.prediction.v_s) == pytest.approx(cfg.search_robot_max_speed_m_s)
    # slowing down at 2 m/s^2 from 0.5 m/s: stops after ~0.3 s, does not drive backwards
    assert np.allclose(stopping.prediction.v_s, 0.0)
    assert 0.05 < stopping.prediction.r_s[0] < 0.25


def test_the_search_says_the_trend_it_follows():
    policy, cfg = _lose_accelerating(np.array([0.0, 1.2]))
    t, state, d = 0.0, State.LOST_COAST, None
    while state is State.LOST_COAST:
        t = round(t + DT, 9)
        policy.advance(DT, np.zeros(3), 0.0)
        d = policy.step(t, state, seen=False)
        state = d.enter or state
    assert d is not None and "seen speeding up or slowing down at 1.2 m/s^2" in d.why
    steady, _ = _lose_accelerating(None)
    d = steady.step(cfg.coast_s + 0.1, State.LOST_COAST, seen=False)
    assert d.enter is State.LOST_SEARCH and "speeding up" not in d.why


def test_a_robot_lost_while_starting_off_is_in_view_when_the_camera_sees_again() -> None:
    """The robot starts from rest at 1 m/s^2 towards 1.6 m/s (land-moving-gusty's start)
    under a UAV following 3 m above; the camera goes blind 0.6 s into the ramp for 2.5 s.
    The search predicts the robot from the target filter's constant-acceleration fit,
    whose velocity does not lag as the filter's does: when the camera sees again, the
    robot is in view and the UAV resumes following. Before (the filter's lagging
    velocity and its velocities' slope), the UAV was 2.1 m behind its set-point, the
    robot out of view, still searching."""
    from test_mission import P_F, airborne, fly

    ctrl, plant = airborne(at=P_F)
    fly(ctrl, plant, 3.0)
    speed, t_ramp = 0.0, 0.0
    while t_ramp < 3.1:
        plant.occluded = plant.occluded or t_ramp >= 0.6 - 1e-9
        speed = min(speed + 1.0 * DT, 1.6)
        plant.robot_v_p = np.array([0.0, speed, 0.0])
        fly(ctrl, plant, DT)
        t_ramp = round(t_ramp + DT, 9)
    assert ctrl.state == "lost_search"
    behind_m = P_F.y_m - plant.uav_in_pattern().y_m
    plant.occluded = False
    assert plant.visible() and behind_m < 1.5, behind_m
    log = fly(ctrl, plant, 0.5)
    assert log.states[-1] == "goto"
