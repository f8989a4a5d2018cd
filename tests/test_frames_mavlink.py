"""FLU <-> FRD/NED conversions and the MAVLink messages perch builds, checked against
pymavlink's own encoding and decoding (build with the adapter's code, pack, parse with
a fresh pymavlink parser, check every field)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from perch.autopilot import frames
from perch.autopilot.mavlink import (
    AutopilotKind,
    MavlinkConfig,
    landing_target_message,
    mavutil,
    parse_connection,
    px4_custom_mode,
    px4_mode_name,
    set_mode_params,
    velocity_target_message,
)
from perch.geometry import rotation_s_b
from perch.messages import Attitude, PoseEstimate, RelativePose, VelocitySetpoint

mavlink: Any = mavutil.mavlink
F32 = 1e-6  # float32 round trip, relative


def roundtrip(msg: Any) -> Any:
    """Pack ``msg`` as perch's side would send it, parse it as the vehicle would."""
    sender = mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
    buf = msg.pack(sender)
    parser = mavlink.MAVLink(None)
    decoded = parser.parse_buffer(buf)
    assert decoded is not None and len(decoded) == 1
    out = decoded[0]
    assert out.get_type() == msg.get_type()
    assert out.get_srcSystem() == 255 and out.get_srcComponent() == 191
    return out


def encoder() -> Any:
    return mavlink.MAVLink(None, srcSystem=255, srcComponent=191)


def estimate(p_s: tuple[float, float, float], yaw: float = 0.0, t_s: float = 1.0,
             ) -> PoseEstimate:
    x, y, z = p_s
    c, s = math.cos(-yaw), math.sin(-yaw)
    inv = RelativePose(-(c * x - s * y), -(s * x + c * y), -z, -yaw)
    return PoseEstimate(t_s=t_s, pattern_in_stabilized=RelativePose(x, y, z, yaw),
                        uav_in_pattern=inv, method="test", marker_ids=(1,),
                        marker_areas_px=(100.0,), reprojection_error_px=0.1)


# ---------------------------------------------------------------- velocity set-point


def test_type_mask_ignores_position_acceleration_and_yaw_only() -> None:
    m = frames.TYPE_MASK_VELOCITY_YAW_RATE
    assert m == 0x05C7 == 1479
    ignored = {e.name for k, e in mavlink.enums["POSITION_TARGET_TYPEMASK"].items()
               if k & m and e.name != "POSITION_TARGET_TYPEMASK_ENUM_END"}
    assert ignored == {
        "POSITION_TARGET_TYPEMASK_X_IGNORE", "POSITION_TARGET_TYPEMASK_Y_IGNORE",
        "POSITION_TARGET_TYPEMASK_Z_IGNORE", "POSITION_TARGET_TYPEMASK_AX_IGNORE",
        "POSITION_TARGET_TYPEMASK_AY_IGNORE", "POSITION_TARGET_TYPEMASK_AZ_IGNORE",
        "POSITION_TARGET_TYPEMASK_YAW_IGNORE"}
    assert not m & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    assert not m & mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET
    assert frames.MAV_FRAME_BODY_NED == mavlink.MAV_FRAME_BODY_NED
    assert frames.MAV_FRAME_BODY_FRD == mavlink.MAV_FRAME_BODY_FRD
    assert frames.MAV_FRAME_LOCAL_NED == mavlink.MAV_FRAME_LOCAL_NED
    assert frames.MAV_FRAME_LOCAL_OFFSET_NED == mavlink.MAV_FRAME_LOCAL_OFFSET_NED
    assert frames.MAV_FRAME_BODY_OFFSET_NED == mavlink.MAV_FRAME_BODY_OFFSET_NED


@pytest.mark.parametrize(("sp", "expected"), [
    ((1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),    # forward -> +x forward
    ((0.0, 1.0, 0.0, 0.0), (0.0, -1.0, 0.0, 0.0)),   # left -> -y (y is right)
    ((0.0, 0.0, 1.0, 0.0), (0.0, 0.0, -1.0, 0.0)),   # up -> -z (z is down)
    ((0.0, 0.0, 0.0, 0.5), (0.0, 0.0, 0.0, -0.5)),   # counter-clockwise -> negative yaw rate
])
def test_each_axis_sign(sp: tuple[float, float, float, float],
                        expected: tuple[float, float, float, float]) -> None:
    msg = roundtrip(velocity_target_message(encoder(), VelocitySetpoint(0.0, *sp), 0, 1, 1))
    assert (msg.vx, msg.vy, msg.vz, msg.yaw_rate) == pytest.approx(expected)


def test_velocity_message_every_field() -> None:
    rng = np.random.default_rng(0)
    for k in range(50):
        vx, vy, vz, wz = rng.uniform(-3.0, 3.0, size=4)
        sp = VelocitySetpoint(t_s=float(k), vx_m_s=vx, vy_m_s=vy, vz_m_s=vz, wz_rad_s=wz)
        boot_ms = int(rng.integers(0, 2**32))
        msg = roundtrip(velocity_target_message(encoder(), sp, boot_ms, 7, 3))
        assert msg.time_boot_ms == boot_ms
        assert (msg.target_system, msg.target_component) == (7, 3)
        assert msg.coordinate_frame == mavlink.MAV_FRAME_BODY_NED
        assert msg.type_mask == 0x05C7
        assert (msg.x, msg.y, msg.z) == (0.0, 0.0, 0.0)
        assert (msg.afx, msg.afy, msg.afz, msg.yaw) == (0.0, 0.0, 0.0, 0.0)
        assert msg.vx == pytest.approx(vx, rel=F32)
        assert msg.vy == pytest.approx(-vy, rel=F32)
        assert msg.vz == pytest.approx(-vz, rel=F32)
        assert msg.yaw_rate == pytest.approx(-wz, rel=F32)
        back = frames.setpoint_from_body_ned_velocity(
            sp.t_s, frames.BodyNedVelocity(msg.vx, msg.vy, msg.vz, msg.yaw_rate))
        assert (back.vx_m_s, back.vy_m_s, back.vz_m_s, back.wz_rad_s) == pytest.approx(
            (vx, vy, vz, wz), rel=1e-6)


def test_body_ned_rotates_by_heading_only() -> None:
    v = frames.BodyNedVelocity(forward_m_s=1.0, right_m_s=0.0, down_m_s=0.5, yaw_rate_rad_s=0.0)
    # Heading east (90 degrees clockwise from north): forward is east, down stays down.
    assert frames.ned_velocity_from_body_ned(v, math.pi / 2) == pytest.approx((0.0, 1.0, 0.5))
    right = frames.BodyNedVelocity(0.0, 1.0, 0.0, 0.0)
    assert frames.ned_velocity_from_body_ned(right, math.pi / 2) == pytest.approx(
        (-1.0, 0.0, 0.0))  # right of east is south
    rng = np.random.default_rng(1)
    for _ in range(100):
        f, r, d, yaw = rng.uniform(-3, 3, size=4)
        ned = frames.ned_velocity_from_body_ned(frames.BodyNedVelocity(f, r, d, 0.0), yaw)
        assert frames.stabilized_velocity_from_ned(*ned, yaw) == pytest.approx(
            (f, -r, -d), abs=1e-12)


# ---------------------------------------------------------------- attitude, headings, ENU


def test_attitude_message_to_perch_attitude() -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        roll, pitch, yaw = rng.uniform(-0.5, 0.5, size=3)
        msg = roundtrip(encoder().attitude_encode(1234, roll, pitch, yaw, 0.0, 0.0, 0.0))
        att = frames.attitude_from_mavlink(msg.time_boot_ms * 1e-3, msg.roll, msg.pitch)
        assert att.t_s == pytest.approx(1.234)
        assert att.roll_rad == pytest.approx(roll, rel=F32)
        assert att.pitch_rad == pytest.approx(-pitch, rel=F32)
    # A nose-up MAVLink pitch tilts the body's forward axis up in s; a right-down roll
    # lifts its left axis.
    nose_up = frames.attitude_from_mavlink(0.0, 0.0, 0.2)
    assert (rotation_s_b(nose_up) @ [1.0, 0.0, 0.0])[2] > 0
    right_down = frames.attitude_from_mavlink(0.0, 0.2, 0.0)
    assert (rotation_s_b(right_down) @ [0.0, 1.0, 0.0])[2] > 0


def test_headings_and_yaw_rates() -> None:
    assert frames.yaw_enu_from_ned(0.0) == pytest.approx(math.pi / 2)  # north
    assert frames.yaw_enu_from_ned(math.pi / 2) == pytest.approx(0.0)  # east
    assert frames.yaw_ned_from_enu(math.pi) == pytest.approx(-math.pi / 2)  # west
    rng = np.random.default_rng(3)
    for yaw in rng.uniform(-math.pi, math.pi, size=50):
        assert frames.yaw_ned_from_enu(frames.yaw_enu_from_ned(yaw)) == pytest.approx(yaw)
    assert frames.yaw_rate_ned_from_flu(0.3) == -0.3
    assert frames.yaw_rate_flu_from_ned(-0.3) == 0.3


def test_local_position_ned_to_enu() -> None:
    msg = roundtrip(encoder().local_position_ned_encode(10, 3.0, 4.0, -2.0, 1.0, -0.5, 0.25))
    assert frames.enu_from_ned(msg.x, msg.y, msg.z) == pytest.approx((4.0, 3.0, 2.0))
    assert frames.enu_from_ned(msg.vx, msg.vy, msg.vz) == pytest.approx((-0.5, 1.0, -0.25))
    rng = np.random.default_rng(4)
    for v in rng.uniform(-9, 9, size=(20, 3)):
        assert frames.ned_from_enu(*frames.enu_from_ned(*v)) == pytest.approx(tuple(v))


# ---------------------------------------------------------------- LANDING_TARGET


def test_landing_target_ardupilot_level() -> None:
    # Pattern 1 m ahead, 2 m left and 3 m below the level vehicle.
    est = estimate((1.0, 2.0, -3.0))
    msg = roundtrip(landing_target_message(encoder(), AutopilotKind.ARDUPILOT, est, 5_000_000,
                                           Attitude.level(), None, None))
    assert msg.frame == mavlink.MAV_FRAME_BODY_FRD
    assert (msg.x, msg.y, msg.z) == pytest.approx((1.0, -2.0, 3.0))
    assert msg.distance == pytest.approx(math.sqrt(14.0))
    assert msg.position_valid == 1
    assert msg.time_usec == 5_000_000
    assert msg.type == mavlink.LANDING_TARGET_TYPE_VISION_FIDUCIAL
    assert list(msg.q) == [1.0, 0.0, 0.0, 0.0]
    assert (msg.target_num, msg.size_x, msg.size_y) == (0, 0.0, 0.0)
    # ArduPilot rebuilds the line of sight from the angles as (-tan(ay), tan(ax), 1).
    los = np.array([-math.tan(msg.angle_y), math.tan(msg.angle_x), 1.0])
    assert los / np.linalg.norm(los) == pytest.approx(
        np.array([msg.x, msg.y, msg.z]) / msg.distance, abs=1e-6)


def test_landing_target_ardupilot_tilted_is_in_the_body() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        p_s = tuple(rng.uniform([-2, -2, -6], [2, 2, -1]))
        att = Attitude(0.0, *rng.uniform(-0.3, 0.3, size=2))
        msg = roundtrip(landing_target_message(encoder(), AutopilotKind.ARDUPILOT,
                                               estimate(p_s), 0, att, None, None))
        flu_b = np.array([msg.x, -msg.y, -msg.z])
        assert rotation_s_b(att) @ flu_b == pytest.approx(np.array(p_s), abs=1e-5)
        assert msg.distance == pytest.approx(float(np.linalg.norm(p_s)), rel=F32)


def test_landing_target_px4_local_ned() -> None:
    # Heading east; pattern 2 m ahead and 1 m left (north), 3 m below a vehicle at
    # north 10, east 5, 3 m up: the target is at north 11, east 7, on the ground.
    est = estimate((2.0, 1.0, -3.0))
    msg = roundtrip(landing_target_message(encoder(), AutopilotKind.PX4, est, 7, None,
                                           math.pi / 2, (10.0, 5.0, -3.0)))
    assert msg.frame == mavlink.MAV_FRAME_LOCAL_NED
    assert (msg.x, msg.y, msg.z) == pytest.approx((11.0, 7.0, 0.0), abs=1e-6)
    assert msg.position_valid == 1
    assert msg.distance == pytest.approx(math.sqrt(14.0))


def test_landing_target_needs_its_inputs() -> None:
    from perch.autopilot.base import AutopilotError
    with pytest.raises(AutopilotError, match="attitude"):
        landing_target_message(encoder(), AutopilotKind.ARDUPILOT, estimate((0, 0, -2)), 0,
                               None, None, None)
    with pytest.raises(AutopilotError, match="LOCAL_POSITION_NED"):
        landing_target_message(encoder(), AutopilotKind.PX4, estimate((0, 0, -2)), 0,
                               None, 0.0, None)


# ---------------------------------------------------------------- modes and commands


def test_set_mode_commands_decode_to_the_mode() -> None:
    for name, number in (("GUIDED", 4), ("LAND", 9), ("LOITER", 5)):
        p = set_mode_params(AutopilotKind.ARDUPILOT, name)
        msg = roundtrip(encoder().command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                                      *p, 0, 0, 0, 0))
        assert msg.param1 == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert msg.param2 == number
        assert mavutil.mode_mapping_acm[int(msg.param2)] == name
    for name in ("OFFBOARD", "LAND", "LOITER", "POSCTL"):
        _, main, sub = set_mode_params(AutopilotKind.PX4, name)
        custom = px4_custom_mode(int(main), int(sub))
        assert mavutil.interpret_px4_mode(0, custom) == name == px4_mode_name(custom)
    assert px4_custom_mode(6) == 6 << 16
    with pytest.raises(ValueError, match="GUIDEDX"):
        set_mode_params(AutopilotKind.ARDUPILOT, "GUIDEDX")
    with pytest.raises(ValueError, match="GUIDED"):
        set_mode_params(AutopilotKind.PX4, "GUIDED")


# ---------------------------------------------------------------- connection strings, config


@pytest.mark.parametrize(("url", "device", "baud"), [
    ("/dev/ttyACM0:921600", "/dev/ttyACM0", 921600),
    ("/dev/ttyUSB0", "/dev/ttyUSB0", 115200),
    ("COM3:57600", "COM3", 57600),
    ("udp:0.0.0.0:14550", "udp:0.0.0.0:14550", None),
    ("udpout:192.168.1.10:14550", "udpout:192.168.1.10:14550", None),
    ("tcp:127.0.0.1:5760", "tcp:127.0.0.1:5760", None),
])
def test_parse_connection(url: str, device: str, baud: int | None) -> None:
    spec = parse_connection(url)
    assert (spec.device, spec.baud) == (device, baud)


@pytest.mark.parametrize("url", ["", "tcp:127.0.0.1", "udp:host:notaport",
                                 "/dev/ttyACM0:fast", "bluetooth:xx"])
def test_parse_connection_refuses(url: str) -> None:
    with pytest.raises(ValueError, match="connection string"):
        parse_connection(url)


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="link_timeout_s"):
        MavlinkConfig(link_timeout_s=0.0)
    with pytest.raises(ValueError, match="autopilot"):
        MavlinkConfig(autopilot="inav")
    with pytest.raises(ValueError, match="clock"):
        MavlinkConfig(clock="wall")
    with pytest.raises(ValueError, match="source_system"):
        MavlinkConfig(source_system=0)
