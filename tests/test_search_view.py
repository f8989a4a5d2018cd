"""The target-loss search climbs only as far as the view needs and gives up by one rule
(issue 13): the predicted robot position's uncertainty against the camera's view."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from perch.camera import CameraModel
from perch.messages import PoseEstimate, RelativePose
from perch.mission.config import MissionConfig
from perch.mission.prediction import PredictionUncertainty, view_half_angle_rad
from perch.mission.states import Fly, State
from perch.mission.target_loss import TargetLossPolicy

DT = 0.05
TAN_VIEW = math.tan(math.radians(21.0))  # the paper's 69 x 42 deg camera: its narrow side


def _estimate(t_s: float, height_m: float) -> PoseEstimate:
    return PoseEstimate(t_s=t_s, pattern_in_stabilized=RelativePose(0.0, 0.0, -height_m, 0.0),
                        uav_in_pattern=RelativePose(0.0, 0.0, height_m, 0.0), method="simulated",
                        marker_ids=(946,), marker_areas_px=(1000.0,), reprojection_error_px=0.3)


def _lose(cfg: MissionConfig, uncertainty: PredictionUncertainty | None = None,
          height_m: float = 1.5, speed_m_s: float = 0.0) -> TargetLossPolicy:
    """Seen at t = 0 right under a hovering UAV, lost at estimate_max_age_s."""
    policy = TargetLossPolicy(cfg, view_half_angle_rad(CameraModel.paper_default()))
    d = policy.start(cfg.estimate_max_age_s, State.GOTO, _estimate(0.0, height_m),
                     np.array([speed_m_s, 0.0]), np.zeros(3), 0.0, 0.0, uncertainty)
    assert d.enter is State.LOST_COAST
    return policy


def _run(policy: TargetLossPolicy, cfg: MissionConfig, until_s: float):
    """Step the policy (the UAV hovers) until it gives up or ``until_s``; the decisions."""
    state, t, out = State.LOST_COAST, cfg.estimate_max_age_s, []
    while t < until_s:
        t = round(t + DT, 9)
        policy.advance(DT, np.zeros(3), 0.0)
        d = policy.step(t, state, seen=False)
        out.append((t, d))
        if d.fly is Fly.FAILSAFE:
            break
        state = d.enter or state
    return out


def test_the_paper_cameras_view_half_angle_is_its_narrow_side() -> None:
    assert view_half_angle_rad(CameraModel.paper_default()) == pytest.approx(
        math.radians(21.0), abs=2e-3)
    wide = CameraModel.from_fov(hfov_deg=90.0, vfov_deg=60.0)
    assert view_half_angle_rad(wide) == pytest.approx(math.radians(30.0), abs=2e-3)


def test_uncertainty_grows_with_time_speed_and_acceleration() -> None:
    base = PredictionUncertainty(0.02, 0.1, 0.05, 0.0, 0.1, 2.5)
    r = [base.radius_m(t) for t in (0.0, 1.0, 2.0, 4.0)]
    assert r[0] == pytest.approx(0.02) and all(a < b for a, b in itertools.pairwise(r))
    assert base.radius_m(2.0) == pytest.approx(math.hypot(0.02, 0.2) + 0.5 * 0.1 * 4.0)
    fast = PredictionUncertainty(0.02, 0.1, 0.05, 2.0, 0.1, 2.5)  # the turn rate's share
    assert fast.radius_m(3.0) > base.radius_m(3.0) + 0.2
    hard = PredictionUncertainty(0.02, 0.1, 0.05, 0.0, 1.0, 2.5)
    assert hard.radius_m(2.0) == pytest.approx(math.hypot(0.02, 0.2) + 2.0)
    # past its top speed's worth of velocity change the drift grows linearly, not as t^2
    assert hard.radius_m(5.0) == pytest.approx(math.hypot(0.02, 0.5) + 2.5 * (5.0 - 1.25))


def test_search_climbs_only_as_far_as_the_view_needs() -> None:
    """Before, the search climbed at search_climb_m_s from its first step to
    search_height_m; now it holds its height while the view there covers where the
    robot may be, then climbs to the height that does."""
    cfg = MissionConfig()
    policy = _lose(cfg)
    steps = [(t, d) for t, d in _run(policy, cfg, 4.0) if d.fly is Fly.SETPOINT]
    assert steps
    for t, d in steps:
        needed = (0.5 * cfg.search_robot_accel_m_s2 * t * t) / TAN_VIEW
        assert policy.search_height_m(t) == pytest.approx(min(needed, cfg.search_height_m),
                                                          rel=2e-3)
        assert d.setpoint is not None
        climbing = d.setpoint.vz_m_s > 0.0
        assert climbing == (policy.prediction.height_m < policy.search_height_m(t)), t
    first = [d.setpoint.vz_m_s for _, d in steps]
    assert first[0] == 0.0  # 1.2 s after the robot was seen: 1.5 m sees 0.58 m, enough
    # a faster-growing uncertainty (an unsure velocity) needs the height sooner
    unsure = _lose(cfg, PredictionUncertainty(0.02, 0.3, 0.0, 0.0, 0.1, 2.5))
    assert unsure.search_height_m(2.0) > policy.search_height_m(2.0) + 0.5


@pytest.mark.parametrize("fraction", [0.5, 1.0])
def test_search_gives_up_when_the_view_at_the_ceiling_covers_too_little(
        fraction: float) -> None:
    cfg = MissionConfig(search_s=20.0, search_give_up_view_fraction=fraction)
    policy = _lose(cfg)
    out = _run(policy, cfg, 30.0)
    t_end, last = out[-1]
    assert last.fly is Fly.FAILSAFE
    view = cfg.search_height_m * TAN_VIEW  # 1.34 m at 3.5 m
    # the rule: 1/2 a t^2 (the motion was known exactly) exceeds view / fraction
    t_rule = math.sqrt(2.0 * view / fraction / cfg.search_robot_accel_m_s2)
    assert t_end - DT <= t_rule < t_end + 1e-9
    assert (f"the 1.34 m the view covers at search_height_m 3.5 m is less than "
            f"search_give_up_view_fraction {fraction} of that") in last.why
    assert t_end - cfg.estimate_max_age_s - cfg.coast_s < cfg.search_s  # before search_s


def test_the_default_search_outlasts_the_one_sigma_view() -> None:
    """By default the search goes on while the view holds only part of the 1-sigma
    disc (hovering instead loses a moving robot for sure): with a robot tracked at
    2 m/s it gives up later than a rule that needs the whole disc in view."""
    tracked = PredictionUncertainty(0.02, 0.13, 0.036, 2.0, 0.1, 2.5)
    t_default = _run(_lose(MissionConfig(search_s=20.0), tracked),
                     MissionConfig(search_s=20.0), 30.0)[-1][0]
    whole = MissionConfig(search_s=20.0, search_give_up_view_fraction=1.0)
    t_whole = _run(_lose(whole, tracked), whole, 30.0)[-1][0]
    assert t_default > t_whole + 1.0


def test_search_s_still_bounds_the_search() -> None:
    cfg = MissionConfig(search_s=1.0)
    out = _run(_lose(cfg), cfg, 20.0)
    t_end, last = out[-1]
    assert last.fly is Fly.FAILSAFE and "search gave up after search_s 1.0 s" in last.why
    start = cfg.estimate_max_age_s + cfg.coast_s
    assert start + cfg.search_s < t_end <= start + cfg.search_s + 2 * DT


def test_an_unsure_estimate_gives_up_sooner() -> None:
    cfg = MissionConfig(search_s=20.0)
    sure = _run(_lose(cfg), cfg, 20.0)[-1][0]
    unsure = _run(_lose(cfg, PredictionUncertainty(0.02, 0.3, 0.0, 0.0, 0.1, 2.5)), cfg,
                  20.0)[-1][0]
    assert unsure < sure - 1.0


def test_robot_accel_config_is_validated() -> None:
    from perch.mission.config import MissionConfigError
    with pytest.raises(MissionConfigError, match="search_robot_accel_m_s2"):
        MissionConfig(search_robot_accel_m_s2=0.0)
    with pytest.raises(MissionConfigError, match="search_robot_max_speed_m_s"):
        MissionConfig.from_dict({"search_robot_max_speed_m_s": "fast"})
    with pytest.raises(MissionConfigError, match="robot_velocity_window_s"):
        MissionConfig.from_dict({"robot_velocity_window_s": 1.0})  # gone: one estimate


def test_failsafe_land_hands_over_to_the_autopilots_landing() -> None:
    """failsafe: land (ArduPilot's "land vertically", PX4's Fallback): once the search
    gives up the autopilot lands where the UAV is, said by an event."""
    from test_mission import P_A, airborne, fly

    from perch.mission import Failsafe
    from perch.mission.types import Action
    cfg = MissionConfig(failsafe="land")
    assert cfg.failsafe is Failsafe.LAND and cfg.to_dict()["failsafe"] == "land"
    ctrl, plant = airborne(cfg, at=P_A)
    plant.occluded = True
    log = fly(ctrl, plant, 12.0, until="autopilot_land")
    assert ctrl.state == "autopilot_land" and "lost_search" in log.states
    assert log.outputs[-1].action is Action.LAND
    assert any("search gave up; failsafe: the autopilot lands where the UAV is" in e
               for e in log.events)
    fly(ctrl, plant, 10.0, until="landed")
    assert ctrl.state == "landed"


@pytest.mark.slow
def test_perch_sim_finds_a_robot_hidden_for_a_while(monkeypatch) -> None:
    """Closed loop (the simulator: rendering, estimator, vehicle): the camera sees nothing
    for 2.5 s while the UAV follows a robot driving at 1 m/s. The UAV coasts, searches
    along the robot's track, climbing only as the view needs (before: to
    search_height_m from the start), and finds it again; no failsafe."""
    from perch.sim.pipeline import EstimatorPipeline
    from perch.sim.runner import run_scenario
    from perch.sim.scenario import scenario_from_dict

    hidden = (9.0, 11.5)
    deliver = EstimatorPipeline.deliver

    def blind(self, t):  # type: ignore[no-untyped-def]
        deliver(self, t)
        if hidden[0] <= t < hidden[1]:
            self.mailbox = None  # the detector found nothing: an occlusion
    monkeypatch.setattr(EstimatorPipeline, "deliver", blind)
    scenario = scenario_from_dict({
        "name": "hidden-robot", "seed": 0, "duration_s": 18,
        "vehicle": {"airborne": True, "height_m": 2.0},
        "robot": {"segments": [{"type": "straight", "speed_m_s": 1.0, "distance_m": 40.0}]},
        "timeline": [
            {"at_s": 0.2, "command": {"type": "set_mode", "mode": "autonomous"}},
            {"delay_s": 0.1, "command": {"type": "goto", "x_m": 0.0, "y_m": 0.0, "z_m": 2.0,
                                         "yaw_deg": 0}},
            {"at_s": 2.0, "action": "start_robot"},
        ],
    })
    result = run_scenario(scenario, render=True)
    log = result.log
    states = list(log["state"])
    texts = [e.text for e in result.events]
    assert "lost_search" in states and "failsafe" not in states
    assert any("climbing as the view needs" in t for t in texts)
    assert any("lost_search -> goto: pattern regained" in t for t in texts)
    search = np.array([s == "lost_search" for s in states])
    assert float(np.max(log["true_z_m"][search])) < 2.0 + 0.3  # climbed only a little
    # following again at the end, over the robot
    end = log["t_s"] > 16.0
    assert np.all(np.hypot(log["true_x_m"][end], log["true_y_m"][end]) < 0.3)
    assert states[-1] == "goto"
