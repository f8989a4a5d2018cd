"""``perch sim --vehicle external`` on PX4 SITL: the camera and the touchdown from the
simulator's ground truth (``HIL_STATE_QUATERNION``, :mod:`perch.sim.sih_truth`), the flight
code on the autopilot's estimate; ArduPilot keeps its estimate.

perch's endpoint plays PX4 SIH (``EndpointConfig(autopilot="px4")``) with an estimate that
is off in the air (``px4_estimate_error_ned_m``), as SIH's EKF is (0.37 m RMS).
"""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from perch.autopilot.mavlink import CommandRefused, LocalPose, MavlinkAutopilot, mavlink
from perch.camera import CameraModel
from perch.sim.external import (
    EXTERNAL_MAVLINK_CONFIG,
    TRUTH_POSE_SOURCE,
    ExternalConfig,
    ExternalVehicle,
    anchor_for,
    px4_ground_truth,
    run_external,
)
from perch.sim.loop import RunSeeds, build_world
from perch.sim.mavlink_endpoint import (
    EndpointConfig,
    MavlinkSimEndpoint,
    _quaternion_ned_from_euler,
)
from perch.sim.multirotor import Multirotor, MultirotorConfig
from perch.sim.scenario import scenario_from_dict
from perch.sim.sih_truth import GroundTruth, euler_from_quaternion_ned
from tests.test_sim_external import SPEEDUP, TAKEOFF_AND_LAND

#: PX4's estimate in the air: 0.3 m north, 0.2 m west of the truth, 0.1 m low.
ERROR_NED_M = (0.3, -0.2, 0.1)


def _px4_endpoint(error_ned_m: tuple[float, float, float] = ERROR_NED_M
                  ) -> MavlinkSimEndpoint:
    v = Multirotor(MultirotorConfig.default(), np.random.default_rng(0),
                   position_w=(3.0, -2.0, 0.0), yaw_rad=0.7, airborne=False)
    return MavlinkSimEndpoint(v, "udpin:127.0.0.1:0", EndpointConfig(
        autopilot="px4", prearm_ready_after_s=1.0, px4_estimate_error_ned_m=error_ned_m,
        px4_velocity_drift_ned_m_s=(0.0, 0.0, 0.0)))


def test_quaternion_to_euler_matches_the_endpoints_truth_stream() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        roll, pitch, yaw = rng.uniform(-1.4, 1.4, 3) * (1, 1, 2.2)
        q = _quaternion_ned_from_euler(roll, pitch, yaw)
        back = euler_from_quaternion_ned(*q)
        assert back == pytest.approx((roll, pitch, yaw), abs=1e-9)
        minus = euler_from_quaternion_ned(*(-c for c in q))  # q and -q: one rotation
        assert minus == pytest.approx((roll, pitch, yaw), abs=1e-9)
    with pytest.raises(ValueError, match=r"quaternion .* is not a rotation"):
        euler_from_quaternion_ned(0.0, 0.0, 0.0, 0.0)


def test_px4_run_renders_and_scores_from_the_truth_while_flying_the_estimate() -> None:
    # PX4's estimate is 0.36 m off in the air. perch's camera is drawn from SIH's truth, so
    # vision centres the real vehicle on the pattern and the touchdown scored is the real
    # one; on the estimate (the old pose source) the vehicle landed 0.36 m off while the
    # run reported a centred touchdown.
    scenario = scenario_from_dict(TAKEOFF_AND_LAND)
    with _px4_endpoint() as ep:
        start = ep.state().position_w
        ep.start(speedup=SPEEDUP)
        said: list[str] = []
        result = run_external(scenario, ep.connect_url, render=True,
                              on_progress=said.append)
        end = ep.state().position_w
    m = result.metrics
    assert m["pose_source"] == TRUTH_POSE_SOURCE
    assert any("ground truth: PX4's HIL_STATE_QUATERNION" in t for t in said)
    assert m["landed_on_platform"] is True
    # The vehicle really landed where it started (over the pattern origin), not 0.36 m
    # off, and the touchdown error perch reports is that real one.
    true_error = math.hypot(end[0] - start[0], end[1] - start[1])
    assert true_error < 0.1
    assert m["touchdown_error_m"] == pytest.approx(true_error, abs=0.03)
    # The flight code flew the estimate: its LOCAL_NED holds were in the estimate's frame.
    assert any(t[1] == 1 for t in ep.accepted_targets)
    # What limits PX4 SIH, measured in the run: the estimate against the truth in the air.
    assert m["estimate_vs_truth_xy_rms_m"] == pytest.approx(math.hypot(0.3, 0.2), abs=0.02)
    assert m["estimate_vs_truth_z_mean_m"] == pytest.approx(-0.1, abs=0.02)  # 0.1 m low
    # its velocity is the truth's here (a constant offset): no vertical bias either
    assert m["estimate_vs_truth_vz_mean_m_s"] == pytest.approx(0.0, abs=0.03)
    assert 0.0 <= m["estimate_vs_truth_vz_rms_m_s"] < 0.1
    assert m["estimate_vs_truth_samples"] > 50


def test_ardupilot_keeps_its_estimate_as_the_pose_source() -> None:
    # ArduCopter streams no HIL_STATE_QUATERNION (the endpoint refuses it, UNSUPPORTED),
    # and perch does not ask: its runs stay as they were.
    v = Multirotor(MultirotorConfig.default(), np.random.default_rng(0),
                   position_w=(0.0, 0.0, 0.0), yaw_rad=0.0, airborne=False)
    with MavlinkSimEndpoint(v, "udpin:127.0.0.1:0") as ep:
        ep.start(speedup=SPEEDUP)
        with MavlinkAutopilot(ep.connect_url, EXTERNAL_MAVLINK_CONFIG) as ap:
            with pytest.raises(CommandRefused, match="UNSUPPORTED"):
                ap.set_message_interval(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 50.0)


class _NoTruth:
    """An adapter of a PX4 that refuses the stream, or streams nothing."""

    def __init__(self, refuse: bool) -> None:
        self.refuse = refuse

    def subscribe(self, kind: str, callback: Any) -> None:
        pass

    def set_message_interval(self, msg_id: int, rate_hz: float) -> None:
        if self.refuse:
            raise CommandRefused(511, "MAV_CMD_SET_MESSAGE_INTERVAL", 3,
                                 "MAV_RESULT_UNSUPPORTED")

    def time_s(self) -> float:
        return 0.0

    def local_pose(self) -> None:
        return None


@pytest.mark.parametrize(("refuse", "said"), [
    (True, "HIL_STATE_QUATERNION refused"),
    (False, "no HIL_STATE_QUATERNION within 0.2 s"),
])
def test_px4_without_ground_truth_falls_back_to_the_estimate_and_says_so(
        refuse: bool, said: str) -> None:
    texts: list[str] = []
    truth = px4_ground_truth(_NoTruth(refuse), EXTERNAL_MAVLINK_CONFIG,  # type: ignore[arg-type]
                             ExternalConfig(truth_timeout_s=0.2), texts.append)
    assert truth is None
    assert len(texts) == 1 and said in texts[0] and "use its estimate" in texts[0]


def _hil(**fields: Any) -> SimpleNamespace:
    base: dict[str, Any] = dict(attitude_quaternion=[1.0, 0.0, 0.0, 0.0], lat=473977420,
                                lon=85455940, alt=489400, vx=0, vy=0, vz=0, yawspeed=0.0)
    base.update(fields)
    return SimpleNamespace(**base)


def test_ground_truth_projects_lat_lon_and_drops_a_bad_sample() -> None:
    truth = GroundTruth(_NoTruth(False))  # type: ignore[arg-type]
    truth.on_message(_hil())
    truth.on_message(_hil(attitude_quaternion=[0.0, 0.0, 0.0, 0.0]))  # not a rotation
    truth.on_message(_hil(yawspeed=math.nan))
    truth.on_message(_hil(lat=473977420 + 90, lon=85455940 - 100, alt=489400 + 2500,
                          vx=50, vy=-20, vz=-30))
    assert truth.received == 2 and truth.dropped == 2
    pose = truth.local_pose()
    assert pose is not None
    # 9e-6 deg north = 1.0007 m; 1e-5 deg of longitude at 47.4 deg = 0.7527 m west; 2.5 m up.
    assert (pose.x_e_m, pose.y_n_m, pose.z_u_m) == pytest.approx((-0.7527, 1.0007, 2.5),
                                                                 abs=1e-3)
    assert (pose.vx_e_m_s, pose.vy_n_m_s, pose.vz_u_m_s) == pytest.approx((-0.2, 0.5, 0.3))
    assert pose.yaw_enu_rad == pytest.approx(0.5 * math.pi)  # north, as the quaternion


def test_subscribe_refuses_a_message_the_flight_code_reads() -> None:
    ap = MavlinkAutopilot._detached()
    for kind in ("ATTITUDE", "LOCAL_POSITION_NED", "HEARTBEAT"):
        with pytest.raises(ValueError, match=f"'{kind}' is read by the adapter itself"):
            ap.subscribe(kind, lambda _msg: None)
    got: list[Any] = []
    ap.subscribe("HIL_STATE_QUATERNION", got.append)
    assert got == []


class _StoppedTruth:
    """A ground truth that sent one sample at t = 10 s, then nothing."""

    def __init__(self) -> None:
        self.pose = LocalPose(10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def local_pose(self) -> LocalPose:
        return self.pose

    def attitude_at(self, t_s: float) -> None:
        return None

    def latest_attitude(self) -> None:
        return None


class _Clock:
    def __init__(self) -> None:
        self.t = 10.0

    def time_s(self) -> float:
        return self.t

    def local_pose(self) -> None:
        return None


def test_a_stopped_ground_truth_is_said_once_and_its_return_too() -> None:
    scenario = scenario_from_dict(TAKEOFF_AND_LAND)
    world = build_world(scenario, RunSeeds.from_seed(0))
    ap, truth = _Clock(), _StoppedTruth()
    said: list[tuple[str, str]] = []
    vehicle = ExternalVehicle(ap, world, CameraModel.paper_default(),  # type: ignore[arg-type]
                              0.15, lambda src, text: said.append((src, text)),
                              truth=truth)  # type: ignore[arg-type]
    vehicle.begin(10.0, anchor_for(scenario, world.robot, truth.pose))
    n0 = round(10.0 / vehicle.dt_s)
    for k in range(1, round(3.0 / vehicle.dt_s)):
        ap.t = (n0 + k) * vehicle.dt_s
        vehicle.step(n0 + k)
    assert said == [("world", "no ground truth (HIL_STATE_QUATERNION) for more than 1 s: "
                              "the camera holds its last pose")]
    truth.pose = replace(truth.pose, t_s=ap.t)
    vehicle.step(n0 + k + 1)
    assert said[-1] == ("world", "ground truth (HIL_STATE_QUATERNION) back")


@pytest.mark.parametrize(("make", "message"), [
    (lambda: EndpointConfig(autopilot="px4", px4_estimate_error_ned_m=(0.1, math.nan, 0.0)),
     r"px4_estimate_error_ned_m must be 3 finite numbers .* got \(0\.1, nan, 0\.0\)"),
    (lambda: EndpointConfig(px4_estimate_error_ned_m=(0.1, 0.0, 0.0)),
     r"px4_estimate_error_ned_m is for autopilot='px4'"),
    (lambda: ExternalConfig(truth_timeout_s=0.0), r"truth_timeout_s"),
])
def test_truth_settings_out_of_range_are_refused_with_their_name(make: Any,
                                                                   message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make()
