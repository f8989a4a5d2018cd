"""The MAVLink adapter against perch's MAVLink simulator endpoint, over real loopback
links (127.0.0.1, free ports), and the endpoint's ArduCopter behaviour on its own.

The adapter tests run the endpoint in real time sped up (``SPEEDUP``); the endpoint
tests drive it in lockstep from a bare pymavlink client. Every wait has a timeout.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest

from perch.autopilot.base import Autopilot, AutopilotError
from perch.autopilot.mavlink import (
    CommandRefused,
    EventKind,
    LinkLost,
    MavlinkAutopilot,
    MavlinkConfig,
    UnsupportedVehicle,
    mavutil,
)
from perch.messages import PoseEstimate, RelativePose, VelocitySetpoint
from perch.mission.takeoff import takeoff_reached
from perch.sim.mavlink_endpoint import EndpointConfig, MavlinkSimEndpoint
from perch.sim.multirotor import FlightMode, Multirotor, MultirotorConfig

mavlink: Any = mavutil.mavlink
SPEEDUP = 5.0
YAW0 = 0.6  # initial heading in w (rad, counter-clockwise from east): not axis-aligned
FAST = MavlinkConfig(connect_timeout_s=5.0, link_timeout_s=1.0, command_timeout_s=0.5,
                     arm_timeout_s=5.0, takeoff_timeout_s=10.0)


def wait_for(condition: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


def vehicle(airborne: bool = False) -> Multirotor:
    return Multirotor(MultirotorConfig.default(), np.random.default_rng(0),
                      position_w=(0.0, 0.0, 10.0 if airborne else 0.0), yaw_rad=YAW0,
                      airborne=airborne)


@contextmanager
def linked(endpoint_config: EndpointConfig | None = None,
           config: MavlinkConfig = FAST, url: str = "udpin:127.0.0.1:0",
           speedup: float = SPEEDUP,
           ) -> Iterator[tuple[MavlinkSimEndpoint, MavlinkAutopilot]]:
    with MavlinkSimEndpoint(vehicle(), url, endpoint_config) as ep:
        ep.start(speedup)
        with MavlinkAutopilot(ep.connect_url, config) as ap:
            yield ep, ap


def stream(ap: MavlinkAutopilot, sp: VelocitySetpoint, wall_s: float) -> None:
    """Send ``sp`` at 20 Hz for ``wall_s`` seconds."""
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        ap.send_velocity(sp)
        time.sleep(0.05)


def kinds(ap: MavlinkAutopilot, events: list[Any]) -> set[EventKind]:
    events.extend(ap.events())
    return {e.kind for e in events}


# ---------------------------------------------------------------- flying


def test_flight_arm_takeoff_each_direction_yaw_and_land() -> None:
    with linked() as (ep, ap):
        assert isinstance(ap, Autopilot)
        assert ap.status().landed and not ap.status().armed
        ap.arm_and_takeoff(1.5)
        st = ap.status()
        assert st.armed and st.in_air and st.guided
        assert takeoff_reached(st, 1.5)  # the controller's notion (perch.mission.takeoff)
        assert ep.state().position_w[2] == pytest.approx(1.5, abs=0.25)
        assert ep.mode == "GUIDED"

        # Each direction of s: the vehicle moves that way in the world, whatever its heading.
        yaw = ep.state().yaw_rad
        c, s = math.cos(yaw), math.sin(yaw)
        for v_s in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
            p0 = np.array(ep.state().position_w)
            stream(ap, VelocitySetpoint(0.0, *map(float, v_s), 0.0), 0.5)
            d = np.array(ep.state().position_w) - p0
            expected = np.array([c * v_s[0] - s * v_s[1], s * v_s[0] + c * v_s[1], v_s[2]])
            assert np.linalg.norm(d) > 0.5, (v_s, d)
            assert d @ expected / np.linalg.norm(d) > 0.9, (v_s, d)
            stream(ap, VelocitySetpoint.zero(0.0), 0.4)

        # Moving forward, the adapter reports the velocity in s (FLU).
        stream(ap, VelocitySetpoint(0.0, 1.0, 0.0, 0.0, 0.0), 0.4)
        v_s = ap.status().velocity_s
        assert v_s is not None and v_s[0] == pytest.approx(1.0, abs=0.2)
        assert abs(v_s[1]) < 0.2
        stream(ap, VelocitySetpoint.zero(0.0), 0.3)

        # A positive (counter-clockwise) yaw rate turns the nose counter-clockwise.
        yaw0 = ep.state().yaw_rad
        end = time.monotonic() + 0.4
        rates = []
        while time.monotonic() < end:
            ap.send_velocity(VelocitySetpoint(0.0, 0.0, 0.0, 0.0, 0.5))
            time.sleep(0.05)
            rates.append(ap.status().yaw_rate_rad_s)
        turned = (ep.state().yaw_rad - yaw0 + math.pi) % (2 * math.pi) - math.pi
        assert turned > 0.3
        assert max(r for r in rates if r is not None) > 0.3
        ap.hold()

        ap.land()
        assert not ap.status().guided
        assert ep.mode == "LAND"
        assert wait_for(lambda: ep.state().mode is FlightMode.LANDED, 10.0)
        assert wait_for(lambda: ap.status().landed and not ap.status().armed, 3.0)
        before = len(ep.accepted_targets)
        ap.send_velocity(VelocitySetpoint(0.0, 1.0, 0.0, 0.0, 0.0))  # not commanding
        assert ap.setpoints_dropped >= 1 and len(ep.accepted_targets) == before


def test_landing_target_reaches_the_vehicle() -> None:
    with linked() as (ep, ap):
        assert wait_for(lambda: ap.latest_attitude() is not None)
        est = PoseEstimate(t_s=ap.time_s() - 0.05,
                           pattern_in_stabilized=RelativePose(0.5, -0.25, -3.0, 0.0),
                           uav_in_pattern=RelativePose(-0.5, 0.25, 3.0, 0.0), method="test",
                           marker_ids=(1,), marker_areas_px=(1.0,), reprojection_error_px=0.1)
        ap.send_landing_target(est)
        assert wait_for(lambda: len(ep.landing_targets) == 1)
        lt = ep.landing_targets[0]
        assert lt.frame == mavlink.MAV_FRAME_BODY_FRD and lt.position_valid == 1
        # Landed, nearly level: ahead stays ahead, right of the UAV, below = +z.
        assert (lt.x, lt.y, lt.z) == pytest.approx((0.5, 0.25, 3.0), abs=0.05)


# ---------------------------------------------------------------- failures


def test_pilot_override_stops_commanding_and_says_so() -> None:
    with linked() as (ep, ap):
        ap.arm_and_takeoff(1.0)
        stream(ap, VelocitySetpoint(0.0, 1.0, 0.0, 0.0, 0.0), 0.2)
        ep.pilot_set_mode("LOITER")  # the pilot flips the mode switch
        events: list[Any] = []
        assert wait_for(lambda: EventKind.PILOT_OVERRIDE in kinds(ap, events), 3.0)
        assert any("LOITER" in e.message for e in events if e.kind is EventKind.PILOT_OVERRIDE)
        st = ap.status()
        assert not st.guided and ap.overridden and not ap.in_control
        sent = ap.setpoints_sent
        stream(ap, VelocitySetpoint(0.0, 2.0, 0.0, 0.0, 0.0), 0.3)
        assert ap.setpoints_sent == sent and ap.setpoints_dropped > 0
        # The vehicle holds (LOITER) instead of flying the dropped set-points.
        assert wait_for(lambda: math.hypot(*ep.state().velocity_w[:2]) < 0.2, 3.0)
        # perch takes the vehicle back only when asked.
        ap.take_control()
        assert ap.status().guided and ep.mode == "GUIDED"


def test_link_loss_is_reported_within_the_timeout() -> None:
    events: list[Any] = []
    with MavlinkSimEndpoint(vehicle(), "tcpin:127.0.0.1:0") as ep:
        ep.start(1.0)
        with MavlinkAutopilot(ep.connect_url, FAST) as ap:
            assert ap.link_ok
            # The autopilot's clock is related to ours: recent attitude interpolates.
            assert wait_for(lambda: ap.attitude_at(ap.time_s() - 0.1) is not None, 2.0)
            att = ap.attitude_at(ap.time_s() - 0.1)
            assert att is not None and abs(att.roll_rad) < 0.05
            assert ap.attitude_at(ap.time_s() - 10.0) is None
            assert ap.attitude_at(ap.time_s() + 1.0) is None
            ep.close()  # the vehicle (or the cable) goes away
            t0 = time.monotonic()
            assert wait_for(lambda: EventKind.LINK_LOST in kinds(ap, events), 4.0)
            assert time.monotonic() - t0 < FAST.link_timeout_s + 1.5
            assert not ap.link_ok and not ap.status().guided
            with pytest.raises(LinkLost, match="HEARTBEAT"):
                ap.send_velocity(VelocitySetpoint.zero(0.0))
            with pytest.raises(LinkLost):
                ap.set_mode("LOITER")


def test_refused_commands_raise_with_result_and_command() -> None:
    with linked() as (ep, ap):
        ep.refuse(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_DENIED)
        with pytest.raises(CommandRefused, match=r"MAV_CMD_DO_SET_MODE.*MAV_RESULT_DENIED") as exc:
            ap.take_control()
        assert exc.value.result == mavlink.MAV_RESULT_DENIED
        assert exc.value.command == mavlink.MAV_CMD_DO_SET_MODE
        assert isinstance(exc.value, AutopilotError)
        assert not ap.status().guided
        assert EventKind.COMMAND_REFUSED in kinds(ap, [])


def test_arming_waits_for_a_ready_vehicle_and_gives_up_with_the_reason() -> None:
    config = MavlinkConfig(connect_timeout_s=5.0, link_timeout_s=1.0, command_timeout_s=0.5,
                           arm_timeout_s=0.5)
    with linked(EndpointConfig(prearm_ready_after_s=1e6), config) as (ep, ap):
        with pytest.raises(CommandRefused, match=r"MAV_RESULT_FAILED.*PreArm") as exc:
            ap.arm_and_takeoff(1.0)
        assert exc.value.command_name == "MAV_CMD_COMPONENT_ARM_DISARM"
        assert not ep.armed
    events: list[Any] = []
    with linked(EndpointConfig(prearm_ready_after_s=3.0)) as (ep, ap):  # ready at 0.6 s wall
        ap.arm_and_takeoff(1.0)
        assert ep.armed and ap.status().in_air
        assert EventKind.PROGRESS in kinds(ap, events)


def test_unsupported_vehicle_is_refused_with_its_type() -> None:
    with MavlinkSimEndpoint(vehicle(), config=EndpointConfig(
            mav_type=mavlink.MAV_TYPE_FIXED_WING)) as ep:
        ep.start(SPEEDUP)
        with pytest.raises(UnsupportedVehicle, match="MAV_TYPE_FIXED_WING"):
            MavlinkAutopilot(ep.connect_url, FAST)
        with pytest.raises(UnsupportedVehicle, match="px4"):
            MavlinkAutopilot(ep.connect_url, MavlinkConfig(autopilot="px4",
                                                           connect_timeout_s=5.0))


def test_no_heartbeat_gives_a_clear_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))  # a silent peer
        port = s.getsockname()[1]
        t0 = time.monotonic()
        with pytest.raises(AutopilotError, match="no HEARTBEAT"):
            MavlinkAutopilot(f"udpout:127.0.0.1:{port}", MavlinkConfig(connect_timeout_s=0.3))
        assert time.monotonic() - t0 < 3.0


# ---------------------------------------------------------------- the endpoint, in lockstep


class Client:
    """A bare pymavlink ground station for lockstep endpoint tests."""

    def __init__(self, ep: MavlinkSimEndpoint) -> None:
        self.ep = ep
        self.conn: Any = mavutil.mavlink_connection(ep.connect_url, source_system=255,
                                                    source_component=190)

    def target(self, frame: int, mask: int, v: tuple[float, float, float],
               yaw_rate: float = 0.0) -> None:
        n = len(self.ep.accepted_targets)
        self.conn.mav.set_position_target_local_ned_send(0, 1, 1, frame, mask, 0, 0, 0, *v,
                                                         0, 0, 0, 0.0, yaw_rate)
        assert wait_for(lambda: (self.ep.poll(), len(self.ep.accepted_targets) > n)[1], 2.0)

    def command(self, command: int, *params: float) -> int:
        args = [*params] + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, command, 0, *args)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            self.ep.poll()
            msg = self.conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.05)
            if msg is not None and msg.command == command:
                return int(msg.result)
        raise AssertionError("no COMMAND_ACK")

    def close(self) -> None:
        self.conn.close()


@contextmanager
def lockstep() -> Iterator[tuple[MavlinkSimEndpoint, Client, Multirotor]]:
    v = vehicle(airborne=True)
    with MavlinkSimEndpoint(v) as ep:
        client = Client(ep)
        try:
            yield ep, client, v
        finally:
            client.close()


def speed(v: Multirotor) -> float:
    return math.hypot(*v.state.velocity_w[:2])


def test_endpoint_frames_rotate_as_arducopter() -> None:
    north = (0.0, 1.0)  # in w (ENU)
    ahead = (math.cos(YAW0), math.sin(YAW0))
    for frame, direction in ((mavlink.MAV_FRAME_LOCAL_NED, north),
                             (mavlink.MAV_FRAME_LOCAL_OFFSET_NED, north),
                             (mavlink.MAV_FRAME_BODY_NED, ahead),
                             (mavlink.MAV_FRAME_BODY_OFFSET_NED, ahead)):
        with lockstep() as (ep, client, v):
            p0 = np.array(v.position_w)
            client.target(frame, 0x05C7, (1.5, 0.0, -0.5))  # x = north or forward; z up
            ep.advance(2.0)
            d = np.array(v.position_w) - p0
            assert d[:2] @ np.array(direction) / np.linalg.norm(d[:2]) > 0.99, frame
            assert d[2] > 0.4  # NED z down: -0.5 climbs


def test_endpoint_body_frd_stops_and_holds() -> None:
    with lockstep() as (ep, client, v):
        client.target(mavlink.MAV_FRAME_BODY_NED, 0x05C7, (2.0, 0.0, 0.0))
        ep.advance(2.0)
        assert speed(v) > 1.5
        n = len(ep.accepted_targets)
        client.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, mavlink.MAV_FRAME_BODY_FRD, 0x05C7, 0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0)
        time.sleep(0.05)
        ep.advance(3.0)
        assert len(ep.accepted_targets) == n  # refused...
        assert speed(v) < 0.1  # ...and it stopped


def test_endpoint_guid_timeout_stops_after_three_seconds() -> None:
    with lockstep() as (ep, client, v):
        client.target(mavlink.MAV_FRAME_BODY_NED, 0x05C7, (2.0, 0.0, 0.0))
        ep.advance(2.8)
        assert speed(v) > 1.8  # still held at 2.8 s
        ep.advance(3.0)
        assert speed(v) < 0.1  # stopped after GUID_TIMEOUT (3 s) and braking


def test_endpoint_yaw_follows_travel_without_a_yaw_rate() -> None:
    with lockstep() as (ep, client, v):
        client.target(mavlink.MAV_FRAME_LOCAL_NED, 0x05C7, (2.0, 0.0, 0.0), yaw_rate=0.0)
        ep.advance(2.0)
        assert v.yaw_rad == pytest.approx(YAW0, abs=1e-6)  # a zero yaw rate keeps the nose
        client.target(mavlink.MAV_FRAME_LOCAL_NED, 0x0DC7, (2.0, 0.0, 0.0))  # no yaw rate
        ep.advance(3.0)
        assert v.yaw_rad == pytest.approx(math.pi / 2, abs=0.05)  # now faces north, its travel
        client.target(mavlink.MAV_FRAME_BODY_NED, 0x05C7, (0.0, 0.0, 0.0), yaw_rate=0.3)
        yaw0 = v.yaw_rad
        ep.advance(1.0)
        assert v.yaw_rad < yaw0 - 0.1  # positive MAVLink yaw rate = clockwise = ENU yaw falls


def test_endpoint_honours_velocity_only_in_guided() -> None:
    with lockstep() as (ep, client, v):
        assert client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 5) == mavlink.MAV_RESULT_ACCEPTED
        assert ep.mode == "LOITER"
        client.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, mavlink.MAV_FRAME_BODY_NED, 0x05C7, 0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0)
        time.sleep(0.05)
        ep.advance(2.0)
        assert ep.accepted_targets == [] and speed(v) < 0.05
        assert client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == \
            mavlink.MAV_RESULT_UNSUPPORTED  # RTL is not simulated
        assert client.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == \
            mavlink.MAV_RESULT_FAILED  # already flying


def test_close_stops_every_thread_and_socket() -> None:
    import threading
    with linked() as (ep, ap):
        assert ap.link_ok
    assert wait_for(lambda: not any(t.name.startswith("perch-mavlink")
                                    for t in threading.enumerate()), 5.0)
    ap.close()  # idempotent
    ep.close()


# ---------------------------------------------------------------- a misbehaving vehicle


def test_an_impostor_ack_does_not_complete_a_refused_command() -> None:
    with linked() as (ep, ap):
        ep.impostor_component = 154  # a gimbal answers ACCEPTED first to everything
        ep.refuse(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_DENIED)
        with pytest.raises(CommandRefused, match="MAV_RESULT_DENIED"):
            ap.take_control()
        assert ap.counters()["dropped_foreign_component"] >= 1


def test_nan_attitudes_and_a_gimbal_leave_the_history_whole() -> None:
    with linked() as (ep, ap):
        assert wait_for(lambda: len(ap._attitudes.times_s) > 10)
        ep.inject_nan_attitude(3)
        for _ in range(3):
            ep.send_as_component(154, landed_state=mavlink.MAV_LANDED_STATE_IN_AIR)
        assert wait_for(lambda: ap.counters()["dropped_nonfinite"] == 3
                        and ap.counters()["dropped_foreign_component"] >= 9)
        time.sleep(0.1)
        with ap._lock:
            times, values = list(ap._attitudes.times_s), list(ap._attitudes.samples)
        assert len(times) == len(values) and all(abs(a.roll_rad) < 0.1 for a in values)
        assert ap.attitude_at(ap.time_s() - 0.1) is not None
        st = ap.status()
        assert st.landed and st.altitude_m is not None and abs(st.altitude_m) < 1.0
        assert st.velocity_s is not None and max(map(abs, st.velocity_s)) < 0.5


def test_streams_that_stop_make_the_status_fields_missing_then_come_back() -> None:
    config = MavlinkConfig(connect_timeout_s=5.0, link_timeout_s=2.0, command_timeout_s=0.5,
                           stale_after_s=0.4)
    with linked(config=config, speedup=1.0) as (ep, ap):
        assert wait_for(lambda: ap.status().velocity_s is not None)
        ep.pause_streams()
        def all_missing() -> bool:
            st = ap.status()
            return st.velocity_s is None and st.attitude is None and st.altitude_m is None

        assert wait_for(all_missing, 2.0)  # each stream's last message ages on its own
        st = ap.status()
        assert ap.link_ok  # heartbeats go on: the link is not lost, only the data is stale
        assert st.ages_s["velocity_s"] > 0.4 and st.ages_s["armed"] < config.link_timeout_s
        ep.resume_streams()
        assert wait_for(lambda: ap.status().velocity_s is not None, 2.0)


def test_clock_sync_uses_timesync_where_the_autopilot_answers() -> None:
    # The endpoint answers TIMESYNC as ArduPilot's handle_timesync (tc1 = boot ns).
    with linked(speedup=1.0) as (ep, ap):
        assert wait_for(lambda: ap.clock_sync().source == "timesync", 3.0)
        sync = ap.clock_sync()
        assert sync.rtt_s is not None and sync.rtt_s < 0.1
        assert ep.timesync_requests >= 1 and ap.counters()["dropped_not_for_us"] == 0
        # The same two clocks as the filter relates (that one carries ATTITUDE's delay).
        assert wait_for(lambda: ap._clock.offset_s is not None, 2.0)
        assert sync.offset_s is not None
        assert abs(ap._clock.offset_s - sync.offset_s) < 0.1


def test_clock_sync_falls_back_to_the_filter_without_timesync_replies() -> None:
    # An autopilot that never answers: perch keeps asking and uses the filter.
    with linked(EndpointConfig(answer_timesync=False), speedup=1.0) as (ep, ap):
        assert wait_for(lambda: ep.timesync_requests >= 1 and ap._clock.offset_s is not None)
        time.sleep(0.2)
        sync = ap.clock_sync()
        assert sync.source == "timestamps" and sync.offset_s == ap._clock.offset_s
