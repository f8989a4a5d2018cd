"""What PX4 SIH showed (issue 17), played by perch's endpoint (``EndpointConfig(autopilot=
"px4")``) so the fast tests cover the PX4 adapter without PX4 (tests/test_px4.py flies
PX4 itself): a mode change is confirmed by the HEARTBEAT, not the ACK; the take-off ends
where the controller says it does; a hold holds a position (PX4's velocity control
drifts); the keep-alive beats PX4's offboard-loss failsafe, and silence triggers it.

The endpoint runs in real time sped up; every wait has a timeout.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from perch.autopilot.base import AutopilotError
from perch.autopilot.mavlink import MavlinkAutopilot, MavlinkConfig, mavutil
from perch.messages import PoseEstimate, RelativePose, VehicleStatus, VelocitySetpoint
from perch.mission.takeoff import takeoff_reached
from perch.sim.mavlink_endpoint import EndpointConfig, MavlinkSimEndpoint
from perch.sim.multirotor import FlightMode, Multirotor, MultirotorConfig

mavlink: Any = mavutil.mavlink
SPEEDUP = 10.0
#: For tests that pause between set-points: the keep-alive's hold (px4_keepalive_s of
#: vehicle time) must not come between them on a loaded machine.
SLOW = 3.0
PX4 = EndpointConfig(autopilot="px4", heartbeat_rate_hz=4.0)
FAST = MavlinkConfig(clock="vehicle", connect_timeout_s=5.0, link_timeout_s=2.0,
                     command_timeout_s=0.5, arm_timeout_s=5.0, takeoff_timeout_s=20.0,
                     px4_takeoff_speed_m_s=2.0, px4_mode_timeout_s=1.0, position_rate_hz=20.0,
                     state_rate_hz=10.0)


def wait_for(condition: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


@contextmanager
def linked(endpoint_config: EndpointConfig = PX4, config: MavlinkConfig = FAST,
           speedup: float = SPEEDUP) -> Iterator[tuple[MavlinkSimEndpoint, MavlinkAutopilot]]:
    v = Multirotor(MultirotorConfig.default(), np.random.default_rng(0),
                   position_w=(0.0, 0.0, 0.0), yaw_rad=0.6, airborne=False)
    with MavlinkSimEndpoint(v, "udpin:127.0.0.1:0", endpoint_config) as ep:
        ep.start(speedup)
        with MavlinkAutopilot(ep.connect_url, config) as ap:
            assert wait_for(lambda: ap.local_pose() is not None)
            yield ep, ap


def vehicle_s(ep: MavlinkSimEndpoint, duration_s: float) -> None:
    """Wait until ``duration_s`` of vehicle time has passed."""
    end = ep.t_s + duration_s
    assert wait_for(lambda: ep.t_s >= end, duration_s / SPEEDUP * 4 + 2.0)


def test_px4_offboard_accepted_without_a_stream_is_not_a_mode_change() -> None:
    # PX4 ACKs OFFBOARD ACCEPTED with no set-point stream and stays in its mode: the
    # HEARTBEAT says so, and perch says it instead of believing the ACK.
    with linked() as (ep, ap):
        assert ap.mode == "LOITER"
        with pytest.raises(AutopilotError, match=r"PX4 accepted OFFBOARD but its HEARTBEAT "
                                                 r"still shows LOITER"):
            ap.set_mode("OFFBOARD")
        assert ep.mode == "LOITER"
        ap.set_mode("LAND")  # a mode PX4 does enter: returns once the HEARTBEAT shows it
        assert ap.mode == "LAND" and ep.mode == "LAND"


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_takeoff_returns_when_the_controller_calls_it_complete(autopilot: str) -> None:
    # One notion of "take-off complete" (perch.mission.takeoff): the adapter returns
    # exactly when the controller's test passes, on both autopilots (the adapter once
    # stopped at 5 % below the height, the controller at 0.15 m: at 6 m, 0.15 m apart).
    config = EndpointConfig(autopilot=autopilot, heartbeat_rate_hz=4.0)
    with linked(config) as (_ep, ap):
        ap.arm_and_takeoff(6.0)
        assert takeoff_reached(ap.status(), 6.0), ap.status().altitude_m


def test_px4_takeoff_holds_its_height_and_a_hold_holds_its_position() -> None:
    # PX4's velocity control drifts (SIH: metres in a minute under zero velocity); perch's
    # take-off ends on a position hold at the height, and hold() holds a position.
    with linked() as (ep, ap):
        ap.arm_and_takeoff(2.0)
        assert ep.mode == "OFFBOARD"
        vehicle_s(ep, 1.0)
        p0 = np.array(ep.state().position_w)
        assert abs(p0[2] - 2.0) < 0.2, p0  # no overshoot past the height
        ap.send_velocity(VelocitySetpoint(0.0, 1.0, 0.0, 0.0, 0.0))  # fly a little...
        vehicle_s(ep, 1.0)
        for _ in range(10):  # ...then what the controller sends to stop: zero velocity
            ap.hold()
            time.sleep(0.05)
        p1 = np.array(ep.state().position_w)
        vehicle_s(ep, 6.0)  # hold() said once: the keep-alive holds it meanwhile
        p2 = np.array(ep.state().position_w)
        assert np.linalg.norm(p2 - p1) < 0.15, (p1, p2)
        assert ep.mode == "OFFBOARD"  # the keep-alive beat the offboard-loss failsafe


def test_px4_landing_target_is_where_the_pattern_was_at_the_capture() -> None:
    # PX4 takes LANDING_TARGET as an absolute local position: the vehicle's position at
    # the image's capture time plus the offset, not its newest (0.3 m further at 1 m/s)
    with linked(config=replace(FAST, px4_keepalive_s=0.45), speedup=SLOW) as (ep, ap):
        ap.arm_and_takeoff(1.5)
        for _ in range(30):  # ~1 m/s forward
            ap.send_velocity(VelocitySetpoint(0.0, 1.0, 0.0, 0.0, 0.0))
            vehicle_s(ep, 0.05)
        local, boot = ap._local_ned, ap._local_boot_s
        assert local is not None and boot is not None and math.hypot(*local[3:5]) > 0.7
        below = RelativePose(0.0, 0.0, -1.0, 0.0)  # the pattern straight below, 1 m
        ap.send_landing_target(PoseEstimate(
            t_s=boot - 0.3, pattern_in_stabilized=below, uav_in_pattern=below,
            method="board", marker_ids=(1,), marker_areas_px=(100.0,),
            reprojection_error_px=0.1))
        assert wait_for(lambda: len(ep.landing_targets) == 1)
        m = ep.landing_targets[0]
        n, e, _, vn, ve, _ = local
        then = (n - 0.3 * vn, e - 0.3 * ve)
        assert math.hypot(m.x - then[0], m.y - then[1]) < 0.1, (m.x, m.y, then)
        assert math.hypot(m.x - n, m.y - e) > 0.15  # not the newest position


def test_px4_offboard_loss_without_the_keepalive_lands() -> None:
    with linked() as (ep, ap):
        ap.arm_and_takeoff(1.5)
        ap.close()  # no keep-alive any more: PX4's COM_OF_LOSS_T (1 s) runs out
        assert wait_for(lambda: ep.mode == "LAND", 3.0)
        assert wait_for(lambda: ep.vehicle.mode is FlightMode.LANDED, 10.0)


def test_px4_set_points_in_other_frames_are_refused_and_not_flown() -> None:
    with linked() as (ep, ap):
        ap.arm_and_takeoff(1.5)
        n = len(ep.accepted_targets)
        ap._conn.mav.set_position_target_local_ned_send(
            0, ap._target_system, ap._target_component, mavlink.MAV_FRAME_BODY_FRD,
            0x05C7, 0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0)
        vehicle_s(ep, 0.5)
        assert len(ep.accepted_targets) - n < 15  # only the adapter's own holds...
        assert all(t[1] != mavlink.MAV_FRAME_BODY_FRD for t in ep.accepted_targets)


def test_px4_keepalive_slower_than_2_hz_is_refused() -> None:
    with pytest.raises(ValueError, match=r"px4_keepalive_s must be below 0.5 s.*got 1.0"):
        MavlinkConfig(px4_keepalive_s=1.0)


def test_endpoint_refuses_an_unknown_autopilot() -> None:
    with pytest.raises(ValueError, match=r"autopilot must be 'ardupilot' or 'px4', got 'px5'"):
        EndpointConfig(autopilot="px5")
    with pytest.raises(ValueError, match="px4_velocity_drift_ned_m_s"):
        EndpointConfig(px4_velocity_drift_ned_m_s=(0.0, math.nan, 0.0))


@pytest.mark.parametrize("gain", [1.8, 0.0])
def test_px4_velocity_set_points_carry_the_acceleration_feed_forward(gain: float) -> None:
    # PX4's velocity loop follows 0.55 s late at 0.74-0.81 of the command (SIH): perch adds
    # gain x (commanded - measured velocity) as PX4's acceleration feed-forward, level, in
    # body FRD (PX4 rotates it by the attitude); 0 sends the plain velocity (0x05C7).
    config = replace(FAST, px4_xy_accel_gain_per_s=gain, px4_xy_accel_int_gain_per_s2=0.0,
                     px4_z_accel_gain_per_s=0.0)
    sent = _feed_forward_sent(config, VelocitySetpoint(0.0, 1.0, -0.5, 0.0, 0.0))  # fwd, right
    if not gain:
        assert sent is None
        return
    assert sent is not None
    frame, (ax, ay, az), _ = sent
    assert frame == mavlink.MAV_FRAME_BODY_NED
    assert ax == pytest.approx(gain * 1.0, abs=0.3)  # forward: hovering, 1 m/s short
    assert ay == pytest.approx(gain * 0.5, abs=0.3)  # right = -left
    assert abs(az) < 0.2  # no vertical feed-forward (level, small tilt)


def _feed_forward_sent(config: MavlinkConfig, setpoint: VelocitySetpoint,
                       ) -> tuple[int, tuple[float, float, float], VehicleStatus] | None:
    """Hover, send ``setpoint``: the velocity set-point's type mask checked (0x0407 with
    a feed-forward, 0x05C7 without), then (frame, the feed-forward, the status right
    after), or None when none was sent."""
    gains = (config.px4_xy_accel_gain_per_s, config.px4_xy_accel_int_gain_per_s2,
             config.px4_z_accel_gain_per_s)
    with linked(config=config) as (ep, ap):
        ap.arm_and_takeoff(1.5)
        vehicle_s(ep, 0.5)
        n = len(ep.accepted_targets)
        ap.send_velocity(setpoint)
        assert wait_for(lambda: len(ep.accepted_targets) > n)
        velocity = [t for t in ep.accepted_targets[n:] if t[1] == mavlink.MAV_FRAME_BODY_NED]
        assert velocity and velocity[0][2] == (0x0407 if any(gains) else 0x05C7)
        if not any(gains):
            assert ep.px4_accelerations == []
            return None
        _, frame, accel = ep.px4_accelerations[-1]
        return frame, accel, ap.status()


def test_px4_feed_forward_integrates_the_velocity_shortfall_and_restarts_at_a_hold() -> None:
    # SIH's drag (SIH_KDV) kept PX4 16-26 % slower than commanded: PX4's own integrator
    # (MPC_XY_VEL_I_ACC 0.4) takes ~10 s to learn it, so perch's feed-forward carries
    # ki x the integral of (commanded - measured velocity), in s, restarted at every hold.
    ki = 2.0
    config = replace(FAST, px4_xy_accel_gain_per_s=0.0, px4_xy_accel_int_gain_per_s2=ki,
                     px4_z_accel_gain_per_s=0.0, px4_keepalive_s=0.45)
    with linked(config=config, speedup=SLOW) as (ep, ap):
        ap.arm_and_takeoff(1.5)
        vehicle_s(ep, 0.5)
        forward = VelocitySetpoint(0.0, 1.0, 0.0, 0.0, 0.0)  # 1 m/s forward from a hover
        n = len(ep.px4_accelerations)
        t0 = ap.time_s()
        ap.send_velocity(forward)
        assert wait_for(lambda: len(ep.px4_accelerations) > n)
        assert ep.px4_accelerations[-1][2] == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
        ax_prev = 0.0
        for _ in range(4):
            vehicle_s(ep, 0.05)
            n = len(ep.px4_accelerations)
            ap.send_velocity(forward)
            assert wait_for(lambda n=n: len(ep.px4_accelerations) > n)
            ax, ay, _ = ep.px4_accelerations[-1][2]
            assert ax > ax_prev  # the vehicle is still short of 1 m/s forward: it grows
            ax_prev = ax
        assert ax_prev <= ki * 1.05 * (ap.time_s() - t0) + 0.05  # |shortfall| <= 1 m/s
        assert abs(ay) < 0.2 * ax_prev  # along the shortfall, forward
        ap.hold()  # a hold restarts it
        vehicle_s(ep, 0.2)
        n = len(ep.px4_accelerations)
        ap.send_velocity(forward)
        assert wait_for(lambda: len(ep.px4_accelerations) > n)
        assert ep.px4_accelerations[-1][2] == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)


@pytest.mark.parametrize("gain", [2.0, 0.0])
def test_px4_vertical_velocity_set_points_carry_a_vertical_feed_forward(gain: float) -> None:
    # SIH: PX4's vertical velocity followed perch's 0.4-0.75 s late, so real-land's descent
    # to 0.5 m went on to 0.24-0.30 m (the pattern leaves the view at ~0.3 m): perch adds
    # gain x (commanded - measured vertical velocity) to the feed-forward, down in FRD.
    config = replace(FAST, px4_xy_accel_gain_per_s=0.0, px4_xy_accel_int_gain_per_s2=0.0,
                     px4_z_accel_gain_per_s=gain)
    sent = _feed_forward_sent(config, VelocitySetpoint(0.0, 0.0, 0.0, -0.5, 0.0))  # down
    if not gain:
        assert sent is None
        return
    assert sent is not None
    _, (ax, ay, az), status = sent
    assert status.velocity_s is not None  # the shortfall as measured (it settles still)
    assert az == pytest.approx(gain * (0.5 + status.velocity_s[2]), abs=0.15)
    assert az > 0.6  # down (FRD): hovering, about 0.5 m/s short
    assert abs(ax) < 0.2 and abs(ay) < 0.2  # no horizontal part with its gains at 0


@pytest.mark.parametrize("gain", [-1.0, math.nan, 11.0])
def test_px4_z_accel_gain_out_of_range_is_refused(gain: float) -> None:
    with pytest.raises(ValueError, match=r"px4_z_accel_gain_per_s must be a number in "
                                         r"\[0, 10\] 1/s \(0: off\), got"):
        MavlinkConfig(px4_z_accel_gain_per_s=gain)


@pytest.mark.parametrize("gain", [-1.0, math.nan, 11.0])
def test_px4_accel_int_gain_out_of_range_is_refused(gain: float) -> None:
    with pytest.raises(ValueError, match=r"px4_xy_accel_int_gain_per_s2 must be a number "
                                         r"in \[0, 10\]"):
        MavlinkConfig(px4_xy_accel_int_gain_per_s2=gain)


@pytest.mark.parametrize("gain", [-1.0, math.nan, 11.0])
def test_px4_accel_gain_out_of_range_is_refused(gain: float) -> None:
    with pytest.raises(ValueError, match=r"px4_xy_accel_gain_per_s must be a number in "
                                         r"\[0, 10\]"):
        MavlinkConfig(px4_xy_accel_gain_per_s=gain)
