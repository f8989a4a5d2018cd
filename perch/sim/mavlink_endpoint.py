"""A MAVLink endpoint for perch's simulated multirotor that behaves like ArduCopter.

:class:`MavlinkSimEndpoint` puts a :class:`~perch.sim.multirotor.Multirotor` (alone,
or inside a :class:`~perch.sim.world.World`) behind a real MAVLink link on
loopback (UDP or TCP, through pymavlink), answering exactly the messages perch's
:class:`~perch.autopilot.mavlink.MavlinkAutopilot` uses, the way ArduCopter
does (sources: ``ArduCopter/GCS_MAVLink_Copter.cpp`` and ArduPilot's "Copter
Commands in Guided Mode"; see ``docs/mavlink.md``):

- ``HEARTBEAT`` at 1 Hz: ``MAV_TYPE_QUADROTOR``, ``MAV_AUTOPILOT_ARDUPILOTMEGA``,
  ``custom_mode`` = the ArduCopter mode number (GUIDED 4, LOITER 5, LAND 9, ...),
  ``MAV_MODE_FLAG_SAFETY_ARMED`` when armed.
- ``COMMAND_LONG``, each answered by ``COMMAND_ACK``: ``COMPONENT_ARM_DISARM``
  (refused with ``FAILED`` and a ``PreArm:`` STATUSTEXT until
  ``prearm_ready_after_s`` of vehicle time, as SITL refuses until GPS and EKF are
  ready), ``NAV_TAKEOFF`` (param7 = metres above home; ``FAILED`` unless armed,
  landed and in GUIDED), ``DO_SET_MODE`` (custom mode in param2),
  ``SET_MESSAGE_INTERVAL``, ``REQUEST_MESSAGE``; others ``UNSUPPORTED``.
  ``SET_MODE`` (message 11) is acknowledged with ``command = 11`` as ArduPilot does.
- ``SET_POSITION_TARGET_LOCAL_NED``: ignored outside GUIDED; frames
  ``LOCAL_NED`` (1) and ``LOCAL_OFFSET_NED`` (7) as north-east-down,
  ``BODY_NED`` (8) and ``BODY_OFFSET_NED`` (9) rotated by the heading at arrival
  only; any other frame (``BODY_FRD``, 12) makes it stop and hold (ArduCopter's
  ``mode_guided.init(true)``). The ``type_mask`` is read as ArduCopter reads it:
  velocity with the position ignored is honoured; yaw rate if given, else a yaw
  angle if given, else the nose turns towards the direction of travel above
  1 m/s (``WP_YAW_BEHAVIOR`` default); force set with accelerations, NaN or
  absurd velocities, or position/acceleration targets (not simulated here: a
  STATUSTEXT says so) stop and hold.
- The velocity target is held for ``guid_timeout_s`` of vehicle time
  (``GUID_TIMEOUT``, default 3 s), then the vehicle stops.
- ``ATTITUDE`` (the multirotor's reported attitude, stamped with its sample time),
  ``LOCAL_POSITION_NED`` (relative to where the vehicle started, the EKF origin),
  ``EXTENDED_SYS_STATE`` (landed state) and ``SYS_STATUS`` at the requested
  intervals. ``SYS_STATUS`` carries the pre-arm bit as ArduPilot's
  ``GCS::update_sensor_status_flags`` does: ``MAV_SYS_STATUS_PREARM_CHECK``
  present and enabled, healthy once armed or past ``prearm_ready_after_s`` (the
  other sensor bits are not simulated: AHRS, gyro, accelerometer, barometer and
  GPS are reported present, enabled and healthy).
- ``TIMESYNC`` requests (``tc1 = 0``) answered as ArduPilot's ``handle_timesync``:
  ``tc1`` = the boot clock (``time_boot_ms``'s) in ns when the request is handled,
  ``ts1`` echoed; ``EndpointConfig.answer_timesync = False`` never answers.
- ``LANDING_TARGET`` messages are kept (:attr:`MavlinkSimEndpoint.landing_targets`) and,
  when precision landing was enabled at boot (``PLND_ENABLED = 1``, ``PLND_TYPE = 1`` in
  ``EndpointConfig.params``: ArduPilot's ``AC_PrecLand::init`` runs once at boot), used
  as ``AC_PrecLand_MAVLink`` does: frame ``BODY_FRD`` or ``LOCAL_FRD`` only (else one
  "Plnd: Frame not supported"), ``position_valid = 1`` needs ``distance > 0`` and gives
  the line of sight ``(x, y, z) / distance``, otherwise ``(-tan angle_y, tan angle_x, 1)``;
  the target is placed ``distance`` along it (rotated to NED by the attitude when it
  arrives) and, in LAND, the vehicle descends moving toward it (``pos_p_1_s`` times the
  horizontal offset, at most ``precland_speed_max_m_s``) while the newest target is at
  most 1 s old (``AC_PrecLand_MAVLink::update``); else it descends straight down.
  Not modelled: the target's estimator (``PLND_EST_TYPE``), ``PLND_XY_DIST_MAX`` (the
  descent never pauses), the retries of ``PLND_STRICT`` / ``PLND_RET_MAX``, ``PLND_LAG``.
- Parameters: ``PARAM_REQUEST_READ`` (by name) and ``PARAM_SET`` answered with
  ``PARAM_VALUE`` as ArduPilot's ``GCS_Param.cpp``; an unknown name (or a non-finite
  value) gets no answer. The table is ArduPilot's defaults for the parameters perch
  uses (:data:`ARDUPILOT_DEFAULTS`: ``PLND_*``, ``GUID_TIMEOUT`` and, when
  ``EndpointConfig.sitl``, SITL's ``SIM_WIND_*``) overridden by ``EndpointConfig.params``;
  values set are kept (:attr:`MavlinkSimEndpoint.params`) but do not change the
  simulation (the wind is the world's own).

A misbehaving vehicle, for tests of perch's robustness:
:meth:`~MavlinkSimEndpoint.inject_nan_attitude` (the next ATTITUDEs carry NaN roll,
MAVLink's "unknown"), :meth:`~MavlinkSimEndpoint.send_as_component` (telemetry from
another component of the system, as a gimbal's), ``impostor_component`` (every
command is first acknowledged ACCEPTED by another component),
:meth:`~MavlinkSimEndpoint.pause_streams` / :meth:`~MavlinkSimEndpoint.resume_streams`
(every stream stops but the HEARTBEAT).

Modes the pilot's radio could select (:meth:`MavlinkSimEndpoint.pilot_set_mode`)
and that perch does not command (LOITER, BRAKE, POSHOLD, ALT_HOLD, STABILIZE)
are simulated as a hover holding position. Not simulated: RTL, AUTO and every
other mode (refused ``UNSUPPORTED``); leaving LAND for GUIDED in the air (the
simulated multirotor cannot abort a landing: refused ``FAILED``); ArduCopter's
auto-disarm of an armed vehicle that never takes off; position and acceleration
targets.

PX4 (``EndpointConfig(autopilot="px4")``): what PX4 SIH showed that matters to perch
(``docs/mavlink.md``, "PX4"; PX4's ``mavlink_receiver.cpp`` and ``commander``):

- ``HEARTBEAT`` with ``MAV_AUTOPILOT_PX4`` and PX4's ``custom_mode`` (main mode in bits
  16-23, sub mode in 24-31: ``OFFBOARD`` 393216, ``AUTO.LAND`` 100925440,
  ``AUTO.LOITER`` 50593792, the boot mode); ``DO_SET_MODE`` with main/sub mode in
  param2/param3.
- OFFBOARD is acknowledged ``ACCEPTED`` even without a set-point stream, but the mode
  changes only if a set-point arrived within ``px4_offboard_loss_s`` (the heartbeat
  tells); in OFFBOARD, in the air, ``px4_offboard_loss_s`` (``COM_OF_LOSS_T``, 1 s)
  without one is the offboard-loss failsafe: with no RC, PX4 descends and lands
  (played as ``AUTO.LAND``).
- Set-points are taken in any mode (they keep the offboard signal alive) and flown only
  in OFFBOARD, with no ``GUID_TIMEOUT``: ``BODY_NED`` velocities rotated by the heading
  (as ArduCopter), ``LOCAL_NED`` positions (a point held by position control, with an
  optional velocity feed-forward) or velocities; any other frame is refused with a
  STATUSTEXT and ignored. An armed vehicle on the ground climbs when a set-point asks
  it to (perch's OFFBOARD take-off; PX4 has no take-off command in OFFBOARD).
- Velocity control does not hold a position: a velocity set-point is flown with the
  estimate's drift ``px4_velocity_drift_ned_m_s`` added (SIH: a zero-velocity stream
  wandered metres in a minute), a position set-point holds the point.
- ``LOITER`` (AUTO.LOITER) holds where it is.
- Parameters: PX4's defaults of its precision landing's (:data:`PX4_DEFAULTS`,
  ``PLD_*``) instead of ArduPilot's table, overridden by ``EndpointConfig.params``.
- ``LANDING_TARGET`` as ``handle_message_landing_target``: only ``MAV_FRAME_LOCAL_NED``
  with ``position_valid`` (else one "Landing target: coordinate frame N unsupported"),
  ``x, y`` the target's absolute position in the local frame; ``AUTO.PRECLAND``
  (``PRECLAND``, main 4 / sub 9) descends moving toward the newest one while it is at
  most ``PLD_BTOUT`` old (as ArduPilot's LAND above; else straight down). Not modelled:
  PX4's horizontal approach at the height it is at, the ``PLD_HACC_RAD`` gate and the
  search (``PLD_SRCH_*``).

Driving: :meth:`MavlinkSimEndpoint.step` / :meth:`~MavlinkSimEndpoint.advance` in
lockstep (the caller owns the clock), or :meth:`~MavlinkSimEndpoint.start` for a
background thread in real time (optionally sped up). Vehicle time is the
simulator's time; ``time_boot_ms`` counts from the endpoint's creation.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink import mavutil  # MAVLink 2: set on importing perch.autopilot.mavlink (below)

from perch.autopilot.frames import (
    MAV_FRAME_BODY_NED,
    MAV_FRAME_BODY_OFFSET_NED,
    MAV_FRAME_LOCAL_NED,
    MAV_FRAME_LOCAL_OFFSET_NED,
    BodyNedVelocity,
    ned_from_enu,
    ned_velocity_from_body_ned,
    yaw_enu_from_ned,
    yaw_ned_from_enu,
    yaw_rate_ned_from_flu,
)
from perch.autopilot.mavlink import (
    ARDUCOPTER_MODES,
    PX4_MODES,
    parse_connection,
    px4_custom_mode,
    px4_mode_name,
)
from perch.geometry import rotate_planar_inverse, wrap_angle
from perch.messages import VelocitySetpoint
from perch.sim.multirotor import FlightMode, Multirotor, MultirotorState
from perch.sim.world import World

__all__ = ["ARDUPILOT_DEFAULTS", "PX4_DEFAULTS", "EndpointConfig", "MavlinkSimEndpoint"]

_log = logging.getLogger(__name__)
mavlink: Any = mavutil.mavlink

#: Modes that hover in place in this simulation (a pilot's radio may select them).
_HOLD_MODES = frozenset({"LOITER", "BRAKE", "POSHOLD", "ALT_HOLD", "STABILIZE"})
#: Modes ArduCopter lets you arm in (``Mode::allows_arming``), among the simulated ones.
_ARMABLE = frozenset({"GUIDED", "LOITER", "POSHOLD", "ALT_HOLD", "STABILIZE"})
#: PX4 modes simulated (``mavutil.px4_map`` names) and those it arms in.
_PX4_MODES = frozenset({"OFFBOARD", "LOITER", "LAND", "PRECLAND", "POSCTL"})
_PX4_ARMABLE = frozenset({"OFFBOARD", "LOITER", "POSCTL"})
#: PX4's boot mode on SIH without RC (AUTO.LOITER, "Hold").
_PX4_BOOT_MODE = "LOITER"
#: Position control of a PX4 position set-point: gain (1/s) and speed limits (m/s).
_PX4_POSITION_GAIN_1_S = 1.0
_PX4_MAX_XY_M_S = 2.0
_PX4_MAX_Z_M_S = 1.0
#: Messages the endpoint can stream.
_STREAMABLE = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: "HEARTBEAT",
    mavlink.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
    mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: "HIL_STATE_QUATERNION",  # PX4 only
}
#: PX4 SIH's home (``SIH_LOC_LAT0``, ``SIH_LOC_LON0``: deg; ``SIH_LOC_H0``: m), where the
#: endpoint's ground truth (HIL_STATE_QUATERNION) puts the vehicle's start.
_SIH_HOME = (47.397742, 8.545594, 489.4)
#: PX4's ``CONSTANTS_RADIUS_OF_EARTH`` (m).
_EARTH_RADIUS_M = 6371000.0
#: SYS_STATUS sensors reported present, enabled and healthy (not simulated further).
_SENSORS = (mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_GPS)
#: ``SET_MESSAGE_INTERVAL`` with interval 0 ("default rate"): this rate.
_DEFAULT_STREAM_HZ = 4.0
#: ArduPilot's defaults of the parameters perch reads or sets (``AC_PrecLand.cpp``,
#: ``ArduCopter/Parameters.cpp``; ``SIM_*``: ``libraries/SITL/SITL.cpp``, SITL only).
ARDUPILOT_DEFAULTS: Mapping[str, float] = {
    "PLND_ENABLED": 0.0, "PLND_TYPE": 0.0, "PLND_STRICT": 1.0, "PLND_RET_MAX": 4.0,
    "PLND_TIMEOUT": 4.0, "PLND_LAG": 0.02, "PLND_XY_DIST_MAX": 2.5, "PLND_OPTIONS": 0.0,
    "GUID_TIMEOUT": 3.0,
}
#: PX4's defaults of its precision landing's parameters (``navigator/precland_params.c``).
PX4_DEFAULTS: Mapping[str, float] = {
    "PLD_BTOUT": 5.0, "PLD_HACC_RAD": 0.2, "PLD_FAPPR_ALT": 0.1, "PLD_SRCH_ALT": 10.0,
    "PLD_SRCH_TOUT": 10.0, "PLD_MAX_SRCH": 3.0,
}
_SITL_DEFAULTS: Mapping[str, float] = {
    "SIM_WIND_SPD": 0.0, "SIM_WIND_DIR": 180.0, "SIM_WIND_TURB": 0.0, "SIM_WIND_TC": 5.0,
    "SIM_WIND_T": 0.0, "SIM_WIND_DIR_Z": 0.0,
}
#: ``MAV_FRAME_LOCAL_FRD`` and ``MAV_FRAME_BODY_FRD``: the frames AC_PrecLand_MAVLink takes.
_PLND_FRAMES = (20, 12)
#: A LANDING_TARGET older than this (vehicle s) is not used (AC_PrecLand_MAVLink::update).
_PLND_VALID_S = 1.0
_MASK_POS = 0x007
_MASK_VEL = 0x038
_MASK_ACC = 0x1C0
_MASK_FORCE = 0x200
_MASK_YAW = 0x400
_MASK_YAW_RATE = 0x800


@dataclass(frozen=True)
class EndpointConfig:
    """How the simulated ArduCopter behaves on the link.

    system_id, component_id : the vehicle's MAVLink ids (ArduPilot: 1, 1).
    guid_timeout_s : ``GUID_TIMEOUT``: a velocity target is held this long (vehicle s);
        None = the multirotor's ``guided_timeout_s``.
    prearm_ready_after_s : vehicle time (s) before arming is accepted (SITL waits
        for GPS and EKF); 0 = at once.
    position_ready_after_s : vehicle time (s) before the EKF has a position: no
        ``LOCAL_POSITION_NED`` before it, and arming in GUIDED refused ("PreArm: Need
        Position Estimate"), as ArduCopter SITL (its pre-arm bit, judged in STABILIZE,
        comes up at ~23 s, the position at ~42 s); 0 = at once.
    look_ahead_min_speed_m_s : horizontal speed above which the nose turns to the
        direction of travel when no yaw or yaw rate is sent (``YAW_LOOK_AHEAD_MIN_SPEED``).
    look_ahead_gain_1_s : yaw rate per radian of heading error when turning to it.
    heartbeat_rate_hz : rate of the vehicle's HEARTBEAT.
    mav_type : the ``MAV_TYPE`` the HEARTBEAT reports (to test refusals of other vehicles).
    answer_timesync : answer ``TIMESYNC`` requests as ArduPilot does
        (``GCS_MAVLINK::handle_timesync``: ``tc1`` = boot time in ns when the request
        arrived, ``ts1`` echoed); False = never answer (an autopilot without TIMESYNC).
    autopilot : ``"ardupilot"`` (ArduCopter, the default) or ``"px4"`` (PX4's
        OFFBOARD behaviour, see the module docstring).
    px4_offboard_loss_s : PX4's ``COM_OF_LOSS_T`` (s, vehicle time): OFFBOARD needs a
        set-point this recent to engage, and fails over without one in the air.
    px4_velocity_drift_ned_m_s : PX4: the velocity (north, east, down; m/s) a velocity
        set-point is flown off by (the estimate's drift; position set-points have none).
    px4_estimate_error_ned_m : PX4: the estimate's error in the air (north, east, down;
        m): ``LOCAL_POSITION_NED`` is the truth plus this while not landed, and local
        positions perch sends (position set-points, landing targets) are in that
        estimate's frame; ``HIL_STATE_QUATERNION`` stays the truth (SIH's EKF strayed
        0.37 m RMS horizontally, 0.68 m in height from SIH's truth).
    params : parameter values at boot over :data:`ARDUPILOT_DEFAULTS` (e.g.
        ``{"PLND_ENABLED": 1, "PLND_TYPE": 1}``: precision landing on LANDING_TARGET);
        names must be known.
    sitl : the vehicle is a SITL: it has the ``SIM_WIND_*`` parameters.
    precland_speed_max_m_s : horizontal speed limit of the precision landing (m/s).
    pos_p_1_s : horizontal speed per metre of offset from the target in LAND (1/s,
        ArduCopter's ``PSC_POSXY_P`` default).
    """

    system_id: int = 1
    component_id: int = 1
    guid_timeout_s: float | None = None
    prearm_ready_after_s: float = 0.0
    position_ready_after_s: float = 0.0
    look_ahead_min_speed_m_s: float = 1.0
    look_ahead_gain_1_s: float = 2.0
    heartbeat_rate_hz: float = 1.0
    mav_type: int = 2  # MAV_TYPE_QUADROTOR
    answer_timesync: bool = True
    autopilot: str = "ardupilot"
    px4_offboard_loss_s: float = 1.0
    px4_velocity_drift_ned_m_s: tuple[float, float, float] = (0.1, 0.05, -0.04)
    px4_estimate_error_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    params: Mapping[str, float] = field(default_factory=dict)
    sitl: bool = True
    precland_speed_max_m_s: float = 1.0
    pos_p_1_s: float = 1.0

    def __post_init__(self) -> None:
        if self.autopilot not in ("ardupilot", "px4"):
            raise ValueError(f"EndpointConfig.autopilot must be 'ardupilot' or 'px4', "
                             f"got {self.autopilot!r}")
        if not (math.isfinite(self.px4_offboard_loss_s) and self.px4_offboard_loss_s > 0):
            raise ValueError(f"EndpointConfig.px4_offboard_loss_s must be > 0, "
                             f"got {self.px4_offboard_loss_s!r}")
        drift = self.px4_velocity_drift_ned_m_s
        if len(drift) != 3 or not all(math.isfinite(c) for c in drift):
            raise ValueError(f"EndpointConfig.px4_velocity_drift_ned_m_s must be 3 finite "
                             f"numbers (north, east, down m/s), got {drift!r}")
        error = self.px4_estimate_error_ned_m
        if len(error) != 3 or not all(math.isfinite(c) for c in error):
            raise ValueError(f"EndpointConfig.px4_estimate_error_ned_m must be 3 finite "
                             f"numbers (north, east, down m), got {error!r}")
        if any(error) and self.autopilot != "px4":
            raise ValueError("EndpointConfig.px4_estimate_error_ned_m is for autopilot='px4'")
        for name in ("prearm_ready_after_s", "position_ready_after_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"EndpointConfig.{name} must be >= 0, got {value!r}")
        for name in ("look_ahead_min_speed_m_s", "look_ahead_gain_1_s", "heartbeat_rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"EndpointConfig.{name} must be > 0, got {value!r}")
        if self.guid_timeout_s is not None and not (
                math.isfinite(self.guid_timeout_s) and self.guid_timeout_s > 0):
            raise ValueError(f"EndpointConfig.guid_timeout_s must be > 0 or None, "
                             f"got {self.guid_timeout_s!r}")
        for name in ("precland_speed_max_m_s", "pos_p_1_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"EndpointConfig.{name} must be > 0, got {value!r}")
        known = _default_params(self)
        for name, value in self.params.items():
            if name not in known:
                raise ValueError(f"EndpointConfig.params: unknown parameter {name!r}; "
                                 f"known: {sorted(known)}")
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"EndpointConfig.params[{name!r}] must be a finite number, "
                                 f"got {value!r}")


def _default_params(config: EndpointConfig) -> dict[str, float]:
    """The parameter table at boot before ``config.params``: ArduPilot's (and SITL's), or
    PX4's."""
    if config.autopilot == "px4":
        return dict(PX4_DEFAULTS)
    return {**ARDUPILOT_DEFAULTS, **(_SITL_DEFAULTS if config.sitl else {})}


class MavlinkSimEndpoint:
    """perch's simulated multirotor as an ArduCopter on a MAVLink link.

    sim : a :class:`~perch.sim.world.World` (stepped whole) or a bare
        :class:`~perch.sim.multirotor.Multirotor` (stepped in still air).
    url : where to serve, a pymavlink connection string on this side of the link:
        ``udpin:127.0.0.1:0`` (default; port 0 = a free port) or ``tcpin:127.0.0.1:0``
        (as SITL's 5760). :attr:`connect_url` is what the other side should use.
    config : :class:`EndpointConfig`.

    Thread-safe: the public methods may be called from any thread while the
    background loop runs. Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, sim: World | Multirotor, url: str = "udpin:127.0.0.1:0",
                 config: EndpointConfig | None = None) -> None:
        self.config = config if config is not None else EndpointConfig()
        self._world = sim if isinstance(sim, World) else None
        self.vehicle: Multirotor = sim.vehicle if isinstance(sim, World) else sim
        if not (url.startswith("udpin:") or url.startswith("tcpin:")):
            raise ValueError(f"MavlinkSimEndpoint serves on 'udpin:HOST:PORT' or "
                             f"'tcpin:HOST:PORT', got {url!r}")
        spec = parse_connection(url)
        self._conn: Any = mavutil.mavlink_connection(
            spec.device, source_system=self.config.system_id,
            source_component=self.config.component_id)
        sock = self._conn.port if url.startswith("udpin:") else self._conn.listen
        host, port = sock.getsockname()[:2]
        scheme = "udpout" if url.startswith("udpin:") else "tcp"
        self.connect_url = f"{scheme}:{host}:{port}"
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False
        v = self.vehicle
        self._t0_s = v.t_s
        x0, y0, z0 = v.position_w
        self._origin_w = (x0, y0, z0)
        self._guid_timeout_s = (self.config.guid_timeout_s if self.config.guid_timeout_s
                                is not None else v.config.guided_timeout_s)
        self._px4 = self.config.autopilot == "px4"
        #: The mode in which perch's set-points are flown (ArduCopter GUIDED, PX4 OFFBOARD).
        self._guided = "OFFBOARD" if self._px4 else "GUIDED"
        if self._px4:
            self._guid_timeout_s = math.inf  # PX4 flies the last set-point until failsafe
        self._mode = self._guided if v.mode is FlightMode.GUIDED else (
            _PX4_BOOT_MODE if self._px4 else "STABILIZE")
        # PX4: the newest set-point's time (vehicle s since boot), the point held by
        # position control (north, east, down m of the origin; yaw NED or None; the
        # velocity feed-forward NED m/s) and whether the velocity target carries the drift.
        self._px4_sp_t_s = -math.inf
        self._px4_point: tuple[float, float, float, float | None,
                               tuple[float, float, float]] | None = None
        self._px4_drift = False
        self._armed = not v.landed
        self._was_airborne = not v.landed
        # Velocity target (NED, m/s) and yaw handling, ArduCopter guided velocity control.
        self._target_active = False
        self._target_ned = (0.0, 0.0, 0.0)
        self._yaw_kind = "hold"          # "rate" | "angle" | "look_ahead" | "hold"
        self._yaw_rate_ned = 0.0
        self._yaw_goal_ned = 0.0
        self._target_t_s = -math.inf
        self._intervals_s: dict[int, float] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0 / self.config.heartbeat_rate_hz}
        self._next_due: dict[int, float] = {mavlink.MAVLINK_MSG_ID_HEARTBEAT: v.t_s}
        self._forced: dict[int, int] = {}
        self._said: set[str] = set()
        self._nan_attitudes = 0
        self._streams_paused = False
        #: While set, every COMMAND_LONG is first answered ACCEPTED by this component id
        #: (an impostor: perch must wait for the autopilot's own answer).
        self.impostor_component: int | None = None
        #: Every LANDING_TARGET received, decoded (pymavlink messages), oldest first.
        self.landing_targets: list[Any] = []
        #: Parameter values now (boot values, then what PARAM_SET changed).
        self.params: dict[str, float] = {
            **_default_params(self.config),
            **{k: float(v) for k, v in self.config.params.items()}}
        #: Every PARAM_SET taken: (vehicle t_s, name, value), oldest first.
        self.param_sets: list[tuple[float, str, float]] = []
        #: Precision landing on LANDING_TARGET, as enabled at boot (PLND_ENABLED, PLND_TYPE).
        self.precland_enabled = self._px4 or (self.params["PLND_ENABLED"] == 1.0
                                              and self.params["PLND_TYPE"] == 1.0)
        #: The newest usable landing target: (vehicle t_s, x, y in w, m), or None.
        self.precland_target_w: tuple[float, float, float] | None = None
        #: LANDING_TARGETs used by the precision landing, and refused for their frame.
        self.landing_targets_used = 0
        self.landing_targets_wrong_frame = 0
        #: Every velocity target accepted: (vehicle t_s, frame, type_mask, NED velocity).
        self.accepted_targets: list[tuple[float, int, int, tuple[float, float, float]]] = []
        #: PX4: every acceleration feed-forward accepted with a velocity target, as sent
        #: (vehicle t_s, frame, (afx, afy, afz) m/s^2); recorded, not flown.
        self.px4_accelerations: list[tuple[float, int, tuple[float, float, float]]] = []
        self.gcs_heartbeats = 0
        #: TIMESYNC requests received (answered or not).
        self.timesync_requests = 0

    # ------------------------------------------------------------------ lifecycle

    def __enter__(self) -> MavlinkSimEndpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the background loop (if any) and close the link. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        with self._lock:
            if not self._closed:
                self._closed = True
                self._conn.close()

    def start(self, speedup: float = 1.0) -> None:
        """Run the simulation in real time (times ``speedup``) on a background thread."""
        if not (math.isfinite(speedup) and speedup > 0):
            raise ValueError(f"speedup must be > 0, got {speedup!r}")
        if self._thread is not None:
            raise RuntimeError("MavlinkSimEndpoint is already running")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(speedup,),
                                        name="perch-mavlink-endpoint", daemon=True)
        self._thread.start()

    def _run(self, speedup: float) -> None:
        dt = self.vehicle.dt_s
        wall0 = time.monotonic()
        sim0 = self.vehicle.t_s
        max_steps = max(1, round(0.1 / dt))  # never more than 0.1 s of catching up at once
        while not self._stop.is_set():
            target = sim0 + (time.monotonic() - wall0) * speedup
            with self._lock:
                if self._closed:
                    return
                self._poll()
                n = 0
                while self.vehicle.t_s + 0.5 * dt <= target and n < max_steps:
                    self._step_once()
                    n += 1
                if n == max_steps:  # fell behind: drop the backlog rather than spiral
                    wall0 = time.monotonic()
                    sim0 = self.vehicle.t_s
            self._stop.wait(min(dt, 0.002))

    # ------------------------------------------------------------------ lockstep

    def step(self, steps: int = 1) -> None:
        """Handle what has arrived, then advance ``steps`` physics steps (lockstep)."""
        with self._lock:
            self._poll()
            for _ in range(steps):
                self._step_once()

    def advance(self, duration_s: float) -> None:
        """Lockstep for ``duration_s`` (rounded to whole physics steps), handling the
        link before every step."""
        n = round(duration_s / self.vehicle.dt_s)
        for _ in range(max(n, 0)):
            self.step()

    def poll(self) -> None:
        """Handle what has arrived on the link, without stepping (lockstep callers)."""
        with self._lock:
            self._poll()

    def state(self) -> MultirotorState:
        """The vehicle's ground truth now (consistent: taken between physics steps)."""
        with self._lock:
            return self.vehicle.state

    @property
    def t_s(self) -> float:
        """Vehicle time (s) since the endpoint was created (``time_boot_ms / 1000``)."""
        return self.vehicle.t_s - self._t0_s

    # ------------------------------------------------------------------ test / pilot hooks

    @property
    def mode(self) -> str:
        """The ArduCopter mode name now (``"GUIDED"``, ``"LAND"``, ...)."""
        with self._lock:
            return self._mode

    @property
    def armed(self) -> bool:
        with self._lock:
            return self._armed

    def pilot_set_mode(self, mode: str) -> None:
        """Change mode as the pilot's radio would (no command, no ACK)."""
        with self._lock:
            result = self._set_mode(mode.upper())
            if result != mavlink.MAV_RESULT_ACCEPTED:
                raise ValueError(f"mode {mode!r} is not simulated")
            self._statustext(mavlink.MAV_SEVERITY_INFO, f"Mode changed to {self._mode} by RC")

    def refuse(self, command: int, result: int) -> None:
        """Answer every future ``command`` (a ``MAV_CMD``) with ``result`` (a
        ``MAV_RESULT``) and do nothing; ``result = MAV_RESULT_ACCEPTED`` lifts it."""
        with self._lock:
            if result == mavlink.MAV_RESULT_ACCEPTED:
                self._forced.pop(command, None)
            else:
                self._forced[command] = result

    def inject_nan_attitude(self, count: int = 1) -> None:
        """The next ``count`` ATTITUDE messages carry a NaN roll (MAVLink's "unknown")."""
        with self._lock:
            self._nan_attitudes += int(count)

    def pause_streams(self) -> None:
        """Stop every stream but the HEARTBEAT (the link stays up, the data stops)."""
        with self._lock:
            self._streams_paused = True

    def resume_streams(self) -> None:
        """Undo :meth:`pause_streams`."""
        with self._lock:
            self._streams_paused = False

    def send_as_component(self, component_id: int = 154,
                          landed_state: int = mavlink.MAV_LANDED_STATE_ON_GROUND) -> None:
        """Send, from another component of this system (154: a gimbal), an ATTITUDE
        rolled 1.2 rad, a LOCAL_POSITION_NED 50 m up and fast, and an EXTENDED_SYS_STATE
        of ``landed_state``, stamped now: data perch must not mix into the autopilot's."""
        with self._lock:
            self._as_component(component_id, lambda mav: (
                mav.attitude_send(self._boot_ms(self.vehicle.t_s), 1.2, 0.5, 2.0, 0, 0, 3.0),
                mav.local_position_ned_send(self._boot_ms(self.vehicle.t_s), 0, 0, -50.0,
                                            9.0, 9.0, 0.0),
                mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, landed_state)))

    def _as_component(self, component_id: int, send: Callable[[Any], object]) -> None:
        mav = self._conn.mav
        own = mav.srcComponent
        mav.srcComponent = component_id
        try:
            send(mav)
        except OSError as exc:
            _log.debug("endpoint send failed: %s", exc)
        finally:
            mav.srcComponent = own

    # ------------------------------------------------------------------ link

    def _poll(self) -> None:
        """Handle every message waiting on the link (never blocks)."""
        if self._closed:
            return
        for _ in range(1000):
            try:
                msg = self._conn.recv_msg()
            except OSError:
                return
            if msg is None:
                return
            self._handle(msg)

    def _send(self, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
        except OSError as exc:  # the other side went away: it will notice the silence
            _log.debug("endpoint send failed: %s", exc)

    def _statustext(self, severity: int, text: str) -> None:
        self._send(self._conn.mav.statustext_send, severity, text.encode()[:50])

    def _say_once(self, text: str) -> None:
        if text not in self._said:
            self._said.add(text)
            self._statustext(mavlink.MAV_SEVERITY_WARNING, text)

    def _ack(self, command: int, result: int) -> None:
        self._send(self._conn.mav.command_ack_send, command, result)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        if kind == "HEARTBEAT":
            self.gcs_heartbeats += 1
            return
        if kind == "TIMESYNC":
            self._timesync(msg)
            return
        target = getattr(msg, "target_system", None)
        if target not in (None, 0, self.config.system_id):
            return
        if kind == "COMMAND_LONG":
            if self.impostor_component is not None:
                self._as_component(self.impostor_component, lambda mav: mav.command_ack_send(
                    msg.command, mavlink.MAV_RESULT_ACCEPTED))
            self._ack(msg.command, self._command(msg))
        elif kind == "SET_MODE":
            if not (msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                self._ack(mavlink.MAVLINK_MSG_ID_SET_MODE, mavlink.MAV_RESULT_DENIED)
                return
            custom = int(msg.custom_mode)
            name = (px4_mode_name(custom) if self._px4 else
                    ARDUCOPTER_MODES.get(custom, f"MODE{custom}"))
            self._ack(mavlink.MAVLINK_MSG_ID_SET_MODE, self._set_mode(name))
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._position_target(msg)
        elif kind == "LANDING_TARGET":
            self.landing_targets.append(msg)
            self._landing_target(msg)
        elif kind == "PARAM_REQUEST_READ":
            name = _param_name(msg.param_id)
            if name in self.params:
                self._param_value(name)
        elif kind == "PARAM_SET":
            name, value = _param_name(msg.param_id), float(msg.param_value)
            if name in self.params and math.isfinite(value):
                self.params[name] = value
                self.param_sets.append((self.t_s, name, value))
                self._param_value(name)

    def _param_value(self, name: str) -> None:
        names = sorted(self.params)
        self._send(self._conn.mav.param_value_send, name.encode(), self.params[name],
                   mavlink.MAV_PARAM_TYPE_REAL32, len(names), names.index(name))

    def _landing_target(self, msg: Any) -> None:
        """AC_PrecLand_MAVLink::handle_msg, and the target placed in w (module docstring)."""
        if not self.precland_enabled:
            return
        if self._px4:
            self._landing_target_px4(msg)
            return
        if int(msg.frame) not in _PLND_FRAMES:
            self.landing_targets_wrong_frame += 1
            self._say_once("Plnd: Frame not supported")
            return
        if int(msg.position_valid) == 1:
            distance = float(msg.distance)
            if not distance > 0:
                return
            los = np.array([msg.x, msg.y, msg.z], dtype=float) / distance
        else:
            los = np.array([-math.tan(msg.angle_y), math.tan(msg.angle_x), 1.0])
            los /= float(np.linalg.norm(los))
            distance = max(float(msg.distance), 0.0)
        if not (np.all(np.isfinite(los)) and distance > 0):
            return
        v = self.vehicle
        st = v.state
        att = v.reported_attitude()
        yaw_ned = yaw_ned_from_enu(st.yaw_rad)
        if int(msg.frame) == 12:  # BODY_FRD: roll, pitch (aerospace), yaw
            ned = _ned_from_frd(att.roll_rad, -att.pitch_rad, yaw_ned) @ los
        else:  # LOCAL_FRD: level, turned by the heading
            ned = _ned_from_frd(0.0, 0.0, yaw_ned) @ los
        n, e = float(ned[0]) * distance, float(ned[1]) * distance
        x, y, _ = st.position_w
        self.precland_target_w = (v.t_s, x + e, y + n)
        self.landing_targets_used += 1

    def _landing_target_px4(self, msg: Any) -> None:
        """PX4's ``handle_message_landing_target``: LOCAL_NED absolute, position_valid."""
        if not int(msg.position_valid):
            return  # PX4: an IR-LOCK report (angles), not simulated
        if int(msg.frame) != MAV_FRAME_LOCAL_NED:
            self.landing_targets_wrong_frame += 1
            self._say_once(f"Landing target: coordinate frame {int(msg.frame)} unsupported")
            return
        north, east = float(msg.x), float(msg.y)
        if not (math.isfinite(north) and math.isfinite(east)):
            return
        en, ee, _ = self._estimate_error_ned()
        north, east = north - en, east - ee  # the estimate's frame -> the truth's
        x0, y0, _ = self._origin_w
        self.precland_target_w = (self.vehicle.t_s, x0 + east, y0 + north)
        self.landing_targets_used += 1

    def _timesync(self, msg: Any) -> None:
        """ArduPilot's ``handle_timesync``: a request (``tc1 == 0``) is answered with
        ``tc1`` = its boot clock in ns and ``ts1`` echoed; a reply is ignored (the endpoint
        sends no requests)."""
        if int(msg.tc1) != 0:
            return
        self.timesync_requests += 1
        if self.config.answer_timesync:
            boot_ns = round((self.vehicle.t_s - self._t0_s) * 1e9)
            self._send(self._conn.mav.timesync_send, boot_ns, int(msg.ts1))

    def _command(self, msg: Any) -> int:
        cmd = int(msg.command)
        if cmd in self._forced:
            return self._forced[cmd]
        v = self.vehicle
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 > 0.5:
                if self._armed:
                    return mavlink.MAV_RESULT_ACCEPTED
                if self.t_s < self.config.prearm_ready_after_s:
                    self._statustext(mavlink.MAV_SEVERITY_CRITICAL,
                                     "PreArm: EKF/GPS not ready (simulated)")
                    return mavlink.MAV_RESULT_FAILED
                if self._mode == self._guided and \
                        self.t_s < self.config.position_ready_after_s:
                    self._statustext(mavlink.MAV_SEVERITY_CRITICAL,
                                     "PreArm: Need Position Estimate")
                    return mavlink.MAV_RESULT_FAILED
                if self._mode not in (_PX4_ARMABLE if self._px4 else _ARMABLE):
                    self._statustext(mavlink.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable")
                    return mavlink.MAV_RESULT_FAILED
                self._armed = True
                return mavlink.MAV_RESULT_ACCEPTED
            if v.landed or int(msg.param2) == 21196:
                self._armed = False
                return mavlink.MAV_RESULT_ACCEPTED
            return mavlink.MAV_RESULT_FAILED
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            height = float(msg.param7)
            if (not self._armed or not v.landed or self._mode != "GUIDED"
                    or not (math.isfinite(height) and height > 0)):
                return mavlink.MAV_RESULT_FAILED
            v.takeoff(height)
            self._target_active = False
            self._was_airborne = True
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if not (int(msg.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return mavlink.MAV_RESULT_DENIED
            if self._px4:  # param2 = main mode, param3 = sub mode
                custom = px4_custom_mode(int(msg.param2), int(msg.param3))
                return self._set_mode(px4_mode_name(custom))
            custom = int(msg.param2)
            return self._set_mode(ARDUCOPTER_MODES.get(custom, f"MODE{custom}"))
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(msg.param1), float(msg.param2)
            if not self._streamable(msg_id):
                return mavlink.MAV_RESULT_UNSUPPORTED
            if interval_us < 0:
                self._intervals_s.pop(msg_id, None)
                self._next_due.pop(msg_id, None)
            else:
                period = 1.0 / _DEFAULT_STREAM_HZ if interval_us == 0 else interval_us * 1e-6
                self._intervals_s[msg_id] = period
                self._next_due[msg_id] = v.t_s
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(msg.param1)
            if not self._streamable(msg_id):
                return mavlink.MAV_RESULT_UNSUPPORTED
            self._emit(msg_id)
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _streamable(self, msg_id: int) -> bool:
        """ArduCopter streams no HIL_STATE_QUATERNION; PX4 SIH does (its ground truth)."""
        if msg_id == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            return self._px4
        return msg_id in _STREAMABLE

    def _estimate_error_ned(self) -> tuple[float, float, float]:
        """PX4's estimate minus the truth now (north, east, down; m): in the air only."""
        if not self._px4 or self.vehicle.landed:
            return (0.0, 0.0, 0.0)
        return self.config.px4_estimate_error_ned_m

    def _set_mode(self, name: str) -> int:
        if self._px4:
            return self._set_mode_px4(name)
        v = self.vehicle
        if name == "GUIDED":
            if v.mode is FlightMode.LAND:
                self._statustext(mavlink.MAV_SEVERITY_WARNING,
                                 "perch sim: cannot leave LAND in the air")
                return mavlink.MAV_RESULT_FAILED
            self._mode = "GUIDED"
            self._hold()
            return mavlink.MAV_RESULT_ACCEPTED
        if name == "LAND":
            return self._enter_land()
        if name in _HOLD_MODES:
            if v.mode is FlightMode.LAND:
                return mavlink.MAV_RESULT_FAILED
            self._mode = name
            self._hold()
            return mavlink.MAV_RESULT_ACCEPTED
        self._statustext(mavlink.MAV_SEVERITY_WARNING, f"perch sim: {name} not simulated")
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _enter_land(self, name: str = "LAND") -> int:
        """LAND (or PX4's PRECLAND), as both autopilots do it: the target stream stops,
        the vehicle descends."""
        self._mode = name
        self._target_active = False
        if not self.vehicle.landed:
            self.vehicle.land()
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_mode_px4(self, name: str) -> int:
        """PX4's answer to a mode request (see the module docstring)."""
        v = self.vehicle
        if name not in _PX4_MODES:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"perch sim: {name} not simulated")
            return mavlink.MAV_RESULT_UNSUPPORTED
        if name == "OFFBOARD":
            if self.t_s - self._px4_sp_t_s > self.config.px4_offboard_loss_s:
                return mavlink.MAV_RESULT_ACCEPTED  # PX4: accepted, and nothing changes
            if self._mode != "OFFBOARD":
                self._mode = "OFFBOARD"
                self._px4_point = None
                self._hold()
            return mavlink.MAV_RESULT_ACCEPTED
        if name in ("LAND", "PRECLAND"):
            return self._enter_land(name)
        if v.mode is FlightMode.LAND:
            return mavlink.MAV_RESULT_FAILED
        self._mode = name
        self._px4_point = None
        self._hold()
        return mavlink.MAV_RESULT_ACCEPTED

    def _hold(self) -> None:
        """Stop and hold where it is (zero velocity, keep heading), if flying."""
        self._target_ned = (0.0, 0.0, 0.0)
        self._yaw_kind = "hold"
        self._yaw_rate_ned = 0.0
        self._target_t_s = self.vehicle.t_s
        self._target_active = self.vehicle.mode is FlightMode.GUIDED
        self._px4_drift = False

    def _position_target_px4(self, msg: Any) -> None:
        """PX4's ``handle_message_set_position_target_local_ned``: any mode keeps the
        offboard signal; OFFBOARD flies it."""
        frame = int(msg.coordinate_frame)
        mask = int(msg.type_mask)
        if frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED):
            self._say_once(f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} "
                           f"unsupported")
            return
        pos = (float(msg.x), float(msg.y), float(msg.z))
        vel = (float(msg.vx), float(msg.vy), float(msg.vz))
        use_pos = frame == MAV_FRAME_LOCAL_NED and mask & _MASK_POS != _MASK_POS
        use_vel = mask & _MASK_VEL != _MASK_VEL
        if not (use_pos or use_vel) or not all(
                math.isfinite(c) and abs(c) <= 1e6 for c in (*pos, *vel)):
            self._say_once("SET_POSITION_TARGET_LOCAL_NED invalid")
            return
        self._px4_sp_t_s = self.t_s
        if self._mode != "OFFBOARD":
            return
        v = self.vehicle
        yaw_ned = yaw_ned_from_enu(v.yaw_rad)
        if frame == MAV_FRAME_BODY_NED:
            vel = ned_velocity_from_body_ned(BodyNedVelocity(*vel, 0.0), yaw_ned)
        yaw_goal = None if mask & _MASK_YAW else float(msg.yaw)
        if use_pos:
            ff = vel if use_vel else (0.0, 0.0, 0.0)
            self._px4_point = (*pos, yaw_goal, ff)
            self._target_ned = ff
        else:
            self._px4_point = None
            self._target_ned = vel
        if yaw_goal is not None:
            self._yaw_kind = "angle"
            self._yaw_goal_ned = yaw_goal
        elif not mask & _MASK_YAW_RATE:
            self._yaw_kind = "rate"
            self._yaw_rate_ned = float(msg.yaw_rate)
        else:
            self._yaw_kind = "hold"
        self._px4_drift = not use_pos
        self._target_t_s = v.t_s
        self._target_active = True
        wants_up = (pos[2] < self._origin_down_now() - 0.05) if use_pos else vel[2] < 0.0
        if self._armed and v.landed and wants_up:
            v.takeoff(0.01)  # leaves the ground; the next step flies the set-point
            self._was_airborne = True
        self.accepted_targets.append((self.t_s, frame, mask, self._target_ned))
        if mask & _MASK_ACC != _MASK_ACC:
            self.px4_accelerations.append(
                (self.t_s, frame, (float(msg.afx), float(msg.afy), float(msg.afz))))

    def _origin_down_now(self) -> float:
        """The vehicle's local down (m of the origin) now, as its estimate says."""
        return -(self.vehicle.position_w[2] - self._origin_w[2]) + self._estimate_error_ned()[2]

    def _px4_point_velocity_ned(self) -> tuple[float, float, float]:
        """Position control of the held point: NED velocity (m/s), gain and limits."""
        assert self._px4_point is not None
        n_t, e_t, d_t, _, (vn_ff, ve_ff, vd_ff) = self._px4_point
        x, y, z = self.vehicle.position_w
        ox, oy, oz = self._origin_w
        en, ee, ed = self._estimate_error_ned()  # PX4 flies its estimate to the point
        n, e, d = ned_from_enu(x - ox, y - oy, z - oz)
        n, e, d = n + en, e + ee, d + ed
        k = _PX4_POSITION_GAIN_1_S
        vn, ve = vn_ff + k * (n_t - n), ve_ff + k * (e_t - e)
        scale = min(1.0, _PX4_MAX_XY_M_S / max(math.hypot(vn, ve), 1e-9))
        vd = max(-_PX4_MAX_Z_M_S, min(_PX4_MAX_Z_M_S, vd_ff + k * (d_t - d)))
        return (vn * scale, ve * scale, vd)

    def _px4_failsafe(self) -> None:
        """OFFBOARD in the air without a set-point for ``px4_offboard_loss_s``."""
        v = self.vehicle
        if (self._mode != "OFFBOARD" or v.landed
                or self.t_s - self._px4_sp_t_s <= self.config.px4_offboard_loss_s):
            return
        self._statustext(mavlink.MAV_SEVERITY_CRITICAL,
                         "Failsafe: offboard control lost, no RC: landing")
        self._mode = "LAND"
        self._target_active = False
        v.land()

    def _position_target(self, msg: Any) -> None:
        if self._px4:
            self._position_target_px4(msg)
            return
        if self._mode != "GUIDED":
            return  # ArduCopter: "exit if vehicle is not in Guided mode"
        frame = int(msg.coordinate_frame)
        if frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_OFFSET_NED, MAV_FRAME_BODY_NED,
                         MAV_FRAME_BODY_OFFSET_NED):
            self._hold()  # ArduCopter: "input is not valid so stop"
            return
        mask = int(msg.type_mask)
        pos_ignore = mask & _MASK_POS == _MASK_POS
        vel_ignore = mask & _MASK_VEL == _MASK_VEL
        acc_ignore = mask & _MASK_ACC == _MASK_ACC
        if mask & _MASK_FORCE and not acc_ignore:
            self._hold()
            return
        if not pos_ignore or vel_ignore:
            self._say_once("perch sim: only velocity targets are simulated")
            self._hold()
            return
        if not acc_ignore:
            self._say_once("perch sim: acceleration ignored")
        vel = (float(msg.vx), float(msg.vy), float(msg.vz))
        if not all(math.isfinite(c) and abs(c) <= 1000.0 for c in vel):
            self._hold()
            return
        yaw_ned = yaw_ned_from_enu(self.vehicle.yaw_rad)
        body = frame in (MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED)
        if body:
            vel = ned_velocity_from_body_ned(BodyNedVelocity(*vel, 0.0), yaw_ned)
        self._target_ned = vel
        if not mask & _MASK_YAW:
            self._yaw_kind = "angle"
            goal = float(msg.yaw)
            self._yaw_goal_ned = float(wrap_angle(goal + yaw_ned if body else goal))
        elif not mask & _MASK_YAW_RATE:
            self._yaw_kind = "rate"
            self._yaw_rate_ned = float(msg.yaw_rate)
        else:
            self._yaw_kind = "look_ahead"
        self._target_t_s = self.vehicle.t_s
        self._target_active = True
        self.accepted_targets.append((self.t_s, frame, mask, vel))

    # ------------------------------------------------------------------ simulation

    def _step_once(self) -> None:
        v = self.vehicle
        if self._px4:
            self._px4_failsafe()
        if self._mode == ("PRECLAND" if self._px4 else "LAND") and self.precland_enabled:
            self._steer_landing()
        if self._target_active and v.mode in (FlightMode.GUIDED, FlightMode.TAKEOFF):
            self._feed()  # a velocity target during a take-off ends it, as in ArduCopter
        if self._world is not None:
            self._world.step()
        else:
            v.step()
        if v.landed and self._was_airborne:  # touched down: ArduCopter disarms after landing
            self._was_airborne = False
            self._armed = False
            self._target_active = False
        elif not v.landed:
            self._was_airborne = True
        now = v.t_s
        for msg_id, due in list(self._next_due.items()):
            if now + 1e-9 >= due:
                if not self._streams_paused or msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                    self._emit(msg_id)
                period = self._intervals_s[msg_id]
                self._next_due[msg_id] = max(due + period, now - period)

    def _steer_landing(self) -> None:
        """In LAND: toward the newest landing target (at most 1 s old), else straight down."""
        v = self.vehicle
        target = self.precland_target_w
        valid_s = self.params["PLD_BTOUT"] if self._px4 else _PLND_VALID_S
        if target is None or v.t_s - target[0] > valid_s:
            v.steer_landing(0.0, 0.0)
            return
        x, y, _ = v.state.position_w
        k = self.config.pos_p_1_s
        vx, vy = k * (target[1] - x), k * (target[2] - y)
        speed = math.hypot(vx, vy)
        limit = self.config.precland_speed_max_m_s
        if speed > limit:
            vx, vy = vx * limit / speed, vy * limit / speed
        v.steer_landing(vx, vy)

    def _feed(self) -> None:
        """Give the multirotor this physics step's velocity set-point in s."""
        v = self.vehicle
        yaw_enu = v.yaw_rad
        if v.t_s - self._target_t_s > self._guid_timeout_s:
            vn = ve = vd = 0.0
            wz = 0.0
        elif self._px4 and self._px4_point is not None:
            vn, ve, vd = self._px4_point_velocity_ned()
            wz = self._yaw_rate_enu(vn, ve, yaw_enu)
        else:
            vn, ve, vd = self._target_ned
            wz = self._yaw_rate_enu(vn, ve, yaw_enu)
            if self._px4 and self._px4_drift:
                dn, de, dd = self.config.px4_velocity_drift_ned_m_s
                vn, ve, vd = vn + dn, ve + de, vd + dd
        # NED -> w (ENU) -> s (heading only); the multirotor rotates s back by the same yaw.
        vx_s, vy_s = rotate_planar_inverse(ve, vn, yaw_enu)
        v.command_velocity(VelocitySetpoint(t_s=v.t_s, vx_m_s=vx_s, vy_m_s=vy_s,
                                            vz_m_s=-vd, wz_rad_s=wz))

    def _yaw_rate_enu(self, vn: float, ve: float, yaw_enu: float) -> float:
        """Yaw rate (rad/s, + counter-clockwise) for the current yaw handling."""
        if self._yaw_kind == "rate":
            return -self._yaw_rate_ned
        if self._yaw_kind == "angle":
            goal_enu = yaw_enu_from_ned(self._yaw_goal_ned)
        elif self._yaw_kind == "look_ahead" and math.hypot(vn, ve) > \
                self.config.look_ahead_min_speed_m_s:
            goal_enu = math.atan2(vn, ve)
        else:
            return 0.0
        return self.config.look_ahead_gain_1_s * float(wrap_angle(goal_enu - yaw_enu))

    # ------------------------------------------------------------------ telemetry

    def _boot_ms(self, t_s: float) -> int:
        return round((t_s - self._t0_s) * 1000.0) & 0xFFFFFFFF

    def _emit(self, msg_id: int) -> None:
        v = self.vehicle
        mav = self._conn.mav
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT and self._px4:
            main, sub = PX4_MODES[self._mode]
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if self._armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            status = mavlink.MAV_STATE_STANDBY if v.landed else mavlink.MAV_STATE_ACTIVE
            self._send(mav.heartbeat_send, self.config.mav_type, mavlink.MAV_AUTOPILOT_PX4,
                       base, px4_custom_mode(main, sub), status)
        elif msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            custom = next(k for k, n in ARDUCOPTER_MODES.items() if n == self._mode)
            base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                    | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
            if self._mode == "GUIDED":
                base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            if self._armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            status = mavlink.MAV_STATE_STANDBY if v.landed else mavlink.MAV_STATE_ACTIVE
            self._send(mav.heartbeat_send, self.config.mav_type,
                       mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, custom, status)
        elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            att = v.reported_attitude()
            st = v.state
            roll = att.roll_rad
            if self._nan_attitudes > 0:
                self._nan_attitudes -= 1
                roll = math.nan
            # FLU -> aerospace: roll kept, pitch negated; heading and yaw rate clockwise.
            self._send(mav.attitude_send, self._boot_ms(att.t_s), roll,
                       -att.pitch_rad, yaw_ned_from_enu(st.yaw_rad), st.roll_rate_rad_s,
                       -st.pitch_rate_rad_s, yaw_rate_ned_from_flu(st.yaw_rate_rad_s))
        elif msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if self.t_s < self.config.position_ready_after_s:
                return  # no EKF origin yet: ArduCopter sends no local position
            st = v.state
            x, y, z = st.position_w
            ox, oy, oz = self._origin_w
            n, e, d = ned_from_enu(x - ox, y - oy, z - oz)
            en, ee, ed = self._estimate_error_ned()
            vn, ve, vd = ned_from_enu(*st.velocity_w)
            self._send(mav.local_position_ned_send, self._boot_ms(v.t_s), n + en, e + ee,
                       d + ed, vn, ve, vd)
        elif msg_id == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            self._emit_ground_truth()
        elif msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            landed_state = {
                FlightMode.LANDED: mavlink.MAV_LANDED_STATE_ON_GROUND,
                FlightMode.TAKEOFF: mavlink.MAV_LANDED_STATE_TAKEOFF,
                FlightMode.GUIDED: mavlink.MAV_LANDED_STATE_IN_AIR,
                FlightMode.LAND: mavlink.MAV_LANDED_STATE_LANDING,
            }[v.mode]
            self._send(mav.extended_sys_state_send, mavlink.MAV_VTOL_STATE_UNDEFINED,
                       landed_state)
        elif msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
            ready = self._armed or self.t_s >= self.config.prearm_ready_after_s
            present = enabled = _SENSORS | prearm
            health = _SENSORS | (prearm if ready else 0)
            self._send(mav.sys_status_send, present, enabled, health, 0, 12600, -1, -1,
                       0, 0, 0, 0, 0, 0)


    def _emit_ground_truth(self) -> None:
        """PX4's HIL_STATE_QUATERNION stream as SIH fills it: the true attitude (body FRD
        -> NED quaternion), lat/lon (degE7) and alt (mm) of the true position about
        :data:`_SIH_HOME`, the true NED velocity (cm/s), ``time_usec`` 0."""
        st = self.vehicle.state
        x, y, z = st.position_w
        ox, oy, oz = self._origin_w
        lat0, lon0, alt0 = _SIH_HOME
        lat = lat0 + math.degrees((y - oy) / _EARTH_RADIUS_M)
        lon = lon0 + math.degrees((x - ox) / (_EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        vn, ve, vd = ned_from_enu(*st.velocity_w)
        # FLU Euler (pitch + nose down) -> aerospace (pitch + nose up), heading from north.
        q = _quaternion_ned_from_euler(st.roll_rad, -st.pitch_rad, yaw_ned_from_enu(st.yaw_rad))
        self._send(self._conn.mav.hil_state_quaternion_send, 0, q, st.roll_rate_rad_s,
                   -st.pitch_rate_rad_s, yaw_rate_ned_from_flu(st.yaw_rate_rad_s),
                   round(lat * 1e7), round(lon * 1e7), round((alt0 + z - oz) * 1e3),
                   round(vn * 100), round(ve * 100), round(vd * 100), 0, 0, 0, 0, 0)


def _quaternion_ned_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float
                               ) -> list[float]:
    """(w, x, y, z) of the body FRD -> NED rotation of aerospace Z-Y-X Euler angles."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def _param_name(param_id: Any) -> str:
    text = param_id if isinstance(param_id, str) else bytes(param_id).decode(errors="replace")
    return text.split("\x00", 1)[0]


def _ned_from_frd(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """``R`` with ``v_ned = R v_frd`` (aerospace Z-Y-X Euler angles)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])
