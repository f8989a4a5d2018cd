"""The :class:`~perch.autopilot.base.Autopilot` of a real vehicle, over MAVLink (pymavlink).

:class:`MavlinkAutopilot` talks to ArduPilot Copter (GUIDED) or PX4 (OFFBOARD) over
serial, UDP or TCP, with the connection strings users know
(:func:`parse_connection`): ``/dev/ttyACM0:921600``, ``udp:0.0.0.0:14550``
(listen), ``udpout:192.168.1.10:14550``, ``tcp:127.0.0.1:5760`` (SITL). A
receive thread keeps the link: heartbeats both ways at 1 Hz, the streams it
asked for with ``MAV_CMD_SET_MESSAGE_INTERVAL`` (``ATTITUDE``,
``LOCAL_POSITION_NED``, ``EXTENDED_SYS_STATE``), ``COMMAND_ACK``, ``STATUSTEXT``.

Frames: everything crossing the :class:`~perch.autopilot.base.Autopilot` boundary is
perch's (``s`` FLU, FLU Euler angles); every conversion is a function of
:mod:`perch.autopilot.frames`.

Clocks: :meth:`MavlinkAutopilot.time_s` is this computer's ``time.monotonic()``
(``clock="companion"``, for real flights) or the vehicle's own ``time_boot_ms``
(``clock="vehicle"``, for SITL run faster than real time with ``--speedup``).
Each ``ATTITUDE`` sample keeps the autopilot's ``time_boot_ms``; the offset from
boot time to ours comes from MAVLink ``TIMESYNC`` round trips where the autopilot
answers them (ArduPilot and PX4 do; :mod:`perch.autopilot.timesync`: the
smallest-round-trip sample of the last 10, one request a second), else from a filter
over message timestamps: the smallest ``arrival - time_boot`` seen (the sample with
the least transport delay), allowed to drift up by 100 ppm (crystal drift). Both
reset when the autopilot reboots. :meth:`MavlinkAutopilot.attitude_at` interpolates
the history at an image's capture time.

ArduPilot Copter facts this adapter relies on, each checked against ArduPilot's
documentation or source (the issue observed them on SITL):

1. Velocity set-points are honoured only in GUIDED: ``handle_message_set_position_target_local_ned``
   returns at once unless ``copter.flightmode->in_guided_mode()``
   (``ArduCopter/GCS_MAVLink_Copter.cpp``).
2. Accepted frames are ``LOCAL_NED`` (1), ``LOCAL_OFFSET_NED`` (7), ``BODY_NED`` (8) and
   ``BODY_OFFSET_NED`` (9); any other (``BODY_FRD``, 12) calls ``mode_guided.init(true)``:
   stop and hold (same file). ``BODY_NED``/``BODY_OFFSET_NED`` velocities are rotated by
   the heading only (``rotate_body_frame_to_NE``), z stays down ("Copter Commands in
   Guided Mode", ardupilot.org/dev/docs/copter-commands-in-guided-mode.html: "Velocity
   ... relative to the current vehicle heading. Use this to specify the speed forward,
   right and down").
3. ``type_mask`` bits set are ignored fields (same page, ``POSITION_TARGET_TYPEMASK``);
   perch sends 0x05C7: position, acceleration and yaw angle ignored, velocity and yaw rate
   used (the page's own example ``1479`` = 0x05C7 "rotate clock-wise at 10deg/sec").
   With the yaw rate ignored as well, ``ModeGuided::set_yaw_state`` falls back to
   ``auto_yaw.set_mode_to_default()``, i.e. ``WP_YAW_BEHAVIOR`` (parameter
   documentation: "0:Never change yaw, 1:Face next waypoint, ..."; default 2 in
   ``ArduCopter/config.h``), and the nose turns to face the direction of travel. So a
   yaw rate is always sent, zero included.
4. A velocity set-point is held for ``GUID_TIMEOUT`` (parameter documentation: "Guided
   mode timeout after which vehicle will stop or return to level if no updates are
   received from caller", default 3.0 s, range 0.1-5; the Guided-mode page: "they
   should be re-sent every second (the vehicle will stop after 3 seconds if no command
   is received)"). perch resends at the control rate and never relies on the timeout:
   its own safety stops by sending zero.
5. ``MAV_CMD_NAV_TAKEOFF`` from ``COMMAND_LONG``: param7 is the altitude in metres
   above home (``handle_MAV_CMD_NAV_TAKEOFF``: ``MAV_FRAME_GLOBAL_RELATIVE_ALT``),
   refused (``FAILED``) unless armed and landed (``do_user_takeoff``).
6. Precision landing input: ``LANDING_TARGET`` in ``MAV_FRAME_BODY_FRD`` with
   ``position_valid = 1``, ``(x, y, z) / distance`` the line of sight in the body frame
   (``libraries/AC_PrecLand/AC_PrecLand_MAVLink.cpp``; "Precision Landing",
   ardupilot.org/dev/docs/mavlink-precision-landing.html: send at >= 1 Hz,
   ``PLND_TYPE = 1``).

PX4 (flown on PX4's own SITL with SIH, ``docs/mavlink.md``, "PX4"; PX4's
``mavlink_receiver.cpp``): OFFBOARD mode with the same ``SET_POSITION_TARGET_LOCAL_NED``
(``MAV_FRAME_BODY_NED`` velocities rotated by the heading only, as ArduCopter);
set-points must stream at > 2 Hz for more than a second before the mode is engaged and
all the time in it (``COM_OF_LOSS_T``, 1 s, then a failsafe), so while perch holds an
OFFBOARD vehicle the receive thread resends the hold whenever the flight code has been
silent for ``px4_keepalive_s`` (on this computer's clock and on the vehicle's). A mode
change is confirmed by the HEARTBEAT's ``custom_mode`` (PX4 ACKs OFFBOARD ``ACCEPTED``
and stays put without a set-point stream). PX4's velocity control does not hold a
position, so :meth:`MavlinkAutopilot.hold` (and every exactly-zero set-point) is an
OFFBOARD position set-point where the hold began. Take-off is a climb in OFFBOARD on a
rising position set-point, ended by :func:`perch.mission.takeoff.takeoff_reached` (the
controller's own test) and held at the height. Velocity set-points carry a horizontal
acceleration feed-forward (a P and an I on the velocity error: SIH's drag kept PX4
short of the command). LAND is ``AUTO.LAND`` (``AUTO.PRECLAND`` after
:meth:`MavlinkAutopilot.use_precision_landing`); ``LANDING_TARGET`` goes in
``MAV_FRAME_LOCAL_NED`` as the target's absolute position
(``MavlinkReceiver::handle_message_landing_target`` accepts only that frame).

The pilot always wins: when the mode leaves GUIDED (OFFBOARD) while perch holds the
vehicle and perch did not ask for it, perch stops commanding
(:meth:`MavlinkAutopilot.send_velocity` does nothing, ``VehicleStatus.guided`` is
False) and says so with an :class:`AutopilotEvent` of kind ``PILOT_OVERRIDE``; it takes
the vehicle back only when the flight code asks again (:meth:`~MavlinkAutopilot.take_control`).
"""

from __future__ import annotations

import logging
import math
import os
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import Enum
from typing import Any

from perch.autopilot.base import AutopilotError
from perch.autopilot.frames import (
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_BODY_NED,
    MAV_FRAME_LOCAL_NED,
    TYPE_MASK_POSITION_VELOCITY_YAW,
    TYPE_MASK_POSITION_YAW,
    TYPE_MASK_VELOCITY_ACCEL_YAW_RATE,
    TYPE_MASK_VELOCITY_YAW_RATE,
    attitude_from_mavlink,
    body_frd_from_stabilized,
    body_ned_velocity_from_setpoint,
    enu_from_ned,
    landing_target_body_frd,
    landing_target_local_ned,
    stabilized_velocity_from_ned,
    yaw_enu_from_ned,
    yaw_rate_flu_from_ned,
)
from perch.autopilot.link import (
    BadConnectionString,
    ConnectionFailed,
    ConnectionSpec,
    PortInUse,
    open_link,
    parse_connection,
)
from perch.autopilot.timesync import ClockSyncInfo, TimesyncEstimator, TimesyncReply
from perch.checks import positive, whole_number
from perch.geometry import AttitudeHistory, wrap_angle
from perch.messages import Attitude, PoseEstimate, VehicleStatus, VelocitySetpoint
from perch.mission.config import MissionConfig
from perch.mission.takeoff import TAKEOFF_TOLERANCE_M, takeoff_reached

# MAVLink 2 on every link perch opens (pymavlink picks the wire version from this
# variable when its dialect is loaded; it would switch to 2 itself on the first v2 frame).
os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

if getattr(mavutil.mavlink, "WIRE_PROTOCOL_VERSION", "2.0") != "2.0":
    os.environ["MAVLINK20"] = "1"
    mavutil.set_dialect(mavutil.current_dialect)

__all__ = [
    "ARDUCOPTER_MODES",
    "COUNTERS",
    "AutopilotEvent",
    "AutopilotKind",
    "BadConnectionString",
    "ClockSyncInfo",
    "CommandRefused",
    "ConnectionFailed",
    "ConnectionSpec",
    "EventKind",
    "LinkLost",
    "LocalPose",
    "MavlinkAutopilot",
    "MavlinkConfig",
    "PortInUse",
    "UnsupportedVehicle",
    "landing_target_message",
    "parse_connection",
    "position_target_message",
    "px4_custom_mode",
    "px4_mission_config",
    "px4_mode_name",
    "set_mode_params",
    "velocity_target_message",
]

_log = logging.getLogger(__name__)
mavlink: Any = mavutil.mavlink

#: ArduCopter flight mode numbers (``custom_mode`` of its HEARTBEAT) and names.
ARDUCOPTER_MODES: dict[int, str] = dict(mavutil.mode_mapping_acm)
_ARDU_NUMBER = {name: number for number, name in ARDUCOPTER_MODES.items()}
#: MAV_TYPEs perch flies: multirotors and helicopters (ArduCopter, PX4 multicopter).
_MULTIROTOR_TYPES = frozenset({
    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_TYPE_COAXIAL, mavlink.MAV_TYPE_HELICOPTER,
    mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_TYPE_OCTOROTOR, mavlink.MAV_TYPE_TRICOPTER,
    mavlink.MAV_TYPE_DODECAROTOR, getattr(mavlink, "MAV_TYPE_DECAROTOR", 35),
})
_CLOCK_DRIFT = 1e-4  # s/s the boot-to-local offset may rise (crystal drift, 100 ppm)
_REBOOT_JUMP_S = 1.0  # s a boot time must go back by to be a reboot candidate
_REBOOT_CONFIRM = 3  # reboot candidates in a row (a running new clock) that confirm it
_TIMESYNC_PERIOD_S = 1.0  # s between TIMESYNC requests (clock="companion" only)
_PX4_KEEPALIVE_MAX_S = 0.5  # s: PX4 wants OFFBOARD set-points at > 2 Hz
_PX4_ACCEL_GAIN_MAX = 10.0  # 1/s: a sanity bound on the feed-forward gain
_PX4_ACCEL_INT_GAIN_MAX = 10.0  # 1/s^2: a sanity bound on its integral gain
#: PX4's vertical acceleration feed-forward per m/s of vertical velocity error (1/s,
#: :attr:`MavlinkConfig.px4_z_accel_gain_per_s`).
PX4_Z_ACCEL_GAIN_PER_S = 2.0
#: |integral part| of PX4's acceleration feed-forward (m/s^2): anti-windup bound, about
#: the drag of 2 m/s on SIH (``SIH_KDV`` 1 N s/m on 1 kg)
PX4_ACCEL_INT_MAX_M_S2 = 2.0
_PX4_ACCEL_INT_STEP_MAX_S = 0.2  # s: longest time step integrated at once
_PX4_SETPOINT_PERIOD_S = 0.05  # s between set-points of PX4's take-off climb
#: Longest time (s) a PX4 LANDING_TARGET's vehicle position is taken back to the capture.
_LANDING_TARGET_BACK_MAX_S = 0.5


#: Every counter of :meth:`MavlinkAutopilot.counters`: received messages dropped, by why.
COUNTERS: tuple[str, ...] = (
    "dropped_nonfinite",          # a NaN or infinite field (MAVLink's "unknown")
    "dropped_out_of_range",       # finite but impossible (an angle > 2 pi, 5 km/s, ...)
    "dropped_foreign_system",     # from another MAVLink system
    "dropped_foreign_component",  # from another component of the autopilot's system
    "dropped_not_for_us",         # a COMMAND_ACK addressed to another system/component,
                                  # or a TIMESYNC reply to another's request
    "dropped_before_heartbeat",   # before the autopilot's first HEARTBEAT
    "dropped_out_of_order",       # time_boot_ms not newer than the last one taken
    "dropped_stale",              # time_boot_ms far in the past, not a confirmed reboot
    "malformed",                  # unreadable (BAD_DATA, a field of the wrong type)
    "reboots",                    # confirmed autopilot reboots (history cleared)
)
#: Messages perch reads (besides HEARTBEAT); others are not perch's business.
_CONSUMED = frozenset({"ATTITUDE", "LOCAL_POSITION_NED", "SYS_STATUS", "EXTENDED_SYS_STATE",
                       "COMMAND_ACK", "STATUSTEXT", "TIMESYNC", "PARAM_VALUE"})
_ANGLE_MAX_RAD = 2.0 * math.pi + 1e-3  # MAVLink angles are -pi..pi (some send 0..2 pi)
_RATE_MAX_RAD_S = 100.0
_POSITION_MAX_M = 1e6
_SPEED_MAX_M_S = 1000.0
#: The float fields perch checks, by message, with the largest magnitude accepted.
_FLOAT_LIMITS: dict[str, tuple[tuple[str, float], ...]] = {
    "ATTITUDE": (("roll", _ANGLE_MAX_RAD), ("pitch", _ANGLE_MAX_RAD),
                 ("yaw", _ANGLE_MAX_RAD), ("rollspeed", _RATE_MAX_RAD_S),
                 ("pitchspeed", _RATE_MAX_RAD_S), ("yawspeed", _RATE_MAX_RAD_S)),
    "LOCAL_POSITION_NED": (("x", _POSITION_MAX_M), ("y", _POSITION_MAX_M),
                           ("z", _POSITION_MAX_M), ("vx", _SPEED_MAX_M_S),
                           ("vy", _SPEED_MAX_M_S), ("vz", _SPEED_MAX_M_S)),
}


def _bad_field(kind: str, msg: Any) -> tuple[str, str, Any] | None:
    """``(counter, field, value)`` for the first float field of ``msg`` that is not
    finite or out of its range, else None."""
    for name, limit in _FLOAT_LIMITS.get(kind, ()):
        value = float(getattr(msg, name))
        if not math.isfinite(value):
            return ("dropped_nonfinite", name, value)
        if abs(value) > limit:
            return ("dropped_out_of_range", name, value)
    return None


class AutopilotKind(Enum):
    """The flight stacks perch supports."""

    ARDUPILOT = "ardupilot"
    PX4 = "px4"


class EventKind(Enum):
    """What an :class:`AutopilotEvent` reports."""

    CONNECTED = "connected"
    LINK_LOST = "link_lost"
    LINK_RESTORED = "link_restored"
    MODE_CHANGED = "mode_changed"
    PILOT_OVERRIDE = "pilot_override"
    CONTROL_TAKEN = "control_taken"
    COMMAND_REFUSED = "command_refused"
    STATUSTEXT = "statustext"
    PROGRESS = "progress"


@dataclass(frozen=True)
class AutopilotEvent:
    """Something the ground station and the log should show, at ``t_s`` (adapter clock)."""

    t_s: float
    kind: EventKind
    message: str


class CommandRefused(AutopilotError):
    """The autopilot answered a command with something other than ``MAV_RESULT_ACCEPTED``.

    command, command_name : the ``MAV_CMD`` (or message id for ``SET_MODE``) and its name.
    result, result_name : the ``MAV_RESULT`` and its name (``MAV_RESULT_DENIED``, ...).
    detail : the autopilot's last STATUSTEXT before the answer (often the reason), or "".
    """

    def __init__(self, command: int, command_name: str, result: int, result_name: str,
                 detail: str = "") -> None:
        self.command = command
        self.command_name = command_name
        self.result = result
        self.result_name = result_name
        self.detail = detail
        why = f" ({detail})" if detail else ""
        super().__init__(f"{command_name} refused by the autopilot: {result_name}{why}")


@dataclass(frozen=True)
class LocalPose:
    """The vehicle's own estimate of where it is (``LOCAL_POSITION_NED`` + ``ATTITUDE``
    heading), in ENU relative to its EKF origin (normally home, where it armed).

    t_s : the position sample's time (``time_boot_ms``) on the adapter clock (s).
    x_e_m, y_n_m, z_u_m : east, north, up of the EKF origin (m).
    vx_e_m_s, vy_n_m_s, vz_u_m_s : velocity east, north, up (m/s).
    yaw_enu_rad : heading, counter-clockwise from east (rad), from the newest ATTITUDE.
    yaw_rate_rad_s : about up, + counter-clockwise (rad/s), from the newest ATTITUDE.
    """

    t_s: float
    x_e_m: float
    y_n_m: float
    z_u_m: float
    vx_e_m_s: float
    vy_n_m_s: float
    vz_u_m_s: float
    yaw_enu_rad: float
    yaw_rate_rad_s: float


class LinkLost(AutopilotError):
    """No HEARTBEAT from the vehicle for longer than ``link_timeout_s``."""


class UnsupportedVehicle(AutopilotError):
    """The vehicle on the link is not one perch can fly (names what it is)."""


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's HEARTBEAT ``custom_mode``: main mode in bits 16-23, sub mode in bits 24-31."""
    return ((main_mode & 0xFF) << 16) | ((sub_mode & 0xFF) << 24)


#: PX4 modes perch names, as pymavlink's ``px4_map`` (name: main mode, sub mode), plus
#: ``PRECLAND`` (AUTO.PRECLAND, main 4 / sub 9, PX4's ``px4_custom_mode.h``), which
#: pymavlink does not know: the precision landing on LANDING_TARGET.
PX4_MODES: dict[str, tuple[int, int]] = {
    **{name: (int(main), int(sub)) for name, (_, main, sub) in mavutil.px4_map.items()},
    "PRECLAND": (4, 9),
}
_PX4_MODE_BY_CUSTOM = {px4_custom_mode(main, sub): name
                       for name, (main, sub) in PX4_MODES.items()}


def px4_mode_name(custom_mode: int) -> str:
    """The PX4 mode name of a ``custom_mode`` (``"OFFBOARD"``, ``"LAND"``,
    ``"PRECLAND"``, ...); pymavlink's reading for one not in :data:`PX4_MODES`."""
    named = _PX4_MODE_BY_CUSTOM.get(int(custom_mode) & 0xFFFF0000)
    return named if named is not None else str(mavutil.interpret_px4_mode(0, custom_mode))


#: perch's final phase on PX4 before it hands over to AUTO.LAND anyway (s): centring
#: from ``marker_min_height_m`` (PX4's land detector needs a commanded descent >= 1.1
#: ``LNDMC_Z_VEL_MAX`` and a thrust under 60 % of hover, then ground contact,
#: maybe-landed and landed for ``LNDMC_TRIG_TIME``/3 each: AUTO.LAND gives it both).
PX4_FINAL_TIMEOUT_S = 6.0
#: Horizontal error (m), now and ``final_lookahead_s`` ahead, under which perch hands the
#: final phase to PX4's AUTO.LAND (``MissionConfig.final_handoff_xy_m``): PX4 then lands
#: where it is, and reports it. 5 cm was tried (docs/mavlink.md, runs 90-105): AUTO.LAND
#: then took ~1.2 s from 0.4 m on PX4's wandering position estimate (9-17 cm off in 4 of
#: the 7 runs handed over); at 2.5 cm perch's committed 0.5 m/s descent mostly lands first.
PX4_FINAL_HANDOFF_XY_M = 0.025
#: Height (m, vision's) under which perch's final phase on PX4 descends at full speed
#: whatever the horizontal error (``MissionConfig.final_commit_height_m``, default 0.25):
#: on SIH the pattern left the view at 0.24-0.31 m of estimated height, with the gear
#: 0.12 m lower than vision said, so the blind height stayed above 0.25 m on the ground;
#: with PX4's drifting velocity estimate the predicted offset grew and the final phase
#: held its height (0 m/s) on the ground, where PX4's land detector, which needs a
#: commanded descent, never fired (run 43: 6 s to final_timeout_s, landed 10 s after
#: contact).
PX4_FINAL_COMMIT_HEIGHT_M = 0.32

#: The landing's horizontal gains as flown on PX4 SIH (``land_kp_xy_per_s``,
#: ``land_ki_xy_per_s2``, ``land_kd_xy``): no damping. PX4's velocity estimate was
#: 0.10-0.16 m/s RMS off SIH's truth (docs/mavlink.md), and damping on it would push
#: the UAV by ``land_kd_xy`` times that; the stiffer, damped defaults were never flown there.
PX4_LAND_GAINS = (1.0, 0.5, 0.0)


def px4_mission_config(config: MissionConfig) -> MissionConfig:
    """``config`` for a PX4 vehicle, so that PX4's land detector reports the touchdown
    (on SIH it never did within perch's final phase: its ground contact needs a
    commanded descent and a thrust below 60 % of hover, and perch's height hold and
    horizontal corrections on the ground kept both from happening; a minimum descent
    was tried: SIH then touched down before centred, 4.6 cm off):

    - ``final_handoff_xy_m`` :data:`PX4_FINAL_HANDOFF_XY_M`: once centred in the final
      phase (or at ``final_timeout_s``), AUTO.LAND lands the rest (``autopilot_land``);
    - ``final_timeout_s`` at least :data:`PX4_FINAL_TIMEOUT_S`;
    - ``final_commit_height_m`` at least :data:`PX4_FINAL_COMMIT_HEIGHT_M` (at most
      ``marker_min_height_m``): no height hold blind just above, or on, the platform;
      ``final_commit_latch``: once below it, committed for good (PX4's estimated height
      rose 0.13 m with the UAV on the platform, and the final phase held 0 m/s there);
    - the final phase as it was flown and measured on SIH: from ``marker_min_height_m``
      (``final_gate_height_m``), holding while off-centre (``final_backups_max`` 0: no
      climb back to the gate, whose hand-off to AUTO.LAND was never tried there);
    - the landing gains :data:`PX4_LAND_GAINS` while ``config``'s are
      :class:`MissionConfig`'s defaults (gains set in ``config`` are kept).

    Values already set in ``config`` (non-zero, or larger) are kept. Used by
    ``perch sim --vehicle external`` and ``perch fly`` when the vehicle is PX4."""
    default = MissionConfig()
    gains = (config.land_kp_xy_per_s, config.land_ki_xy_per_s2, config.land_kd_xy)
    if gains == (default.land_kp_xy_per_s, default.land_ki_xy_per_s2, default.land_kd_xy):
        gains = PX4_LAND_GAINS
    return replace(config, land_kp_xy_per_s=gains[0], land_ki_xy_per_s2=gains[1],
                   land_kd_xy=gains[2],
                   final_timeout_s=max(config.final_timeout_s, PX4_FINAL_TIMEOUT_S),
                   final_commit_height_m=min(max(config.final_commit_height_m,
                                                 PX4_FINAL_COMMIT_HEIGHT_M),
                                             config.marker_min_height_m),
                   final_handoff_xy_m=(config.final_handoff_xy_m or
                                       min(PX4_FINAL_HANDOFF_XY_M, config.final_xy_max_m)),
                   final_commit_latch=True,
                   final_gate_height_m=config.marker_min_height_m, final_backups_max=0)


def _result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"


def _command_name(command: int) -> str:
    if command == mavlink.MAVLINK_MSG_ID_SET_MODE:
        return "SET_MODE"
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


def _enum_name(enum: str, value: int) -> str:
    entry = mavlink.enums[enum].get(value)
    return entry.name if entry is not None else f"{enum} {value}"


@dataclass(frozen=True)
class MavlinkConfig:
    """How :class:`MavlinkAutopilot` uses the link. Times in seconds, rates in Hz.

    autopilot : ``"auto"`` (from the HEARTBEAT), ``"ardupilot"`` or ``"px4"`` (refused
        if the vehicle reports the other).
    source_system, source_component : perch's own MAVLink ids (default 255 and
        ``MAV_COMP_ID_ONBOARD_COMPUTER`` 191).
    connect_timeout_s : how long to wait for the vehicle's first HEARTBEAT.
    link_timeout_s : no vehicle HEARTBEAT for this long = link lost.
    command_timeout_s, command_retries : per try, waiting for COMMAND_ACK; tries.
    attitude_rate_hz, position_rate_hz, state_rate_hz : requested rates of ATTITUDE,
        LOCAL_POSITION_NED and EXTENDED_SYS_STATE.
    heartbeat_rate_hz : rate of perch's own HEARTBEAT.
    history_s : attitude history kept for :meth:`MavlinkAutopilot.attitude_at`.
    clock : ``"companion"`` (``time.monotonic()``) or ``"vehicle"`` (``time_boot_ms``).
    arm_timeout_s : keep retrying to arm (SITL and a real vehicle refuse until GPS and
        EKF are ready) this long, reporting each refusal as progress.
    takeoff_timeout_s : the climb must reach the height within this.
    takeoff_tolerance_m : the take-off is complete (and :meth:`MavlinkAutopilot.arm_and_takeoff`
        returns) in the air within this below the height: the controller's own notion
        (:func:`perch.mission.takeoff.takeoff_reached`, default
        :data:`~perch.mission.takeoff.TAKEOFF_TOLERANCE_M`).
    px4_keepalive_s : PX4 only: after this much silence from the flight code the receive
        thread resends the hold (a position set-point, see :meth:`MavlinkAutopilot.hold`).
        Below 0.5 s: PX4 needs set-points at more than 2 Hz, and after ``COM_OF_LOSS_T``
        (default 1 s) without one it leaves OFFBOARD (position mode; with no RC it lands).
    px4_takeoff_speed_m_s : PX4 only: climb rate of the OFFBOARD take-off.
    px4_xy_accel_gain_per_s : PX4 only: every velocity set-point carries a horizontal
        acceleration feed-forward, this x (commanded - measured velocity) (1/s; 0: off).
        PX4's velocity loop (``MPC_XY_VEL_P_ACC`` 1.8 1/s) followed perch's commands on
        SIH 0.55 s late at 0.74-0.81 of the speed, and perch's vision loop oscillated;
        the default 1.8 doubles that gain from outside (SIH aligned and landed with
        ``MPC_XY_VEL_P_ACC`` 3.6), so no PX4 parameter needs changing.
    px4_xy_accel_int_gain_per_s2 : PX4 only: the feed-forward also carries this x the
        time integral of (commanded - measured velocity) in ``s`` (1/s^2; 0: off; its
        magnitude at most :data:`PX4_ACCEL_INT_MAX_M_S2`, zeroed at every hold). PX4's own
        velocity integrator (``MPC_XY_VEL_I_ACC`` 0.4 1/s^2) takes ~10 s to learn a drag,
        so on SIH (drag 1 m/s^2 per m/s, ``SIH_KDV``) the vehicle kept flying 16-26 % slower
        than commanded and fell 0.2-0.6 m behind a robot that had started or turned.
    px4_z_accel_gain_per_s : PX4 only: the feed-forward also carries this x (commanded -
        measured vertical velocity) (1/s; 0: off; no integral: PX4's height loop has no
        drag to learn). On SIH PX4's vertical velocity followed perch's 0.4-0.75 s late,
        so a descent to 0.5 m (real-land) went on to 0.24-0.30 m, where the pattern
        leaves the view.
    px4_mode_timeout_s : PX4 only: how long (s) :meth:`MavlinkAutopilot.set_mode` waits for
        the HEARTBEAT to show the mode after PX4 accepted it (PX4 acknowledges OFFBOARD
        ``ACCEPTED`` even when it stays where it is).
    stale_after_s : a status field whose message is older than this (s, this computer's
        clock) is reported as missing (None); see ``docs/mavlink.md``, Freshness. None
        (default): 1.5 s with ``clock="companion"``; with ``clock="vehicle"`` (SITL or a
        simulation, whose clock may pause while this computer is busy) the larger of
        5 s and ``link_timeout_s``. Read the value in force from :attr:`stale_limit_s`.
    """

    autopilot: str = "auto"
    source_system: int = 255
    source_component: int = 191
    connect_timeout_s: float = 30.0
    link_timeout_s: float = 3.0
    command_timeout_s: float = 1.0
    command_retries: int = 3
    attitude_rate_hz: float = 50.0
    position_rate_hz: float = 10.0
    state_rate_hz: float = 2.0
    heartbeat_rate_hz: float = 1.0
    history_s: float = 2.0
    clock: str = "companion"
    arm_timeout_s: float = 60.0
    takeoff_timeout_s: float = 60.0
    px4_keepalive_s: float = 0.25
    px4_takeoff_speed_m_s: float = 1.0
    px4_mode_timeout_s: float = 3.0
    px4_xy_accel_gain_per_s: float = 1.8
    px4_xy_accel_int_gain_per_s2: float = 2.0
    px4_z_accel_gain_per_s: float = PX4_Z_ACCEL_GAIN_PER_S
    takeoff_tolerance_m: float = TAKEOFF_TOLERANCE_M
    stale_after_s: float | None = None

    @property
    def stale_limit_s(self) -> float:
        """The staleness limit in force (s): ``stale_after_s``, or its default."""
        return _stale_limit_s(self)

    def __post_init__(self) -> None:
        if self.autopilot not in ("auto", "ardupilot", "px4"):
            raise ValueError(f"MavlinkConfig.autopilot must be 'auto', 'ardupilot' or 'px4', "
                             f"got {self.autopilot!r}")
        if self.clock not in ("companion", "vehicle"):
            raise ValueError(f"MavlinkConfig.clock must be 'companion' or 'vehicle', "
                             f"got {self.clock!r}")
        for name in ("source_system", "source_component"):
            whole_number(f"MavlinkConfig.{name}", getattr(self, name), minimum=1, maximum=255)
        whole_number("MavlinkConfig.command_retries", self.command_retries, minimum=1)
        for name in ("connect_timeout_s", "link_timeout_s", "command_timeout_s",
                     "attitude_rate_hz", "position_rate_hz", "state_rate_hz",
                     "heartbeat_rate_hz", "history_s", "arm_timeout_s", "takeoff_timeout_s",
                     "px4_keepalive_s", "px4_takeoff_speed_m_s", "px4_mode_timeout_s",
                     "takeoff_tolerance_m", "stale_after_s"):
            value = getattr(self, name)
            if name == "stale_after_s" and value is None:
                continue
            positive(f"MavlinkConfig.{name}", value)
        gain = self.px4_xy_accel_gain_per_s
        if not (isinstance(gain, (int, float)) and 0.0 <= gain <= _PX4_ACCEL_GAIN_MAX):
            raise ValueError(f"MavlinkConfig.px4_xy_accel_gain_per_s must be a number in "
                             f"[0, {_PX4_ACCEL_GAIN_MAX:g}] 1/s (0: off), got {gain!r}")
        gz = self.px4_z_accel_gain_per_s
        if not (isinstance(gz, (int, float)) and 0.0 <= gz <= _PX4_ACCEL_GAIN_MAX):
            raise ValueError(f"MavlinkConfig.px4_z_accel_gain_per_s must be a number in "
                             f"[0, {_PX4_ACCEL_GAIN_MAX:g}] 1/s (0: off), got {gz!r}")
        ki = self.px4_xy_accel_int_gain_per_s2
        if not (isinstance(ki, (int, float)) and 0.0 <= ki <= _PX4_ACCEL_INT_GAIN_MAX):
            raise ValueError(f"MavlinkConfig.px4_xy_accel_int_gain_per_s2 must be a number "
                             f"in [0, {_PX4_ACCEL_INT_GAIN_MAX:g}] 1/s^2 (0: off), got {ki!r}")
        if self.px4_keepalive_s >= _PX4_KEEPALIVE_MAX_S:
            raise ValueError(f"MavlinkConfig.px4_keepalive_s must be below "
                             f"{_PX4_KEEPALIVE_MAX_S:g} s (PX4 needs OFFBOARD set-points at "
                             f"more than 2 Hz and fails over after COM_OF_LOSS_T, 1 s), got "
                             f"{self.px4_keepalive_s!r}")


def _stale_limit_s(config: MavlinkConfig) -> float:
    if config.stale_after_s is not None:
        return float(config.stale_after_s)
    return 1.5 if config.clock == "companion" else max(5.0, config.link_timeout_s)


def set_mode_params(kind: AutopilotKind, name: str) -> tuple[float, float, float]:
    """``MAV_CMD_DO_SET_MODE`` params 1-3 selecting the mode ``name``.

    param1 = ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED``; ArduCopter: param2 = its mode number
    (``GUIDED`` 4, ``LOITER`` 5, ``LAND`` 9, ...); PX4: param2 = main mode, param3 = sub
    mode (``OFFBOARD`` = 6/0, ``LAND`` = AUTO 4 / 6, ``PRECLAND`` = AUTO 4 / 9:
    :data:`PX4_MODES`). Unknown names: :class:`ValueError`.
    """
    name = name.upper()
    flag = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    if kind is AutopilotKind.PX4:
        if name not in PX4_MODES:
            raise ValueError(f"unknown PX4 mode {name!r}; known: {sorted(PX4_MODES)}")
        main, sub = PX4_MODES[name]
        return (flag, float(main), float(sub))
    if name not in _ARDU_NUMBER:
        raise ValueError(f"unknown ArduCopter mode {name!r}; known: {sorted(_ARDU_NUMBER)}")
    return (flag, float(_ARDU_NUMBER[name]), 0.0)


def velocity_target_message(mav: Any, setpoint: VelocitySetpoint, time_boot_ms: int,
                            target_system: int, target_component: int,
                            accel_frd_m_s2: tuple[float, float, float] | None = None) -> Any:
    """The ``SET_POSITION_TARGET_LOCAL_NED`` perch sends for ``setpoint`` (``s``, FLU).

    ``coordinate_frame = MAV_FRAME_BODY_NED`` (8), ``type_mask = 0x05C7`` (velocity and
    yaw rate used), ``vx, vy, vz`` = forward, right, down (m/s), ``yaw_rate`` clockwise
    (rad/s), position, acceleration and yaw zero. ``mav`` is a pymavlink ``MAVLink``.
    With ``accel_frd_m_s2`` (PX4's feed-forward, body FRD, m/s^2): ``afx, afy, afz`` are
    it and ``type_mask = 0x0407`` (acceleration used as well).
    """
    v = body_ned_velocity_from_setpoint(setpoint)
    mask = TYPE_MASK_VELOCITY_YAW_RATE if accel_frd_m_s2 is None \
        else TYPE_MASK_VELOCITY_ACCEL_YAW_RATE
    acc = (0.0, 0.0, 0.0) if accel_frd_m_s2 is None else accel_frd_m_s2
    return mav.set_position_target_local_ned_encode(
        time_boot_ms, target_system, target_component, MAV_FRAME_BODY_NED,
        mask, 0.0, 0.0, 0.0, v.forward_m_s, v.right_m_s, v.down_m_s,
        *(float(c) for c in acc), 0.0, v.yaw_rate_rad_s)


def position_target_message(mav: Any, north_m: float, east_m: float, down_m: float,
                            yaw_ned_rad: float, time_boot_ms: int, target_system: int,
                            target_component: int,
                            velocity_ned_m_s: tuple[float, float, float] | None = None) -> Any:
    """PX4's ``SET_POSITION_TARGET_LOCAL_NED`` for a point: ``MAV_FRAME_LOCAL_NED`` (1),
    position ``(north, east, down)`` m of the EKF origin and heading ``yaw_ned_rad``
    (clockwise from north): a hold, ``type_mask = 0x09F8`` (position and yaw used). With
    ``velocity_ned_m_s`` (a feed-forward, m/s: the take-off's rising point) as well:
    ``type_mask = 0x09C0``. Acceleration and yaw rate are ignored."""
    mask = TYPE_MASK_POSITION_YAW if velocity_ned_m_s is None else TYPE_MASK_POSITION_VELOCITY_YAW
    vel = (0.0, 0.0, 0.0) if velocity_ned_m_s is None else velocity_ned_m_s
    return mav.set_position_target_local_ned_encode(
        time_boot_ms, target_system, target_component, MAV_FRAME_LOCAL_NED, mask,
        float(north_m), float(east_m), float(down_m), *(float(c) for c in vel), 0.0, 0.0,
        0.0, float(yaw_ned_rad), 0.0)


def landing_target_message(mav: Any, kind: AutopilotKind, estimate: PoseEstimate,
                           time_usec: int, attitude: Attitude | None, yaw_ned_rad: float | None,
                           vehicle_ned_m: tuple[float, float, float] | None) -> Any:
    """The ``LANDING_TARGET`` for ``estimate`` (see :meth:`MavlinkAutopilot.send_landing_target`).

    ArduPilot needs ``attitude`` (roll/pitch at the capture time); PX4 needs the heading
    ``yaw_ned_rad`` and the vehicle's local position ``vehicle_ned_m``; a missing one
    raises :class:`AutopilotError`.
    """
    p = estimate.pattern_in_stabilized
    if kind is AutopilotKind.PX4:
        if vehicle_ned_m is None or yaw_ned_rad is None:
            raise AutopilotError("LANDING_TARGET for PX4 needs LOCAL_POSITION_NED and "
                                 "ATTITUDE, none received yet")
        x, y, z = landing_target_local_ned(p, yaw_ned_rad, vehicle_ned_m)
        distance = math.sqrt(p.x_m ** 2 + p.y_m ** 2 + p.z_m ** 2)
        frame, angle_x, angle_y = MAV_FRAME_LOCAL_NED, 0.0, 0.0
    else:
        if attitude is None:
            raise AutopilotError("LANDING_TARGET needs the attitude; no ATTITUDE received yet")
        x, y, z, distance = landing_target_body_frd(p, attitude)
        frame = MAV_FRAME_BODY_FRD
        angle_x, angle_y = math.atan2(y, z), math.atan2(-x, z)
    return mav.landing_target_encode(
        time_usec, 0, frame, angle_x, angle_y, distance, 0.0, 0.0, x, y, z,
        [1.0, 0.0, 0.0, 0.0], mavlink.LANDING_TARGET_TYPE_VISION_FIDUCIAL, 1)


class ClockVerdict(Enum):
    """What :meth:`_ClockSync.update` made of one boot-clock sample."""

    NEW = "new"            # newer than the last accepted sample: use it
    OLD = "old"            # duplicate or slightly out of order: drop it
    STALE = "stale"        # far in the past but not (yet) a confirmed reboot: drop it
    REBOOTED = "rebooted"  # a confirmed reboot: clear the history, then use it


class _ClockSync:
    """Offset from the autopilot's boot clock to ours: ``local = boot + offset``.

    The offset is the smallest ``local - boot`` seen (the sample with the least
    transport delay), allowed to rise by ``_CLOCK_DRIFT`` per second (crystal drift).

    Reboots: a sample more than ``_REBOOT_JUMP_S`` behind the newest accepted one is
    only a *candidate*; it is dropped (``STALE``) unless ``_REBOOT_CONFIRM`` candidates
    in a row arrive, each newer than the one before (a new boot clock running), and
    then the autopilot rebooted (``REBOOTED``: offset and history restart from the
    newest). One old or replayed message never clears the history.
    """

    def __init__(self) -> None:
        self.offset_s: float | None = None
        self._last_boot_s = -math.inf
        self._last_local_s = 0.0
        self._candidates: list[tuple[float, float]] = []  # (boot_s, local_s)

    def update(self, boot_s: float, local_s: float) -> ClockVerdict:
        """Take one sample (boot time and arrival time, s) and say what it is."""
        if boot_s < self._last_boot_s - _REBOOT_JUMP_S:
            if self._candidates and boot_s <= self._candidates[-1][0]:
                self._candidates.clear()  # not a running clock: start over
            self._candidates.append((boot_s, local_s))
            if len(self._candidates) < _REBOOT_CONFIRM:
                return ClockVerdict.STALE
            self._candidates.clear()
            self.offset_s = None
            self._take(boot_s, local_s)
            return ClockVerdict.REBOOTED
        self._candidates.clear()
        if boot_s <= self._last_boot_s:
            return ClockVerdict.OLD
        self._take(boot_s, local_s)
        return ClockVerdict.NEW

    def _take(self, boot_s: float, local_s: float) -> None:
        sample = local_s - boot_s
        if self.offset_s is None:
            self.offset_s = sample
        else:
            drifted = self.offset_s + _CLOCK_DRIFT * max(local_s - self._last_local_s, 0.0)
            self.offset_s = min(drifted, sample)
        self._last_boot_s = boot_s
        self._last_local_s = local_s


class MavlinkAutopilot:
    """An ArduPilot Copter (GUIDED) or PX4 (OFFBOARD) vehicle over MAVLink.

    url : connection string (:func:`parse_connection`).
    config : :class:`MavlinkConfig`.
    on_event : called with every :class:`AutopilotEvent`, from the receive thread
        (keep it short); events are also logged and kept for :meth:`events`.

    Opening connects: it waits for the vehicle's HEARTBEAT (:class:`AutopilotError`
    after ``connect_timeout_s``), refuses a vehicle perch cannot fly
    (:class:`UnsupportedVehicle`) and requests the streams. Use as a context manager
    or call :meth:`close`.

    link : an opened connection with pymavlink's ``select``, ``recv_msg``, ``mav`` and
        ``close`` to use instead of opening ``url`` (then only named in messages):
        :class:`perch.flight.fleet_link.SharedLink` hands one per system id of a link
        that carries several vehicles (``perch fly --fleet``). Closed by :meth:`close`.
    """

    def __init__(self, url: str, config: MavlinkConfig | None = None,
                 on_event: Callable[[AutopilotEvent], None] | None = None, *,
                 link: Any = None) -> None:
        self._init_state(config, url, on_event, time.monotonic)
        if link is None:
            spec = parse_connection(url)
            self._conn = open_link(url, spec, self.config.source_system,
                                   self.config.source_component, self.config.connect_timeout_s)
        else:  # an opened connection of pymavlink's kind (one system of a shared link)
            self._conn = link
        if hasattr(self._conn, "handle_eof"):  # TCP: report the peer's close, do not spin
            self._conn.handle_eof = self._on_eof
            self._conn.handle_disconnect = self._on_eof
        self._thread = threading.Thread(target=self._run, name="perch-mavlink-rx",
                                        daemon=True)
        self._thread.start()
        try:
            self._connect()
        except BaseException:
            self.close()
            raise

    @classmethod
    def _detached(cls, config: MavlinkConfig | None = None,
                  monotonic: Callable[[], float] = time.monotonic) -> MavlinkAutopilot:
        """An adapter with no link and no receive thread, for driving :meth:`_handle`
        directly with pymavlink messages (tests); ``monotonic`` is its local clock."""
        self = cls.__new__(cls)
        self._init_state(config, "detached", None, monotonic)
        self._conn = None
        self._thread = threading.Thread(target=lambda: None)
        return self

    def _init_state(self, config: MavlinkConfig | None, url: str,
                    on_event: Callable[[AutopilotEvent], None] | None,
                    monotonic: Callable[[], float]) -> None:
        self.config = config if config is not None else MavlinkConfig()
        self.url = url
        self._monotonic = monotonic
        self._on_event = on_event
        self._lock = threading.RLock()
        self._send_lock = threading.Lock()
        self._events: deque[AutopilotEvent] = deque(maxlen=1000)
        self._stop = threading.Event()
        self._heartbeat_seen = threading.Event()
        self._t_start = time.monotonic()
        self._counters: dict[str, int] = dict.fromkeys(COUNTERS, 0)
        # Vehicle identity and state (guarded by _lock).
        self.kind: AutopilotKind | None = None
        self.vehicle_type: int | None = None
        self._target_system = 0
        self._target_component = 0
        self._last_hb_local = -math.inf
        self._link_lost = False
        self._eof = False
        self._armed = False
        self._custom_mode: int | None = None
        self._mode_name = "UNKNOWN"
        self._landed_state: int | None = None
        self._clock = _ClockSync()
        self._timesync = TimesyncEstimator()
        # ATTITUDE samples, t_s = autopilot boot time (s)
        self._attitudes = AttitudeHistory(self.config.history_s)
        self._latest_boot_s: float | None = None
        self._yaw_ned: float | None = None
        self._yawspeed: float | None = None
        self._local_ned: tuple[float, float, float, float, float, float] | None = None
        self._local_boot_s: float | None = None
        # Arrival time (local monotonic s) of the newest accepted message of each kind.
        self._arrived: dict[str, float] = {}
        self._sys_status: tuple[int, int, int] | None = None  # present, enabled, health
        self._home_down_m: float | None = None
        self._last_statustext = ""
        self._first_heartbeat: Any = None
        # Control: perch holds the vehicle only between take_control() and land()/override.
        self._want_control = False
        self._in_control = False
        self._overridden = False
        self._px4_stream = False
        #: PX4: the point held (north, east, down m; yaw NED rad) while perch wants the
        #: vehicle still; None while it flies velocity set-points.
        self._px4_hold: tuple[float, float, float, float] | None = None
        #: PX4: the feed-forward's integral part (x, y in ``s``, m/s^2) and the adapter
        #: time it was last integrated at (None: restart, nothing to integrate yet).
        self._px4_accel_int_s = (0.0, 0.0)
        self._px4_accel_int_t: float | None = None
        #: :meth:`land` is the autopilot's precision landing (:meth:`use_precision_landing`).
        self._precision_land = False
        self._last_sp_local = -math.inf
        self._last_sp_clock = -math.inf  # the same, on the adapter's clock
        self._ack_waiters: dict[int, queue.Queue[int]] = {}
        self._param_waiters: dict[str, queue.Queue[float]] = {}
        #: Messages perch's flight code does not read, handed to whoever subscribed
        #: (:meth:`subscribe`: the simulator's ground truth of a SITL), by type.
        self._subscribers: dict[str, list[Callable[[Any], None]]] = {}
        self.setpoints_sent = 0
        self.setpoints_dropped = 0

    # ------------------------------------------------------------------ lifecycle

    def __enter__(self) -> MavlinkAutopilot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the receive thread and close the link (the vehicle keeps its mode:
        use :meth:`release` first to leave it in a chosen one). Idempotent."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)
        with self._send_lock:
            try:
                if self._conn is not None:
                    self._conn.close()
            except OSError:
                pass

    def _connect(self) -> None:
        timeout = self.config.connect_timeout_s
        if not self._heartbeat_seen.wait(timeout):
            raise AutopilotError(f"no HEARTBEAT from an autopilot on {self.url!r} within "
                                 f"{timeout:g} s (is the vehicle on, the port right, the "
                                 f"baud or address right?)")
        with self._lock:
            hb = self._first_heartbeat
        vtype, autopilot = int(hb.type), int(hb.autopilot)
        if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            kind = AutopilotKind.ARDUPILOT
        elif autopilot == mavlink.MAV_AUTOPILOT_PX4:
            kind = AutopilotKind.PX4
        else:
            raise UnsupportedVehicle(
                f"autopilot {_enum_name('MAV_AUTOPILOT', autopilot)} is not supported: perch "
                f"flies ArduPilot Copter and PX4 multicopters")
        if self.config.autopilot != "auto" and self.config.autopilot != kind.value:
            raise UnsupportedVehicle(f"configured for {self.config.autopilot} but the vehicle "
                                     f"reports {_enum_name('MAV_AUTOPILOT', autopilot)}")
        if vtype not in _MULTIROTOR_TYPES:
            raise UnsupportedVehicle(
                f"vehicle type {_enum_name('MAV_TYPE', vtype)} ({vtype}) is not supported: "
                f"perch flies multirotors (ArduCopter, PX4 multicopter)")
        with self._lock:
            self.kind = kind
            self.vehicle_type = vtype
        for msg_id, rate_hz, required in (
                (mavlink.MAVLINK_MSG_ID_ATTITUDE, self.config.attitude_rate_hz, True),
                (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, self.config.position_rate_hz, True),
                (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, self.config.state_rate_hz, False)):
            try:
                self._command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)
            except AutopilotError as exc:
                if required:
                    raise
                self._event(EventKind.PROGRESS, f"stream {msg_id} not available: {exc}")
        self._event(EventKind.CONNECTED,
                    f"connected to {kind.value} {_enum_name('MAV_TYPE', vtype)} system "
                    f"{self._target_system} on {self.url} (mode {self._mode_name})")

    # ------------------------------------------------------------------ events

    def _event(self, kind: EventKind, message: str) -> None:
        event = AutopilotEvent(t_s=self.time_s(), kind=kind, message=message)
        self._events.append(event)
        level = logging.WARNING if kind in (EventKind.LINK_LOST, EventKind.PILOT_OVERRIDE,
                                            EventKind.COMMAND_REFUSED) else logging.INFO
        _log.log(level, "%s: %s", kind.value, message)
        if self._on_event is not None:
            try:
                self._on_event(event)
            except Exception:  # a broken callback must not kill the link
                _log.exception("on_event callback failed")

    def events(self) -> list[AutopilotEvent]:
        """The events since the last call, oldest first."""
        out: list[AutopilotEvent] = []
        while self._events:
            out.append(self._events.popleft())
        return out

    # ------------------------------------------------------------------ receive thread

    def _on_eof(self) -> None:
        self._eof = True

    def _run(self) -> None:
        period = 1.0 / self.config.heartbeat_rate_hz
        next_hb = self._monotonic()
        next_timesync = next_hb
        while not self._stop.is_set():
            if self._eof:
                self._stop.wait(0.02)
            else:
                try:
                    self._conn.select(0.02)
                    for _ in range(500):
                        msg = self._conn.recv_msg()
                        if msg is None:
                            break
                        self._handle(msg)  # never raises: drops and counts a bad one
                except (OSError, ValueError) as exc:
                    if self._stop.is_set():
                        return
                    _log.debug("receive failed: %s", exc)
                    self._stop.wait(0.02)
            now = self._monotonic()
            if now >= next_hb:
                next_hb = max(next_hb + period, now)
                self._send(self._conn.mav.heartbeat_send, mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                           mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
            if (now >= next_timesync and self.config.clock == "companion"
                    and self._heartbeat_seen.is_set()):
                next_timesync = max(next_timesync + _TIMESYNC_PERIOD_S, now)
                self._send_timesync()
            self._check_link(now)
            if self._px4_stream and self._px4_silent(now):
                self._px4_send_hold()  # silent flight code: hold where it is, not drift

    def _px4_silent(self, now: float) -> bool:
        """No set-point for ``px4_keepalive_s`` on this computer's clock, or on the
        vehicle's (``clock="vehicle"``: SITL with ``--speedup 5`` passes PX4's 1 s
        ``COM_OF_LOSS_T`` in 0.2 s of ours)."""
        keep = self.config.px4_keepalive_s
        return (now - self._last_sp_local > keep
                or (self.config.clock == "vehicle"
                    and self.time_s() - self._last_sp_clock > keep))

    def _send(self, fn: Callable[..., None], *args: Any) -> None:
        with self._send_lock:
            try:
                fn(*args)
            except OSError as exc:
                _log.debug("send failed: %s", exc)

    def _send_timesync(self) -> None:
        """A TIMESYNC request (``tc1 = 0``, ``ts1`` = now in ns on our clock)."""
        with self._lock:
            ts1 = self._timesync.request(self._monotonic())
        self._send(self._conn.mav.timesync_send, 0, ts1)

    def _on_timesync(self, msg: Any) -> None:
        """A TIMESYNC from the autopilot: its own request (``tc1 = 0``: not answered,
        perch's clock is not the reference) or its reply to one of ours."""
        tc1, ts1 = int(msg.tc1), int(msg.ts1)
        if tc1 == 0:
            return
        with self._lock:
            taken = self._timesync.reply(tc1, ts1, self._monotonic())
        if taken is TimesyncReply.NOT_OURS:
            self._count("dropped_not_for_us")
        elif taken is TimesyncReply.BAD:
            self._count("dropped_out_of_range")

    def _check_link(self, now: float) -> None:
        with self._lock:
            if self.kind is None or self._link_lost:
                return
            silent = now - self._last_hb_local
            if silent <= self.config.link_timeout_s:
                return
            self._link_lost = True
        self._event(EventKind.LINK_LOST, f"link lost: no HEARTBEAT from system "
                                         f"{self._target_system} for {silent:.1f} s")

    def counters(self) -> dict[str, int]:
        """How many received messages were dropped, by reason (every key of
        :data:`COUNTERS`, zeros included; ``docs/mavlink.md``, Counters)."""
        with self._lock:
            return dict(self._counters)

    def _count(self, name: str) -> None:
        with self._lock:
            self._counters[name] += 1

    def _handle(self, msg: Any) -> None:
        """Take in one received message. Never raises: a message perch cannot read is
        dropped alone and counted (``malformed``), the link and every history stay."""
        try:
            self._dispatch(msg)
        except Exception as exc:
            self._count("malformed")
            kind = msg.get_type() if hasattr(msg, "get_type") else type(msg).__name__
            _log.warning("dropped a malformed %s: %s: %s", kind, type(exc).__name__, exc)

    def _from_autopilot(self, msg: Any) -> bool:
        """True for a message of the locked autopilot (system and component of its first
        HEARTBEAT); counts the others by why they are dropped."""
        if not self._heartbeat_seen.is_set():
            self._count("dropped_before_heartbeat")
            return False
        if msg.get_srcSystem() != self._target_system:
            self._count("dropped_foreign_system")
            return False
        if msg.get_srcComponent() != self._target_component:
            self._count("dropped_foreign_component")
            return False
        return True

    def _dispatch(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self._count("malformed")
            return
        if kind == "HEARTBEAT":
            if int(msg.autopilot) == mavlink.MAV_AUTOPILOT_INVALID \
                    and not self._heartbeat_seen.is_set():
                self._count("dropped_before_heartbeat")  # a ground station, a camera, ...
                return
            with self._lock:
                if not self._heartbeat_seen.is_set():
                    self._target_system = msg.get_srcSystem()
                    self._target_component = msg.get_srcComponent()
                    self._first_heartbeat = msg
                    self._heartbeat_seen.set()
            if self._from_autopilot(msg):
                self._on_heartbeat(msg)
            return
        if kind not in _CONSUMED:
            subscribers = self._subscribers.get(kind)
            if subscribers and self._from_autopilot(msg):
                for fn in subscribers:
                    fn(msg)  # a failure counts the message malformed (_handle)
            return
        if not self._from_autopilot(msg):
            return
        bad = _bad_field(kind, msg)
        if bad is not None:
            reason, field_name, value = bad
            self._count(reason)
            _log.debug("dropped %s: %s = %r", kind, field_name, value)
            return
        if kind == "ATTITUDE":
            self._on_attitude(msg)
        elif kind == "LOCAL_POSITION_NED":
            self._on_local_position(msg)
        elif kind == "SYS_STATUS":
            status = (int(msg.onboard_control_sensors_present),
                      int(msg.onboard_control_sensors_enabled),
                      int(msg.onboard_control_sensors_health))
            with self._lock:
                self._sys_status = status
                self._arrived[kind] = self._monotonic()
        elif kind == "EXTENDED_SYS_STATE":
            landed_state = int(msg.landed_state)
            if landed_state not in mavlink.enums["MAV_LANDED_STATE"]:
                self._count("dropped_out_of_range")
                return
            with self._lock:
                self._landed_state = landed_state
                self._arrived[kind] = self._monotonic()
        elif kind == "COMMAND_ACK":
            self._on_command_ack(msg)
        elif kind == "TIMESYNC":
            self._on_timesync(msg)
        elif kind == "PARAM_VALUE":
            self._on_param_value(msg)
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(
                errors="replace")
            text = text.rstrip("\x00")
            with self._lock:
                self._last_statustext = text
            self._event(EventKind.STATUSTEXT, text)

    def _on_command_ack(self, msg: Any) -> None:
        """An ACK completes perch's command only if it is addressed to perch: target
        system and component (MAVLink 2 extensions; 0 = broadcast, as MAVLink 1 sends)
        must be perch's own ids when they are set."""
        target_system = int(getattr(msg, "target_system", 0) or 0)
        target_component = int(getattr(msg, "target_component", 0) or 0)
        if (target_system not in (0, self.config.source_system)
                or target_component not in (0, self.config.source_component)):
            self._count("dropped_not_for_us")
            return
        command, result = int(msg.command), int(msg.result)
        with self._lock:
            waiter = self._ack_waiters.get(command)
        if waiter is not None:
            waiter.put(result)

    def _on_local_position(self, msg: Any) -> None:
        boot_s = msg.time_boot_ms * 1e-3
        with self._lock:
            last = self._local_boot_s
            if last is not None and boot_s <= last:
                self._count("dropped_stale" if boot_s < last - _REBOOT_JUMP_S
                            else "dropped_out_of_order")
                return
            self._local_ned = (float(msg.x), float(msg.y), float(msg.z),
                               float(msg.vx), float(msg.vy), float(msg.vz))
            self._local_boot_s = boot_s
            self._arrived["LOCAL_POSITION_NED"] = self._monotonic()

    def _on_heartbeat(self, msg: Any) -> None:
        events: list[tuple[EventKind, str]] = []
        with self._lock:
            self._last_hb_local = self._monotonic()
            self._arrived["HEARTBEAT"] = self._last_hb_local
            if self._link_lost:
                self._link_lost = False
                events.append((EventKind.LINK_RESTORED, "link restored"))
            self._armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            custom = int(msg.custom_mode)
            if custom != self._custom_mode:
                old = self._mode_name
                self._custom_mode = custom
                self._mode_name = self._name_of(custom)
                if old != "UNKNOWN":
                    events.append((EventKind.MODE_CHANGED, f"mode {old} -> {self._mode_name}"))
            guided = self._is_guided_mode(custom)
            if self._want_control and guided and not self._in_control:
                self._in_control = True
                self._overridden = False
                events.append((EventKind.CONTROL_TAKEN,
                               f"perch is commanding the vehicle in {self._mode_name}"))
            elif self._in_control and not guided:
                self._in_control = False
                self._want_control = False
                self._overridden = True
                self._px4_stream = False
                events.append((EventKind.PILOT_OVERRIDE,
                               f"mode changed to {self._mode_name} by the pilot or the "
                               f"autopilot: perch stopped commanding"))
        for kind, text in events:
            self._event(kind, text)

    def _name_of(self, custom_mode: int) -> str:
        if self.kind is AutopilotKind.PX4 or (
                self.kind is None and int(self._first_heartbeat.autopilot)
                == mavlink.MAV_AUTOPILOT_PX4):
            return px4_mode_name(custom_mode)
        return ARDUCOPTER_MODES.get(custom_mode, f"MODE{custom_mode}")

    def _is_guided_mode(self, custom_mode: int) -> bool:
        if self.kind is AutopilotKind.PX4:
            return (custom_mode >> 16) & 0xFF == mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD
        return custom_mode == _ARDU_NUMBER["GUIDED"]

    def _on_attitude(self, msg: Any) -> None:
        """One ATTITUDE (fields already checked finite and in range): time and value
        enter the history together, or not at all."""
        boot_s = msg.time_boot_ms * 1e-3
        local = self._monotonic()
        attitude = attitude_from_mavlink(boot_s, float(msg.roll), float(msg.pitch))
        with self._lock:
            verdict = self._clock.update(boot_s, local)
            if verdict is ClockVerdict.OLD:
                self._counters["dropped_out_of_order"] += 1
                return
            if verdict is ClockVerdict.STALE:
                self._counters["dropped_stale"] += 1
                return
            if verdict is ClockVerdict.REBOOTED:
                self._counters["reboots"] += 1
                self._timesync.reset()
                self._attitudes.clear()
                self._local_boot_s = None  # the position's clock restarted too
                self._arrived.pop("LOCAL_POSITION_NED", None)
                self._local_ned = None
            self._attitudes.append(attitude)
            self._latest_boot_s = boot_s
            self._yaw_ned = float(msg.yaw)
            self._yawspeed = float(msg.yawspeed)
            self._arrived["ATTITUDE"] = local
        if verdict is ClockVerdict.REBOOTED:
            self._event(EventKind.PROGRESS, "the autopilot rebooted (its boot clock "
                                            "restarted): attitude history cleared")

    # ------------------------------------------------------------------ clock and sensing

    def time_s(self) -> float:
        """Now, on the adapter's clock (see ``MavlinkConfig.clock``)."""
        if self.config.clock == "vehicle":
            return self._latest_boot_s if self._latest_boot_s is not None else 0.0
        return self._monotonic()

    def clock_sync(self) -> ClockSyncInfo:
        """Where the boot-to-local clock offset comes from now, and its value."""
        with self._lock:
            if self.config.clock == "vehicle":
                return ClockSyncInfo("none", None, None)
            best = self._timesync.best(self._monotonic())
            if best is not None:
                return ClockSyncInfo("timesync", best.offset_s, best.rtt_s)
            offset = self._clock.offset_s
            return ClockSyncInfo("none" if offset is None else "timestamps", offset, None)

    def _offset_s(self) -> float | None:
        """``local = boot + offset`` (s): TIMESYNC where answered, else the filter."""
        return self.clock_sync().offset_s

    def _boot_from_local(self, t_s: float) -> float | None:
        if self.config.clock == "vehicle":
            return t_s
        offset = self._offset_s()
        return None if offset is None else t_s - offset

    def _local_from_boot(self, boot_s: float) -> float:
        if self.config.clock == "vehicle":
            return boot_s
        return boot_s + (self._offset_s() or 0.0)

    def attitude_at(self, t_s: float) -> Attitude | None:
        """Roll and pitch (FLU) at ``t_s`` (adapter clock), linear between the two
        ATTITUDE samples around it; None outside the received history."""
        with self._lock:
            boot = self._boot_from_local(t_s)
            if boot is None:
                return None
            # the history is on the autopilot's boot clock; the answer is stamped t_s
            found = self._attitudes.at(boot)
            return None if found is None else replace(found, t_s=t_s)

    def latest_attitude(self) -> Attitude | None:
        """The newest ATTITUDE sample, its ``t_s`` on the adapter clock."""
        with self._lock:
            a = self._attitudes.latest
            if a is None:
                return None
            return Attitude(t_s=self._local_from_boot(a.t_s), roll_rad=a.roll_rad,
                            pitch_rad=a.pitch_rad)

    def local_pose(self) -> LocalPose | None:
        """The newest ``LOCAL_POSITION_NED`` with the newest ``ATTITUDE`` heading, in ENU
        (:func:`~perch.autopilot.frames.enu_from_ned`,
        :func:`~perch.autopilot.frames.yaw_enu_from_ned`); None before both arrived.
        It is the autopilot's estimate (EKF), not the truth."""
        with self._lock:
            if self._local_ned is None or self._local_boot_s is None or self._yaw_ned is None:
                return None
            n, e, d, vn, ve, vd = self._local_ned
            x, y, z = enu_from_ned(n, e, d)
            vx, vy, vz = enu_from_ned(vn, ve, vd)
            return LocalPose(t_s=self._local_from_boot(self._local_boot_s), x_e_m=x, y_n_m=y,
                             z_u_m=z, vx_e_m_s=vx, vy_n_m_s=vy, vz_u_m_s=vz,
                             yaw_enu_rad=yaw_enu_from_ned(self._yaw_ned),
                             yaw_rate_rad_s=yaw_rate_flu_from_ned(self._yawspeed or 0.0))

    @property
    def prearm_ok(self) -> bool | None:
        """Whether the autopilot says it can arm, as ground stations read it: ``SYS_STATUS``
        ``onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK`` (ArduPilot's
        ``GCS::update_sensor_status_flags``: always present, enabled when any arming check
        is, healthy when armed or the pre-arm checks pass; MAVSDK reads ``armable`` the
        same way). True also when the bit is not enabled (no checks); None before any
        ``SYS_STATUS`` arrived (request it with :meth:`set_message_interval`)."""
        bit = int(mavlink.MAV_SYS_STATUS_PREARM_CHECK)
        with self._lock:
            if self._sys_status is None:
                return None
            _, enabled, health = self._sys_status
        return bool(health & bit) or not enabled & bit

    def subscribe(self, kind: str, callback: Callable[[Any], None]) -> None:
        """Hand every ``kind`` message (pymavlink's type name, e.g. ``"HIL_STATE_QUATERNION"``)
        of the locked autopilot to ``callback``, on the receive thread (keep it short; an
        exception counts the message ``malformed``). Only for messages the adapter does not
        read itself (ValueError otherwise): the flight code never sees them; the
        simulator's ground truth of a SITL is one (:mod:`perch.sim.sih_truth`)."""
        if kind in _CONSUMED or kind == "HEARTBEAT":
            raise ValueError(f"{kind!r} is read by the adapter itself; subscribe is for "
                             f"messages it does not read")
        with self._lock:
            self._subscribers.setdefault(kind, []).append(callback)

    def set_message_interval(self, msg_id: int, rate_hz: float) -> None:
        """Ask for the message ``msg_id`` (a ``MAVLINK_MSG_ID_*``) at ``rate_hz``
        (``MAV_CMD_SET_MESSAGE_INTERVAL``); :class:`CommandRefused` if the autopilot
        cannot stream it."""
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
        self._command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, int(msg_id), 1e6 / rate_hz)

    @property
    def mode(self) -> str:
        """The vehicle's flight mode name (``"GUIDED"``, ``"LOITER"``, ``"OFFBOARD"``, ...)."""
        with self._lock:
            return self._mode_name

    @property
    def link_ok(self) -> bool:
        with self._lock:
            return not self._link_lost

    @property
    def in_control(self) -> bool:
        """True while perch holds the vehicle (its set-points are being sent)."""
        with self._lock:
            return self._in_control and not self._link_lost

    @property
    def overridden(self) -> bool:
        """True after the pilot (or the autopilot) took the vehicle from perch."""
        with self._lock:
            return self._overridden

    def _age_s(self, kind: str, now: float) -> float:
        """Seconds since the newest accepted ``kind`` message arrived (inf: never)."""
        arrived = self._arrived.get(kind)
        return math.inf if arrived is None else max(now - arrived, 0.0)

    def status(self) -> VehicleStatus:
        """The latest state as streamed, each field with its age (``ages_s``); a field
        whose message is older than ``stale_after_s`` is None. ``guided`` is True only
        while perch holds the vehicle in GUIDED (OFFBOARD) over a live link.

        ``in_air``/``landed`` come from ``EXTENDED_SYS_STATE`` while it is fresh, else
        from the HEARTBEAT's armed flag (armed = in the air)."""
        limit = self.config.stale_limit_s
        with self._lock:
            now = self._monotonic()
            hb_age = self._age_s("HEARTBEAT", now)
            att_age = self._age_s("ATTITUDE", now)
            pos_age = self._age_s("LOCAL_POSITION_NED", now)
            state_age = self._age_s("EXTENDED_SYS_STATE", now)
            landed_state = self._landed_state
            if (landed_state is None or landed_state == mavlink.MAV_LANDED_STATE_UNDEFINED
                    or state_age > limit):
                landed = not self._armed
                in_air = self._armed
                air_age = hb_age
            else:
                landed = landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
                in_air = not landed
                air_age = state_age
            velocity_s = None
            altitude = None
            velocity_age = max(pos_age, att_age)
            if self._local_ned is not None:
                _, _, d, vn, ve, vd = self._local_ned
                if self._yaw_ned is not None and velocity_age <= limit:
                    velocity_s = stabilized_velocity_from_ned(vn, ve, vd, self._yaw_ned)
                if pos_age <= limit:
                    altitude = (self._home_down_m if self._home_down_m is not None
                                else 0.0) - d
            yaw_rate = (None if self._yawspeed is None or att_age > limit
                        else yaw_rate_flu_from_ned(self._yawspeed))
            attitude = self.latest_attitude() if att_age <= limit else None
            ages = {"armed": hb_age, "in_air": air_age, "landed": air_age, "guided": hb_age,
                    "velocity_s": velocity_age, "yaw_rate_rad_s": att_age,
                    "altitude_m": pos_age, "attitude": att_age}
            return VehicleStatus(
                t_s=self.time_s(), armed=self._armed, in_air=in_air, landed=landed,
                guided=self._in_control and not self._link_lost,
                velocity_s=velocity_s, yaw_rate_rad_s=yaw_rate, altitude_m=altitude,
                attitude=attitude, ages_s=ages)

    # ------------------------------------------------------------------ commands

    def _command(self, command: int, *params: float) -> None:
        """COMMAND_LONG and wait for its COMMAND_ACK; :class:`CommandRefused` unless
        accepted, :class:`AutopilotError` with no answer, :class:`LinkLost` on a dead link."""
        args = [float(p) for p in params] + [0.0] * (7 - len(params))
        name = _command_name(command)
        waiter: queue.Queue[int] = queue.Queue()
        with self._lock:
            self._ack_waiters[command] = waiter
            self._last_statustext = ""
        try:
            for attempt in range(self.config.command_retries):
                self._raise_if_link_lost(name)
                self._send(self._conn.mav.command_long_send, self._target_system,
                           self._target_component, command, attempt, *args)
                deadline = time.monotonic() + self.config.command_timeout_s
                while (remaining := deadline - time.monotonic()) > 0:
                    try:
                        result = waiter.get(timeout=remaining)
                    except queue.Empty:
                        break
                    if result == mavlink.MAV_RESULT_IN_PROGRESS:
                        deadline = time.monotonic() + self.config.command_timeout_s
                        continue
                    if result == mavlink.MAV_RESULT_ACCEPTED:
                        return
                    time.sleep(0.05)  # let the STATUSTEXT that explains it arrive
                    with self._lock:
                        detail = self._last_statustext
                    error = CommandRefused(command, name, result, _result_name(result), detail)
                    self._event(EventKind.COMMAND_REFUSED, str(error))
                    raise error
            raise AutopilotError(f"{name}: no COMMAND_ACK after {self.config.command_retries} "
                                 f"tries of {self.config.command_timeout_s:g} s")
        finally:
            with self._lock:
                if self._ack_waiters.get(command) is waiter:
                    del self._ack_waiters[command]

    def _raise_if_link_lost(self, what: str) -> None:
        with self._lock:
            lost = self._link_lost
            silent = self._monotonic() - self._last_hb_local
        if lost:
            raise LinkLost(f"{what}: link lost (no HEARTBEAT for {silent:.1f} s)")

    def set_mode(self, name: str) -> None:
        """Switch the flight mode by name (ArduCopter: ``GUIDED``, ``LOITER``, ``LAND``, ...;
        PX4: ``OFFBOARD``, ``LOITER``, ``LAND``, ``POSCTL``, ...); waits for the ACK.

        PX4 also: returns only once the HEARTBEAT's ``custom_mode`` shows the mode (PX4
        acknowledges OFFBOARD ``ACCEPTED`` and stays where it is when no set-point stream
        runs); :class:`AutopilotError` naming both modes after ``px4_mode_timeout_s``."""
        kind = self.kind if self.kind is not None else AutopilotKind.ARDUPILOT
        params = set_mode_params(kind, name)
        self._command(mavlink.MAV_CMD_DO_SET_MODE, *params)
        if kind is AutopilotKind.PX4:
            self._px4_wait_mode(name.upper(), px4_custom_mode(int(params[1]), int(params[2])))

    def _px4_wait_mode(self, name: str, custom_mode: int) -> None:
        """Wait for PX4's HEARTBEAT to show ``custom_mode`` (main and sub mode)."""
        timeout = self.config.px4_mode_timeout_s
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                now_mode, now_name = self._custom_mode, self._mode_name
            if now_mode is not None and now_mode & 0xFFFF0000 == custom_mode:
                return
            self._raise_if_link_lost(f"switch to {name}")
            if time.monotonic() > deadline:
                why = (" (OFFBOARD needs a stream of set-points first)"
                       if name == "OFFBOARD" else "")
                error = AutopilotError(f"PX4 accepted {name} but its HEARTBEAT still shows "
                                       f"{now_name} after {timeout:g} s: the mode did not "
                                       f"change{why}")
                self._event(EventKind.COMMAND_REFUSED, str(error))
                raise error
            time.sleep(0.01)

    def _wait(self, what: str, condition: Callable[[], bool], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            self._raise_if_link_lost(what)
            if time.monotonic() > deadline:
                raise AutopilotError(f"{what}: not done within {timeout_s:g} s")
            time.sleep(0.01)

    def take_control(self) -> None:
        """Put the vehicle in GUIDED (PX4: OFFBOARD, streaming set-points first) and hold
        it there; returns when the vehicle's HEARTBEAT shows the mode."""
        guided = "OFFBOARD" if self.kind is AutopilotKind.PX4 else "GUIDED"
        with self._lock:
            self._want_control = True
        if self.kind is AutopilotKind.PX4:
            with self._lock:
                self._px4_hold = None  # latched anew where the vehicle is now
                self._px4_stream = True
            time.sleep(1.1)  # PX4: more than a second of set-points before OFFBOARD
        try:
            self.set_mode(guided)
            self._wait(f"switch to {guided}", lambda: self.in_control,
                       self.config.command_timeout_s * self.config.command_retries + 2.0)
        except BaseException:
            with self._lock:
                self._want_control = False
                self._px4_stream = False
            raise

    def _arm(self) -> None:
        deadline = time.monotonic() + self.config.arm_timeout_s
        while True:
            try:
                self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                return
            except CommandRefused as exc:
                not_ready = (mavlink.MAV_RESULT_FAILED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
                if exc.result not in not_ready or time.monotonic() > deadline:
                    raise
                why = exc.detail or "not ready"
                self._event(EventKind.PROGRESS, f"waiting for the vehicle to be ready to arm "
                                                f"({why}); retrying")
                time.sleep(1.0)

    def arm_and_takeoff(self, height_m: float) -> None:
        """Take control (GUIDED/OFFBOARD), arm (retrying while the autopilot says it is not
        ready, up to ``arm_timeout_s``) and climb to ``height_m`` above the take-off point;
        returns at the height. Already flying: take control and return."""
        positive("take-off height_m", height_m, AutopilotError)
        if self.status().in_air:
            self.take_control()
            return
        with self._lock:
            if self._local_ned is not None:
                self._home_down_m = self._local_ned[2]
        height = float(height_m)

        def reached() -> bool:
            if self.overridden:
                raise AutopilotError("take-off interrupted: the pilot took over")
            return takeoff_reached(self.status(), height, self.config.takeoff_tolerance_m)

        if self.kind is AutopilotKind.PX4:
            self._px4_takeoff(height, reached)
            return
        self.take_control()
        self._arm()
        self._command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, float(height_m))
        self._wait(f"take-off to {height_m:g} m", reached, self.config.takeoff_timeout_s)

    def _px4_takeoff(self, height_m: float, reached: Callable[[], bool]) -> None:
        """PX4: arm, OFFBOARD, then climb on a point moving up at ``px4_takeoff_speed_m_s``
        (position + velocity feed-forward, so PX4's position control, not a drifting
        velocity loop, flies it) until :func:`~perch.mission.takeoff.takeoff_reached`;
        then hold the take-off height over the take-off point (:meth:`hold`)."""
        with self._lock:
            self._px4_hold = None
            self._px4_stream = True
        self._arm()
        self.take_control()
        with self._lock:
            start = self._local_ned
            yaw = self._yaw_ned
        if start is None or yaw is None or self._home_down_m is None:
            raise AutopilotError("take-off: PX4 sent no LOCAL_POSITION_NED and ATTITUDE yet")
        north, east, down0 = start[0], start[1], start[2]
        goal = self._home_down_m - height_m
        speed = self.config.px4_takeoff_speed_m_s
        t0 = self.time_s()  # the ramp runs on the adapter's clock (SITL's with --speedup)
        deadline = time.monotonic() + self.config.takeoff_timeout_s
        while not reached():
            if time.monotonic() > deadline:
                raise AutopilotError(f"take-off: not at {height_m:g} m within "
                                     f"{self.config.takeoff_timeout_s:g} s")
            down = max(down0 - speed * (self.time_s() - t0), goal)
            with self._lock:
                if not self._in_control:
                    raise AutopilotError("take-off interrupted: perch no longer commands "
                                         f"the vehicle ({self._mode_name})")
                self._px4_hold = (north, east, goal, yaw)
            self._send_position(north, east, down, yaw,
                                velocity_ned_m_s=(0.0, 0.0, -speed if down > goal else 0.0))
            time.sleep(_PX4_SETPOINT_PERIOD_S)
        self._px4_send_hold()

    def _boot_ms_now(self) -> int:
        return int((time.monotonic() - self._t_start) * 1000.0) & 0xFFFFFFFF

    def _send_position(self, north_m: float, east_m: float, down_m: float,
                       yaw_ned_rad: float,
                       velocity_ned_m_s: tuple[float, float, float] | None = None) -> None:
        msg = position_target_message(self._conn.mav, north_m, east_m, down_m, yaw_ned_rad,
                                      self._boot_ms_now(), self._target_system,
                                      self._target_component, velocity_ned_m_s)
        self._send(self._conn.mav.send, msg)
        self._last_sp_local = time.monotonic()
        self._last_sp_clock = self.time_s()

    def _px4_send_hold(self) -> bool:
        """PX4: send the position hold (latched at the vehicle's position and heading
        the first time after velocity set-points); a zero velocity without a position
        yet. True if a position was sent."""
        with self._lock:
            self._px4_accel_int_s, self._px4_accel_int_t = (0.0, 0.0), None
            if self._px4_hold is None and self._local_ned is not None \
                    and self._yaw_ned is not None:
                n, e, d = self._local_ned[:3]
                self._px4_hold = (n, e, d, self._yaw_ned)
            hold = self._px4_hold
        if hold is None:
            self._send_setpoint(VelocitySetpoint.zero(self.time_s()))
            return False
        self._send_position(*hold)
        return True

    def _px4_accel_feedforward(self, setpoint: VelocitySetpoint,
                               ) -> tuple[float, float, float] | None:
        """PX4's acceleration feed-forward for ``setpoint`` (body FRD, m/s^2), in ``s``:
        horizontally ``px4_xy_accel_gain_per_s`` x (commanded - measured velocity), plus
        ``px4_xy_accel_int_gain_per_s2`` x its time integral (on the adapter's clock, at
        most :data:`PX4_ACCEL_INT_MAX_M_S2`); vertically ``px4_z_accel_gain_per_s`` x
        (commanded - measured vertical velocity). None when all gains are 0 or when the
        velocity or attitude is not fresh (then nothing is integrated)."""
        gain = self.config.px4_xy_accel_gain_per_s
        ki = self.config.px4_xy_accel_int_gain_per_s2
        gz = self.config.px4_z_accel_gain_per_s
        if gain == 0.0 and ki == 0.0 and gz == 0.0:
            return None
        status = self.status()
        if status.velocity_s is None or status.attitude is None:
            return None
        vx, vy, vz = status.velocity_s
        ex, ey = setpoint.vx_m_s - vx, setpoint.vy_m_s - vy
        now = self.time_s()
        with self._lock:
            ix, iy = self._px4_accel_int_s
            if self._px4_accel_int_t is not None and ki > 0.0:
                dt = min(max(now - self._px4_accel_int_t, 0.0), _PX4_ACCEL_INT_STEP_MAX_S)
                ix, iy = _clip_norm(ix + ki * ex * dt, iy + ki * ey * dt,
                                    PX4_ACCEL_INT_MAX_M_S2)
            self._px4_accel_int_s, self._px4_accel_int_t = (ix, iy), now
        a_s = (gain * ex + ix, gain * ey + iy, gz * (setpoint.vz_m_s - vz))
        return body_frd_from_stabilized(a_s, status.attitude)

    def _send_setpoint(self, setpoint: VelocitySetpoint,
                       accel_frd_m_s2: tuple[float, float, float] | None = None) -> None:
        msg = velocity_target_message(self._conn.mav, setpoint, self._boot_ms_now(),
                                      self._target_system, self._target_component,
                                      accel_frd_m_s2)
        self._send(self._conn.mav.send, msg)
        self._last_sp_local = time.monotonic()
        self._last_sp_clock = self.time_s()

    def send_velocity(self, setpoint: VelocitySetpoint) -> None:
        """Send a velocity + yaw-rate set-point in ``s`` (FLU) as
        ``SET_POSITION_TARGET_LOCAL_NED`` (``BODY_NED``, type_mask 0x05C7); on PX4 with
        a horizontal acceleration feed-forward (0x0407, ``px4_xy_accel_gain_per_s``; left
        out while the vehicle's velocity or attitude is not fresh).

        PX4: a zero set-point (all four speeds exactly 0: the controller's hold, its
        teleop dead-man, a lost target) is :meth:`hold`, a position hold, because PX4's
        velocity control does not hold a position (on SIH a zero-velocity stream
        wandered 2.6 m in height and 6 m sideways in a minute).

        Does nothing (counted in ``setpoints_dropped``) while perch does not hold the
        vehicle: before :meth:`take_control`, after :meth:`land`, after a pilot override.
        Raises :class:`LinkLost` when the link is down.
        """
        if self._link_lost:
            self._raise_if_link_lost("send_velocity")
        if not self._in_control:
            self.setpoints_dropped += 1
            return
        if self.kind is AutopilotKind.PX4:
            if (setpoint.vx_m_s, setpoint.vy_m_s, setpoint.vz_m_s, setpoint.wz_rad_s) == \
                    (0.0, 0.0, 0.0, 0.0):
                self._px4_send_hold()
            else:
                with self._lock:
                    self._px4_hold = None  # the next hold latches where the vehicle is then
                self._send_setpoint(setpoint, self._px4_accel_feedforward(setpoint))
            self.setpoints_sent += 1
            return
        self._send_setpoint(setpoint)
        self.setpoints_sent += 1

    def hold(self) -> None:
        """Stop and hold where the vehicle is. ArduPilot: a zero velocity set-point in
        GUIDED (ArduCopter holds position on it). PX4: an OFFBOARD position set-point
        (``MAV_FRAME_LOCAL_NED``, :func:`position_target_message`) at the position and
        heading when the hold began, resent by the receive thread while the flight code
        is silent (``px4_keepalive_s``), until a non-zero velocity set-point."""
        self.send_velocity(VelocitySetpoint.zero(self.time_s()))

    def use_precision_landing(self, enabled: bool = True) -> None:
        """Make :meth:`land` the autopilot's precision landing on perch's LANDING_TARGETs
        (``--guidance precland``): PX4 ``AUTO.PRECLAND`` (its ``AUTO.LAND`` ignores the
        target); ArduCopter's LAND is already precise when ``PLND_ENABLED`` (unchanged)."""
        with self._lock:
            self._precision_land = bool(enabled)

    def land(self) -> None:
        """Hand over to the autopilot's own landing (ArduCopter LAND, PX4 AUTO.LAND, or
        AUTO.PRECLAND after :meth:`use_precision_landing`); perch stops commanding first,
        so the mode change is not a pilot override."""
        with self._lock:
            was = (self._want_control, self._in_control)
            self._want_control = self._in_control = False
            self._px4_stream = False
            self._px4_hold = None
            self._px4_accel_int_s, self._px4_accel_int_t = (0.0, 0.0), None
            mode = "PRECLAND" if self._precision_land and self.kind is AutopilotKind.PX4 \
                else "LAND"
        try:
            self.set_mode(mode)
        except BaseException:
            with self._lock:
                self._want_control, self._in_control = was
            raise

    def release(self, mode: str | None = None) -> None:
        """Stop commanding; optionally switch to ``mode`` (e.g. ``"LOITER"``) first."""
        with self._lock:
            self._want_control = self._in_control = False
            self._px4_stream = False
        if mode is not None:
            self.set_mode(mode)

    # ------------------------------------------------------------------ precision landing

    def send_landing_target(self, estimate: PoseEstimate) -> None:
        """Send a ``LANDING_TARGET`` from a pose estimate, for the autopilot's own
        precision landing (ArduPilot ``PLND_TYPE = 1``; PX4 landing target estimator).

        ArduPilot: ``frame = MAV_FRAME_BODY_FRD``, ``x, y, z`` = the pattern origin in the
        tilted body frame FRD (m, from the attitude at the image's capture time),
        ``distance`` = its norm, ``angle_x = atan2(y, z)``, ``angle_y = atan2(-x, z)``
        (the inverse of ArduPilot's ``(-tan(angle_y), tan(angle_x), 1)``).
        PX4: ``frame = MAV_FRAME_LOCAL_NED``, ``x, y, z`` = the pattern origin's absolute
        position in the local frame: the vehicle's newest LOCAL_POSITION_NED taken back to
        the capture time along its velocity (and heading along the yaw rate; at most
        0.5 s), plus the offset rotated by that heading (PX4's precision landing reads
        only this, ``position_valid = 1``; AUTO.PRECLAND: :meth:`use_precision_landing`).
        Both: ``time_usec`` = capture time on the autopilot's boot clock (µs),
        ``position_valid = 1``, ``type = LANDING_TARGET_TYPE_VISION_FIDUCIAL``,
        ``q`` = identity, sizes 0. Raises :class:`AutopilotError` without the
        attitude (ArduPilot) or the local position and heading (PX4) it needs.
        """
        with self._lock:
            boot = self._boot_from_local(estimate.t_s)
            local_ned = self._local_ned
            local_boot = self._local_boot_s
            yaw_ned = self._yaw_ned
            yawspeed = self._yawspeed or 0.0
        attitude = self.attitude_at(estimate.t_s) or self.latest_attitude()
        time_usec = max(round((boot or 0.0) * 1e6), 0)
        kind = self.kind if self.kind is not None else AutopilotKind.ARDUPILOT
        vehicle_ned: tuple[float, float, float] | None = None
        if local_ned is not None:
            n, e, d, vn, ve, vd = local_ned
            back = 0.0 if boot is None or local_boot is None else \
                min(max(local_boot - boot, 0.0), _LANDING_TARGET_BACK_MAX_S)
            vehicle_ned = (n - vn * back, e - ve * back, d - vd * back)
            if yaw_ned is not None:
                yaw_ned = float(wrap_angle(yaw_ned - yawspeed * back))
        msg = landing_target_message(self._conn.mav, kind, estimate, time_usec, attitude,
                                     yaw_ned, vehicle_ned)
        self._send(self._conn.mav.send, msg)

    # ------------------------------------------------------------------ parameters

    def _on_param_value(self, msg: Any) -> None:
        name = _param_name(msg.param_id)
        with self._lock:
            waiter = self._param_waiters.get(name)
        if waiter is not None:
            waiter.put(float(msg.param_value))

    def _param_exchange(self, name: str, send: Callable[[], None],
                        accept: Callable[[float], bool], what: str) -> float:
        """Send (``send``) until a ``PARAM_VALUE`` for ``name`` that ``accept`` takes
        arrives; its value. :class:`AutopilotError` after ``command_retries`` tries."""
        waiter: queue.Queue[float] = queue.Queue()
        with self._lock:
            self._param_waiters[name] = waiter
        try:
            last: float | None = None
            for _ in range(self.config.command_retries):
                self._raise_if_link_lost(what)
                self._send(send)
                deadline = time.monotonic() + self.config.command_timeout_s
                while (remaining := deadline - time.monotonic()) > 0:
                    try:
                        value = waiter.get(timeout=remaining)
                    except queue.Empty:
                        break
                    if accept(value):
                        return value
                    last = value
            if last is not None:
                raise AutopilotError(f"{what}: the autopilot kept {name} = {last:g}")
            raise AutopilotError(f"{what}: no PARAM_VALUE for {name} after "
                                 f"{self.config.command_retries} tries of "
                                 f"{self.config.command_timeout_s:g} s (no such parameter "
                                 f"on this autopilot?)")
        finally:
            with self._lock:
                if self._param_waiters.get(name) is waiter:
                    del self._param_waiters[name]

    def send_param(self, name: str, value: float) -> None:
        """``PARAM_SET`` without waiting for its echo (for values changed in flight, e.g.
        SITL's wind during a gust); ``ValueError`` for a bad name or a non-finite value."""
        _check_param_name(name)
        if not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise ValueError(f"parameter {name} must be set to a finite number, got {value!r}")
        self._send(self._conn.mav.param_set_send, self._target_system,
                   self._target_component, name.encode(), float(value),
                   mavlink.MAV_PARAM_TYPE_REAL32)

    def get_param(self, name: str) -> float:
        """The autopilot's parameter ``name`` (``PARAM_REQUEST_READ`` by name, answered by
        ``PARAM_VALUE``). Raises :class:`AutopilotError` when no answer comes (an unknown
        name: ArduPilot does not answer it)."""
        _check_param_name(name)
        return self._param_exchange(
            name, lambda: self._conn.mav.param_request_read_send(
                self._target_system, self._target_component, name.encode(), -1),
            lambda _v: True, f"reading {name}")

    def set_param(self, name: str, value: float) -> None:
        """Set the autopilot's parameter ``name`` to ``value`` (``PARAM_SET``, type
        ``MAV_PARAM_TYPE_REAL32``; ArduPilot converts it to the parameter's own type) and
        wait for the ``PARAM_VALUE`` that echoes it (within 1e-4 relative). Raises
        ``ValueError`` for a non-finite value, :class:`AutopilotError` when the
        autopilot does not answer or keeps another value."""
        _check_param_name(name)
        if not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise ValueError(f"parameter {name} must be set to a finite number, got {value!r}")
        want = float(value)
        self._param_exchange(
            name, lambda: self._conn.mav.param_set_send(
                self._target_system, self._target_component, name.encode(), want,
                mavlink.MAV_PARAM_TYPE_REAL32),
            lambda v: abs(v - want) <= 1e-4 * max(1.0, abs(want)), f"setting {name} = {want:g}")


def _clip_norm(x: float, y: float, limit: float) -> tuple[float, float]:
    """(x, y) scaled down to a norm of at most ``limit``."""
    norm = math.hypot(x, y)
    if norm <= limit:
        return x, y
    return x * limit / norm, y * limit / norm


def _param_name(param_id: Any) -> str:
    """A ``param_id`` field (str or bytes, NUL-padded to 16) as a name."""
    text = param_id if isinstance(param_id, str) else bytes(param_id).decode(errors="replace")
    return text.split("\x00", 1)[0]


def _check_param_name(name: str) -> None:
    if not (isinstance(name, str) and 0 < len(name) <= 16 and name.isascii()):
        raise ValueError(f"a MAVLink parameter name is 1 to 16 ASCII characters, got {name!r}")
