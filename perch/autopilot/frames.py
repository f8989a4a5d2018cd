"""Every conversion between perch's frames and MAVLink's, and nowhere else.

perch speaks the stabilized frame ``s`` (FLU: x forward, y left, z up, level,
turning with the UAV's heading) and FLU Euler angles (``docs/conventions.md``);
MAVLink speaks NED (local: x north, y east, z down) and FRD (body: x forward,
y right, z down), with angles and rates positive clockwise seen from above.
The simulator's world ``w`` is ENU (x east, y north, z up). These pure
functions are the only place where one becomes the other; the MAVLink adapter
(:mod:`perch.autopilot.mavlink`) and perch's MAVLink simulator endpoint
(:mod:`perch.sim.mavlink_endpoint`) both use them, and
``tests/test_frames_mavlink.py`` checks them against pymavlink's own encoding
and decoding.

The velocity set-point frame (``MAV_FRAME_BODY_NED``, 8)
    ArduCopter rotates the x and y of a ``BODY_NED`` (and ``BODY_OFFSET_NED``, 9)
    velocity by the vehicle's current heading only (``rotate_body_frame_to_NE``
    in ``ArduCopter/GCS_MAVLink_Copter.cpp``, ``handle_message_set_position_target_local_ned``),
    and keeps z positive down: x forward, y right, z down, level. That is
    exactly ``s`` with y and z negated, whatever the tilt. PX4 documents
    ``MAV_FRAME_BODY_NED`` the same way for offboard velocity set-points.

Yaw rate
    MAVLink's ``yaw_rate`` is about the down axis: positive turns the nose
    clockwise seen from above (ArduPilot's "Copter Commands in Guided Mode"
    example ``... 1 1479 ... 0.174``: "rotate clock-wise at 10deg/sec"). perch's
    ``wz_rad_s`` is about the up axis, positive counter-clockwise. One sign flip.

Attitude
    MAVLink ``ATTITUDE`` roll is positive right side down (same as perch's FLU
    roll), pitch positive nose up (perch's FLU pitch is positive nose down),
    yaw positive clockwise from north. :func:`attitude_from_mavlink` keeps the
    roll and negates the pitch (``Attitude.from_autopilot``).

Headings
    A NED yaw ``psi_ned`` (clockwise from north) is the ENU yaw
    ``pi/2 - psi_ned`` (counter-clockwise from east).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perch.geometry import rotate_planar, rotate_planar_inverse, rotation_s_b, wrap_angle
from perch.messages import Attitude, RelativePose, VelocitySetpoint

__all__ = [
    "MAV_FRAME_BODY_FRD",
    "MAV_FRAME_BODY_NED",
    "MAV_FRAME_BODY_OFFSET_NED",
    "MAV_FRAME_LOCAL_NED",
    "MAV_FRAME_LOCAL_OFFSET_NED",
    "TYPE_MASK_POSITION_VELOCITY_YAW",
    "TYPE_MASK_POSITION_YAW",
    "TYPE_MASK_VELOCITY_ACCEL_YAW_RATE",
    "TYPE_MASK_VELOCITY_YAW_RATE",
    "BodyNedVelocity",
    "attitude_from_mavlink",
    "body_frd_from_stabilized",
    "body_ned_velocity_from_setpoint",
    "enu_from_ned",
    "landing_target_body_frd",
    "landing_target_local_ned",
    "ned_from_enu",
    "ned_velocity_from_body_ned",
    "setpoint_from_body_ned_velocity",
    "stabilized_velocity_from_ned",
    "yaw_enu_from_ned",
    "yaw_ned_from_enu",
    "yaw_rate_flu_from_ned",
    "yaw_rate_ned_from_flu",
]

#: MAV_FRAME values (MAVLink common.xml), spelled out so the flight code needs no pymavlink.
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_LOCAL_OFFSET_NED = 7
MAV_FRAME_BODY_NED = 8
MAV_FRAME_BODY_OFFSET_NED = 9
MAV_FRAME_BODY_FRD = 12

#: ``POSITION_TARGET_TYPEMASK`` bits set = fields the vehicle ignores: position x, y, z
#: (0x007), acceleration x, y, z (0x1C0) and yaw angle (0x400); velocity (0x038) and
#: yaw rate (0x800) are used, force (0x200) is not set. 0x05C7 = 1479 decimal, ArduPilot's
#: own "rotate at a yaw rate with a velocity" example. Never drop the yaw rate (0x0DC7):
#: ArduCopter then yaws by ``WP_YAW_BEHAVIOR`` (default: face the direction of travel).
TYPE_MASK_VELOCITY_YAW_RATE = 0x05C7
#: PX4's velocity set-point with an acceleration feed-forward (``BODY_NED``): velocity,
#: acceleration and yaw rate used; position (0x007) and yaw angle (0x400) ignored. PX4
#: rotates the acceleration by the vehicle's full attitude (body FRD to NED) and adds it
#: to its velocity controller's output.
TYPE_MASK_VELOCITY_ACCEL_YAW_RATE = 0x0407
#: PX4's position hold in ``MAV_FRAME_LOCAL_NED``: position x, y, z and yaw angle used;
#: velocity (0x038), acceleration (0x1C0) and yaw rate (0x800) ignored. PX4's
#: ``handle_message_set_position_target_local_ned`` turns each ignored field into NaN and
#: flies a position set-point (``offboard_control_mode.position``).
TYPE_MASK_POSITION_YAW = 0x09F8
#: PX4's take-off ramp in ``MAV_FRAME_LOCAL_NED``: position, velocity (feed-forward) and
#: yaw angle used; acceleration (0x1C0) and yaw rate (0x800) ignored.
TYPE_MASK_POSITION_VELOCITY_YAW = 0x09C0


@dataclass(frozen=True)
class BodyNedVelocity:
    """A velocity set-point as ``SET_POSITION_TARGET_LOCAL_NED`` carries it in ``BODY_NED``.

    forward_m_s : along the heading, level (m/s, + forward).
    right_m_s : level, 90 degrees clockwise of the heading (m/s, + right).
    down_m_s : vertical (m/s, + down).
    yaw_rate_rad_s : about the down axis (rad/s, + clockwise seen from above).
    """

    forward_m_s: float
    right_m_s: float
    down_m_s: float
    yaw_rate_rad_s: float


def body_ned_velocity_from_setpoint(setpoint: VelocitySetpoint) -> BodyNedVelocity:
    """perch's set-point in ``s`` (FLU, yaw rate counter-clockwise) as ``BODY_NED`` fields.

    ``(vx, vy, vz, wz)`` -> ``(vx, -vy, -vz, -wz)``: forward stays, left becomes
    right, up becomes down, counter-clockwise becomes clockwise.
    """
    return BodyNedVelocity(forward_m_s=setpoint.vx_m_s, right_m_s=-setpoint.vy_m_s,
                           down_m_s=-setpoint.vz_m_s, yaw_rate_rad_s=-setpoint.wz_rad_s)


def setpoint_from_body_ned_velocity(t_s: float, v: BodyNedVelocity) -> VelocitySetpoint:
    """The inverse of :func:`body_ned_velocity_from_setpoint` (what the vehicle was asked)."""
    return VelocitySetpoint(t_s=t_s, vx_m_s=v.forward_m_s, vy_m_s=-v.right_m_s,
                            vz_m_s=-v.down_m_s, wz_rad_s=-v.yaw_rate_rad_s)


def yaw_rate_ned_from_flu(wz_rad_s: float) -> float:
    """Yaw rate about up (+ counter-clockwise) -> about down (+ clockwise), rad/s."""
    return -wz_rad_s


def yaw_rate_flu_from_ned(yaw_rate_rad_s: float) -> float:
    """Yaw rate about down (+ clockwise, MAVLink ``yawspeed``) -> about up (+ counter-clockwise)."""
    return -yaw_rate_rad_s


def attitude_from_mavlink(t_s: float, roll_rad: float, pitch_rad: float) -> Attitude:
    """perch's :class:`~perch.messages.Attitude` from MAVLink ``ATTITUDE`` roll and pitch.

    roll_rad : MAVLink roll, + right side down (kept).
    pitch_rad : MAVLink pitch, + nose up (negated: perch's pitch is + nose down).
    """
    return Attitude.from_autopilot(t_s, roll_rad, pitch_rad)


def yaw_enu_from_ned(yaw_ned_rad: float) -> float:
    """Heading clockwise from north -> counter-clockwise from east, wrapped to (-pi, pi]."""
    return float(wrap_angle(0.5 * math.pi - yaw_ned_rad))


def yaw_ned_from_enu(yaw_enu_rad: float) -> float:
    """Heading counter-clockwise from east -> clockwise from north, wrapped to (-pi, pi]."""
    return float(wrap_angle(0.5 * math.pi - yaw_enu_rad))


def enu_from_ned(x_n: float, y_e: float, z_d: float) -> tuple[float, float, float]:
    """A NED vector (north, east, down) as ENU (east, north, up); positions or velocities.

    ``LOCAL_POSITION_NED`` -> the simulator's world ``w`` (relative to the EKF origin).
    """
    return (y_e, x_n, -z_d)


def ned_from_enu(x_e: float, y_n: float, z_u: float) -> tuple[float, float, float]:
    """An ENU vector (east, north, up) as NED (north, east, down); the inverse of
    :func:`enu_from_ned` (the swap is its own inverse)."""
    return (y_n, x_e, -z_u)


def ned_velocity_from_body_ned(v: BodyNedVelocity, yaw_ned_rad: float,
                               ) -> tuple[float, float, float]:
    """A ``BODY_NED`` velocity as local NED, rotated by the heading ``yaw_ned_rad`` only
    (clockwise from north), z unchanged: what ArduCopter does on arrival."""
    return (*rotate_planar(v.forward_m_s, v.right_m_s, yaw_ned_rad), v.down_m_s)


def stabilized_velocity_from_ned(vn_m_s: float, ve_m_s: float, vd_m_s: float,
                                 yaw_ned_rad: float) -> tuple[float, float, float]:
    """A local NED velocity in ``s`` (FLU): ``(forward, left, up)`` m/s.

    yaw_ned_rad : the vehicle's heading, clockwise from north (MAVLink ``ATTITUDE.yaw``).
    """
    forward, right = rotate_planar_inverse(vn_m_s, ve_m_s, yaw_ned_rad)
    return (forward, -right, -vd_m_s)


def body_frd_from_stabilized(p_s: tuple[float, float, float], attitude: Attitude,
                             ) -> tuple[float, float, float]:
    """A vector in ``s`` written in the tilted body frame FRD (m).

    ``p_b = R_s_b.T p_s`` (FLU body, from ``attitude``), then ``(x, -y, -z)``.
    """
    p_b = rotation_s_b(attitude).T @ np.asarray(p_s, dtype=float)
    return (float(p_b[0]), float(-p_b[1]), float(-p_b[2]))


def landing_target_body_frd(pattern_in_stabilized: RelativePose, attitude: Attitude,
                            ) -> tuple[float, float, float, float]:
    """``LANDING_TARGET`` fields ``(x, y, z, distance)`` for ArduPilot (``MAV_FRAME_BODY_FRD``).

    pattern_in_stabilized : ``T_s_p`` view of a :class:`~perch.messages.PoseEstimate`
        (the pattern origin in ``s``, z < 0 above it).
    attitude : roll and pitch at the estimate's capture time.

    ArduPilot's ``AC_PrecLand_MAVLink`` takes ``(x, y, z) / distance`` as the unit
    line-of-sight vector in the vehicle's body frame FRD (``position_valid = 1``,
    ``distance > 0`` required), so the vector is rotated into the tilted body.
    """
    p = (pattern_in_stabilized.x_m, pattern_in_stabilized.y_m, pattern_in_stabilized.z_m)
    x, y, z = body_frd_from_stabilized(p, attitude)
    return (x, y, z, math.sqrt(x * x + y * y + z * z))


def landing_target_local_ned(pattern_in_stabilized: RelativePose, yaw_ned_rad: float,
                             vehicle_ned_m: tuple[float, float, float],
                             ) -> tuple[float, float, float]:
    """``LANDING_TARGET`` fields ``(x, y, z)`` for PX4 (``MAV_FRAME_LOCAL_NED``, m).

    PX4's ``MavlinkReceiver::handle_message_landing_target`` accepts only
    ``MAV_FRAME_LOCAL_NED`` with ``position_valid``, as the target's *absolute*
    position in the local frame: the vehicle's ``LOCAL_POSITION_NED`` plus the
    pattern's offset from ``s`` rotated by the heading ``yaw_ned_rad``.
    """
    p = pattern_in_stabilized
    c, s = math.cos(yaw_ned_rad), math.sin(yaw_ned_rad)
    forward, right, down = p.x_m, -p.y_m, -p.z_m
    return (vehicle_ned_m[0] + c * forward - s * right,
            vehicle_ned_m[1] + s * forward + c * right,
            vehicle_ned_m[2] + down)
