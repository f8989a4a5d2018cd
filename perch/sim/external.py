"""An external vehicle flies the scenario: ArduPilot SITL (or any MAVLink Copter) over
MAVLink, while perch simulates the ground robot and renders the camera.

``perch sim --vehicle external --connect URL`` (``docs/mavlink.md``) runs
:func:`run_external`: the vehicle is not perch's simulated multirotor but whatever
answers on ``URL`` (ArduPilot's ``sim_vehicle.py`` or the bare ``arducopter``
binary, MAVLink on ``tcp:127.0.0.1:5760``). perch

1. connects with :class:`~perch.autopilot.mavlink.MavlinkAutopilot` on the
   vehicle's clock (``clock="vehicle"``: ``time_boot_ms``), refuses a vehicle that
   is already in the air, and waits until it can arm (:func:`wait_until_armable`:
   ``SYS_STATUS`` pre-arm bit and a local position, reported as progress; SITL needs
   tens of seconds for GPS and EKF), not a fixed sleep;
2. ties the vehicle's local frame to the scenario's world (:class:`Anchor`): the
   vehicle's position when it is ready is where the scenario puts the vehicle at
   the start, its heading then is the scenario's start heading, and its ground is
   the platform's top (see "Placement");
3. runs the runner's loop (:class:`perch.sim.runner._Loop`, the same timeline,
   estimator timing model, controller and records as ``perch sim``) paced by the
   vehicle's clock: the robot is stepped, frames are captured, estimates delivered
   and the controller stepped at the physics-step times the vehicle's clock has
   passed, so SITL's ``--speedup`` speeds the whole run up and a slow perch falls
   behind (said as an event) rather than bending time;
4. renders each frame from the vehicle's reported pose at the capture time
   (``LOCAL_POSITION_NED`` position and heading interpolated,
   :meth:`~perch.autopilot.mavlink.MavlinkAutopilot.local_pose`; roll and pitch
   from :meth:`~perch.autopilot.mavlink.MavlinkAutopilot.attitude_at`, the very
   attitude the estimator is given), the flight loop
   (:class:`perch.flight.loop.FlightLoop`) commanding the vehicle with take-off
   and LAND on a worker thread, as ``perch fly`` does.

Placement
    SITL knows nothing of the robot. Its vehicle starts on its own ground, which
    perch takes to be the plane of the platform's top (``robot.config.platform_height_m``
    above perch's ground) everywhere: a scenario that starts landed on the
    platform starts exactly so, and the vehicle lands on the platform's height
    wherever it touches down (beside the platform too: then it counts as landed,
    not on the platform). A landed vehicle does not ride with the robot. A
    scenario that starts in the air (``vehicle.airborne``) is adapted: the vehicle
    is placed under the start point, and perch arms it and takes off to
    ``vehicle.height_m`` before the scenario's time starts.

Truth
    There is none: the log's ``true_*`` columns, the frames' ``true_*`` and every
    metric come from the vehicle's *reported* pose (the autopilot's EKF estimate),
    the pose the camera was rendered from (``metrics["pose_source"]`` says so).
    Touchdown is the first control step after flying at which the autopilot reports
    the vehicle landed, or, once a landing was commanded, its landing gear is 5 cm or
    less above the platform plane. Wind, if any, is SITL's own (the scenario's
    ``wind`` is not used); so are the vehicle's dynamics and attitude noise (of the
    scenario's ``vehicle.config`` only the physics step, with which the robot is
    stepped, and ``gear_height_m`` are used). The camera is rendered with the
    reported roll and pitch, the ones the estimator is given: SITL's attitude error is
    not in the images.

Times are the vehicle's boot clock (s) throughout: the scenario's ``at_s`` count
from the start of the run (``t0``, ``metrics["t0_s"]``), the log's ``t_s`` and the
MCAP log are on the vehicle's clock.
"""

from __future__ import annotations

import bisect
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from perch.autopilot.base import AutopilotError
from perch.autopilot.mavlink import (
    AutopilotEvent,
    CommandRefused,
    EventKind,
    LinkLost,
    LocalPose,
    MavlinkAutopilot,
    MavlinkConfig,
    mavlink,
)
from perch.camera import CameraModel
from perch.checks import positive
from perch.flight.loop import FlightLoop
from perch.flight.record import FlightRecorder
from perch.geometry import pattern_yaw_from_robot_heading, rotate_planar_inverse, wrap_angle
from perch.messages import RelativePose, VehicleStatus
from perch.mission.types import ControllerOutput
from perch.pattern import PAPER_PATTERN, Pattern
from perch.sim.metrics import SimMetrics
from perch.sim.robot import Robot
from perch.sim.runner import (
    _EPS_S,
    FRAME_COLUMNS,
    LOG_COLUMNS,
    FrameRecord,
    SimResult,
    Table,
    _Loop,
    _T_w_b,
    compute_metrics,
    image_motion_px,
)
from perch.sim.scenario import Scenario, Trigger

__all__ = [
    "EXTERNAL_MAVLINK_CONFIG",
    "Anchor",
    "ExternalConfig",
    "ExternalVehicleError",
    "WorldPose",
    "anchor_for",
    "run_external",
    "wait_until_armable",
    "world_pose",
]

#: The adapter's settings for an external vehicle: its clock, telemetry at 50 Hz (SITL
#: streams ATTITUDE and LOCAL_POSITION_NED that fast on request), 5 s of attitude history
#: (perch may fall behind a sped-up SITL for a while), SITL-friendly timeouts.
EXTERNAL_MAVLINK_CONFIG = MavlinkConfig(
    clock="vehicle", connect_timeout_s=30.0, link_timeout_s=5.0, command_timeout_s=1.5,
    attitude_rate_hz=50.0, position_rate_hz=50.0, state_rate_hz=10.0, history_s=5.0,
    arm_timeout_s=60.0, takeoff_timeout_s=90.0)
#: Height above the platform plane (m) at or below which the vehicle has touched down.
_CONTACT_M = 0.05
#: Reported poses kept for interpolation (vehicle s).
_POSE_HISTORY_S = 5.0
#: Longest extrapolation of the newest pose along its velocity (s).
_MAX_EXTRAPOLATION_S = 0.2


class ExternalVehicleError(AutopilotError):
    """The external vehicle cannot fly the scenario (in the air already, never ready to
    arm, its clock stopped); the message says which and what to do."""


@dataclass(frozen=True)
class ExternalConfig:
    """How :func:`run_external` waits for and paces by the external vehicle.

    armable_timeout_s : wall seconds to wait for the vehicle to be ready to arm.
    progress_every_s : wall seconds between repeated progress messages while waiting.
    sys_status_rate_hz : rate of ``SYS_STATUS`` requested (the pre-arm bit).
    sys_status_grace_s : wall seconds without any ``SYS_STATUS`` after which perch goes
        on with a local position alone (arming is then retried until accepted).
    stall_timeout_s : wall seconds the vehicle's clock may stand still in the run.
    lag_warning_s : perch behind the vehicle's clock by more than this (vehicle s) is
        said once as an event (a sped-up SITL faster than perch can render and estimate).
    """

    armable_timeout_s: float = 180.0
    progress_every_s: float = 5.0
    sys_status_rate_hz: float = 2.0
    sys_status_grace_s: float = 10.0
    stall_timeout_s: float = 10.0
    lag_warning_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("armable_timeout_s", "progress_every_s", "sys_status_rate_hz",
                     "sys_status_grace_s", "stall_timeout_s", "lag_warning_s"):
            positive(f"ExternalConfig.{name}", getattr(self, name))


# --------------------------------------------------------------------------- placement


@dataclass(frozen=True)
class Anchor:
    """The vehicle's local ENU frame (relative to its EKF origin) placed in the world ``w``.

    local_m : the vehicle's local position (east, north, up; m) that maps to ``home_w_m``.
    home_w_m : where that is in ``w`` (x, y, z; m); z = the platform's top height plus
        the scenario's ``gear_height_m`` (a landed vehicle's body origin, as in perch's
        simulator; ArduPilot's EKF origin is the body at rest on the ground).
    rotation_rad : local ENU is turned by this about up (+ counter-clockwise) into ``w``.
    """

    local_m: tuple[float, float, float]
    home_w_m: tuple[float, float, float]
    rotation_rad: float


@dataclass(frozen=True)
class WorldPose:
    """The vehicle's reported pose in ``w`` (ENU, m, rad; velocity m/s, yaw rate rad/s +ccw)."""

    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    vx_m_s: float
    vy_m_s: float
    vz_m_s: float
    yaw_rate_rad_s: float


def anchor_for(scenario: Scenario, robot: Robot, pose: LocalPose) -> Anchor:
    """Place the vehicle, now at ``pose`` on its ground, where ``scenario`` starts it.

    Landed start: over the pattern origin, heading along the robot (as the built-in
    simulator's :class:`~perch.sim.world.World`). Airborne start: under the start point
    (``offset_x_m``, ``offset_y_m`` in the pattern frame), heading ``yaw_rad`` in p.
    Either way standing on the platform's top plane (see the module docstring).
    """
    v = scenario.vehicle
    if v.airborne:
        p = robot.T_w_p() @ np.array([v.offset_x_m, v.offset_y_m, 0.0, 1.0])
        x, y = float(p[0]), float(p[1])
        yaw_w = pattern_yaw_from_robot_heading(robot.heading_rad) + v.yaw_rad
    else:
        x, y, _ = robot.pattern_origin_w()
        yaw_w = robot.heading_rad
    return Anchor(local_m=(pose.x_e_m, pose.y_n_m, pose.z_u_m),
                  home_w_m=(x, y, robot.config.platform_height_m
                            + scenario.vehicle.config.gear_height_m),
                  rotation_rad=float(wrap_angle(yaw_w - pose.yaw_enu_rad)))


def world_pose(anchor: Anchor, pose: LocalPose) -> WorldPose:
    """``pose`` (vehicle local ENU) in ``w``: shifted by the anchor, turned by its rotation."""
    c, s = math.cos(anchor.rotation_rad), math.sin(anchor.rotation_rad)
    lx, ly, lz = anchor.local_m
    hx, hy, hz = anchor.home_w_m
    dx, dy = pose.x_e_m - lx, pose.y_n_m - ly
    return WorldPose(x_m=hx + c * dx - s * dy, y_m=hy + s * dx + c * dy,
                     z_m=hz + pose.z_u_m - lz,
                     yaw_rad=float(wrap_angle(pose.yaw_enu_rad + anchor.rotation_rad)),
                     vx_m_s=c * pose.vx_e_m_s - s * pose.vy_n_m_s,
                     vy_m_s=s * pose.vx_e_m_s + c * pose.vy_n_m_s, vz_m_s=pose.vz_u_m_s,
                     yaw_rate_rad_s=pose.yaw_rate_rad_s)


def _in_pattern(robot: Robot, p: WorldPose) -> RelativePose:
    """``T_p_s`` (the UAV in the pattern frame) from a world pose (both level)."""
    ox, oy, oz = robot.pattern_origin_w()
    yaw_p = pattern_yaw_from_robot_heading(robot.heading_rad)
    return RelativePose(*rotate_planar_inverse(p.x_m - ox, p.y_m - oy, yaw_p), p.z_m - oz,
                        float(wrap_angle(p.yaw_rad - yaw_p)))


# --------------------------------------------------------------------------- readiness


def _prearm_reason(events: list[AutopilotEvent]) -> str:
    for e in reversed(events):
        if e.kind is EventKind.STATUSTEXT and "prearm" in e.message.lower():
            return e.message
    return ""


def wait_until_armable(ap: MavlinkAutopilot, config: ExternalConfig | None = None,
                       on_progress: Callable[[str], None] | None = None,
                       events: list[AutopilotEvent] | None = None) -> float:
    """Wait until the vehicle can arm and fly GUIDED; returns the wall seconds waited.

    Ready = a local position (``LOCAL_POSITION_NED``: ArduPilot sends it once the EKF
    has an origin, i.e. GPS) and the ``SYS_STATUS`` pre-arm bit healthy
    (:attr:`~perch.autopilot.mavlink.MavlinkAutopilot.prearm_ok`, requested here at
    ``sys_status_rate_hz``); a vehicle that sends no ``SYS_STATUS`` within
    ``sys_status_grace_s`` is taken as ready with its position alone (arming is then
    retried). Progress goes to ``on_progress`` whenever what is awaited changes and every
    ``progress_every_s``, with the autopilot's last ``PreArm:`` text. The adapter's events
    drained meanwhile are appended to ``events``. Raises :class:`ExternalVehicleError`
    after ``armable_timeout_s``, :class:`~perch.autopilot.mavlink.LinkLost` on a dead link.
    """
    cfg = config if config is not None else ExternalConfig()
    say = on_progress if on_progress is not None else (lambda _text: None)
    seen: list[AutopilotEvent] = events if events is not None else []
    try:
        ap.set_message_interval(mavlink.MAVLINK_MSG_ID_SYS_STATUS, cfg.sys_status_rate_hz)
    except CommandRefused as exc:
        say(f"the vehicle does not stream SYS_STATUS ({exc}); waiting for its position only")
    start = time.monotonic()
    last_said, last_text = -math.inf, ""
    while True:
        seen.extend(ap.events())
        waited = time.monotonic() - start
        if not ap.link_ok:
            raise LinkLost("the link to the vehicle was lost while waiting for it to be "
                           "ready to arm")
        pending: list[str] = []
        if ap.local_pose() is None:
            pending.append("no local position yet (the EKF has no origin: GPS)")
        prearm = ap.prearm_ok
        if prearm is False:
            reason = _prearm_reason(seen)
            pending.append("pre-arm checks failing" + (f" ({reason})" if reason else ""))
        elif prearm is None and waited < cfg.sys_status_grace_s:
            pending.append("no SYS_STATUS yet")
        if not pending:
            if prearm is None:
                say("no SYS_STATUS from the vehicle: going on with its position; arming is "
                    "retried until accepted")
            say(f"the vehicle is ready to arm (waited {waited:.0f} s)")
            return waited
        text = "; ".join(pending)
        if text != last_text or time.monotonic() - last_said >= cfg.progress_every_s:
            say(f"waiting for the vehicle to be ready to arm ({waited:.0f} s of "
                f"{cfg.armable_timeout_s:g} s): {text}")
            last_said, last_text = time.monotonic(), text
        if waited > cfg.armable_timeout_s:
            raise ExternalVehicleError(
                f"the vehicle was not ready to arm within {cfg.armable_timeout_s:g} s "
                f"({text}); SITL needs GPS and EKF ('EKF3 IMU0 is using GPS'), check its "
                f"console")
        time.sleep(0.05)


# --------------------------------------------------------------------------- the loop


class _ExternalLoop(_Loop):
    """The runner's loop with the vehicle outside: robot, camera, estimator, controller
    and records as in ``perch sim``; the pose from the autopilot's telemetry."""

    def __init__(self, scenario: Scenario, seed: int, pattern: Pattern, camera: CameraModel,
                 render: bool, on_frame: Callable[[FrameRecord], None] | None,
                 recorder: FlightRecorder | None, ap: MavlinkAutopilot,
                 config: ExternalConfig) -> None:
        super().__init__(scenario, seed, pattern, camera, render, on_frame, recorder, "sim")
        self.ap = ap
        self.cfg = config
        #: The flight loop commands the external vehicle (take-off and LAND on a worker).
        self.flight = FlightLoop(self.controller, ap, self.estimator, background_commands=True,
                                 on_event=self._flight_event)
        self._t = 0.0
        self.t0_s = 0.0
        self.anchor: Anchor | None = None
        self._pose_t: list[float] = []
        self._poses: list[LocalPose] = []
        self.max_lag_s = 0.0
        self._lag_said = False
        #: (t_s, UAV in p, descent speed m/s, over the platform) at touchdown.
        self.touchdown: tuple[float, RelativePose, float, bool] | None = None
        self.loop_wall_s = 0.0
        self._gear_m = scenario.vehicle.config.gear_height_m

    # -- clock, placement ------------------------------------------------------------------------

    def now_s(self) -> float:
        return self._t

    def climbed(self) -> bool:
        return self.ap.in_control and self.flight.pending == ""

    def begin(self, t0_s: float, anchor: Anchor) -> None:
        """Start the scenario's time at ``t0_s`` (vehicle clock): the robot there, the
        timeline's ``at_s`` counted from it."""
        rs = self.scenario.robot
        self._t = self.t0_s = t0_s
        self.anchor = anchor
        self.world.robot = Robot(rs.config, self.dt_s,
                                 rs.segments if self._robot_started else (), rs.x_m, rs.y_m,
                                 rs.heading_rad, t_s=t0_s)
        sc = self.scenario

        def shift(trigger: Trigger) -> Trigger:
            return trigger if trigger.at_s is None else replace(trigger,
                                                                at_s=trigger.at_s + t0_s)

        self.scenario = replace(sc, timeline=tuple(replace(e, trigger=shift(e.trigger))
                                                   for e in sc.timeline),
                                end=None if sc.end is None else shift(sc.end))
        if self.window_start is not None:
            self.window_start = t0_s
        self.last_fired_t = t0_s

    # -- the reported pose -----------------------------------------------------------------------

    def poll_pose(self) -> None:
        pose = self.ap.local_pose()
        if pose is None or (self._pose_t and pose.t_s <= self._pose_t[-1]):
            return
        self._pose_t.append(pose.t_s)
        self._poses.append(pose)
        if self._pose_t[0] < pose.t_s - _POSE_HISTORY_S - 1.0:  # trim in batches
            k = bisect.bisect_left(self._pose_t, pose.t_s - _POSE_HISTORY_S)
            del self._pose_t[:k]
            del self._poses[:k]

    def pose_at(self, t_s: float) -> WorldPose:
        """The reported pose in ``w`` at ``t_s``: linear between the samples around it,
        the newest extrapolated along its velocity (at most 0.2 s), the oldest held."""
        assert self.anchor is not None and self._poses
        times, poses = self._pose_t, self._poses
        i = bisect.bisect_left(times, t_s)
        if i >= len(times):
            p = poses[-1]
            dt = min(t_s - p.t_s, _MAX_EXTRAPOLATION_S)
            p = replace(p, x_e_m=p.x_e_m + dt * p.vx_e_m_s, y_n_m=p.y_n_m + dt * p.vy_n_m_s,
                        z_u_m=p.z_u_m + dt * p.vz_u_m_s,
                        yaw_enu_rad=p.yaw_enu_rad + dt * p.yaw_rate_rad_s)
        elif i == 0 or times[i] - t_s <= 1e-9:
            p = poses[i]
        else:
            a, b = poses[i - 1], poses[i]
            u = (t_s - a.t_s) / (b.t_s - a.t_s)
            p = replace(b, x_e_m=a.x_e_m + u * (b.x_e_m - a.x_e_m),
                        y_n_m=a.y_n_m + u * (b.y_n_m - a.y_n_m),
                        z_u_m=a.z_u_m + u * (b.z_u_m - a.z_u_m),
                        yaw_enu_rad=a.yaw_enu_rad + u * float(wrap_angle(
                            b.yaw_enu_rad - a.yaw_enu_rad)))
        return world_pose(self.anchor, p)

    def _T_w_b_at(self, t_s: float) -> tuple[NDArray[np.float64], WorldPose]:
        pose = self.pose_at(t_s)
        att = self.ap.attitude_at(t_s) or self.ap.latest_attitude()
        roll, pitch = (att.roll_rad, att.pitch_rad) if att is not None else (0.0, 0.0)
        return _T_w_b(pose.yaw_rad, pitch, roll, (pose.x_m, pose.y_m, pose.z_m)), pose

    # -- camera ----------------------------------------------------------------------------------

    def camera_pose(self, t: float) -> tuple[NDArray[np.float64], RelativePose]:
        """Frames are rendered from the reported pose at ``t`` (and scored against it)."""
        T_w_b, pose = self._T_w_b_at(t)
        return T_w_b, _in_pattern(self.world.robot, pose)

    def blur_px(self, t: float, T_w_b: NDArray[np.float64], T_w_p: NDArray[np.float64],
                exposure_s: float) -> tuple[float, float]:
        """Image motion (px) over the exposure of the pattern centre (or the ground under
        the camera), from the reported poses at ``t - exposure`` and ``t``."""
        T_w_b_then, _ = self._T_w_b_at(t - exposure_s)
        return image_motion_px(self.camera, self.world.robot, T_w_b, T_w_b_then, T_w_p,
                               exposure_s)

    # -- records ---------------------------------------------------------------------------------

    def record(self, t: float, out: ControllerOutput, status: VehicleStatus) -> None:
        pose = self.pose_at(t)
        robot = self.world.robot
        truth = _in_pattern(robot, pose)
        height = pose.z_m - robot.config.platform_height_m - self._gear_m
        down = not status.in_air or (height <= _CONTACT_M and self.land_command_t is not None)
        if self.touchdown is None and self.flown and down:
            recent = [p.vz_u_m_s for p in self._poses if t - 0.3 <= p.t_s <= t]
            descent = max(0.0, -min(recent)) if recent else max(0.0, -pose.vz_m_s)
            self.touchdown = (t, truth, descent, robot.platform_contains(pose.x_m, pose.y_m))
            self.event("world", f"touchdown at {truth.x_m:+.3f}, {truth.y_m:+.3f} m from the "
                                f"pattern origin (the autopilot's estimate), "
                                f"{'on' if self.touchdown[3] else 'off'} the platform")
        att = status.attitude
        self.append_row(t, out, status, truth, self.ap.mode,
                        (pose.x_m, pose.y_m, pose.z_m, pose.yaw_rad, pose.vx_m_s, pose.vy_m_s,
                         pose.vz_m_s, None if att is None else att.roll_rad,
                         None if att is None else att.pitch_rad),
                        (None, None, None))

    # -- run -------------------------------------------------------------------------------------

    def run(self, progress: bool) -> tuple[float, bool]:
        """Run to the end on the vehicle's clock; returns (vehicle time, ended by the
        scenario's end trigger)."""
        from tqdm import tqdm

        ap, hz, dt = self.ap, self.physics_hz, self.dt_s
        n0 = round(self.t0_s * hz)
        n_max = n0 + round(self.scenario.duration_s * hz)
        bar = tqdm(total=round(self.scenario.duration_s), unit="vehicle s",
                   disable=not progress, leave=False, desc=self.scenario.name,
                   dynamic_ncols=True)
        shown, ended, n = 0, False, n0
        wall0 = time.monotonic()
        clock_seen, clock_wall = ap.time_s(), wall0
        try:
            self.poll_pose()
            self.control(self._t)
            while n < n_max:
                vehicle_t = ap.time_s()
                wall = time.monotonic()
                if vehicle_t > clock_seen:
                    clock_seen, clock_wall = vehicle_t, wall
                if (n + 1) * dt > vehicle_t + _EPS_S:  # the vehicle is not there yet
                    if not ap.link_ok:
                        self.event("world", "the link to the vehicle is lost: the run ends")
                        break
                    if wall - clock_wall > self.cfg.stall_timeout_s:
                        self.event("world", f"the vehicle's clock stood still for "
                                            f"{self.cfg.stall_timeout_s:g} s: the run ends")
                        break
                    time.sleep(0.001)
                    continue
                n += 1
                t = n * dt
                self._t = t
                lag = vehicle_t - t
                self.max_lag_s = max(self.max_lag_s, lag)
                if lag > self.cfg.lag_warning_s and not self._lag_said:
                    self._lag_said = True
                    self.event("world", f"perch is {lag:.1f} s behind the vehicle's clock "
                                        f"(rendering and estimating slower than the vehicle "
                                        f"runs; lower SITL's --speedup)")
                self.world.robot.step()
                if n % self.camera_steps == 0:
                    self.poll_pose()
                    self.capture(t)
                if self.jobs and self.jobs[0][0] <= t + _EPS_S:
                    self.deliver(t)
                if n % self.control_steps == 0:
                    self.poll_pose()
                    self.control(t)
                    if self.finished(t, self.flight.status()):
                        ended = True
                        break
                elapsed = int(t - self.t0_s)
                if progress and elapsed > shown:
                    bar.update(elapsed - shown)
                    shown = elapsed
        finally:
            bar.close()
            self.loop_wall_s = time.monotonic() - wall0
        if self.window_open:
            self.window_end = self._t
        return self._t, ended


def _metrics(loop: _ExternalLoop, sim_time_s: float, wall_time_s: float, log: Table,
             frames: Table) -> SimMetrics:
    """The runner's metrics, the touchdown ones from the reported pose (see the module doc)."""
    td = loop.touchdown
    m = compute_metrics(loop, sim_time_s, wall_time_s, log, frames,
                        touchdown_t_s=None if td is None else td[0])
    landed = td is not None
    yaw_error = None
    if td is not None and loop.landing_yaw is not None:
        yaw_error = abs(float(wrap_angle(td[1].yaw_rad - loop.landing_yaw)))
    time_to_land = None
    if td is not None and loop.land_command_t is not None and td[0] >= loop.land_command_t:
        time_to_land = float(td[0] - loop.land_command_t)
    return m.replace(
        landed=landed,
        landed_on_platform=bool(td is not None and td[3]),
        touchdown_error_m=None if td is None else float(math.hypot(td[1].x_m, td[1].y_m)),
        touchdown_yaw_error_rad=yaw_error,
        touchdown_vertical_speed_m_s=None if td is None else float(td[2]),
        time_to_land_s=time_to_land,
        extra={
            "vehicle": "external",
            "connect": loop.ap.url,
            "pose_source": "the autopilot's estimate (LOCAL_POSITION_NED + ATTITUDE), "
                           "not ground truth",
            "t0_s": float(loop.t0_s),
            "max_lag_s": float(loop.max_lag_s),
            "loop_wall_time_s": float(loop.loop_wall_s),
        })


# --------------------------------------------------------------------------- entry point


def run_external(scenario: Scenario, url: str, seed: int | None = None, *,
                 progress: bool = False,
                 on_frame: Callable[[FrameRecord], None] | None = None,
                 recorder: FlightRecorder | None = None, camera: CameraModel | None = None,
                 pattern: Pattern = PAPER_PATTERN, render: bool = True,
                 config: ExternalConfig | None = None,
                 mavlink_config: MavlinkConfig = EXTERNAL_MAVLINK_CONFIG,
                 on_progress: Callable[[str], None] | None = None) -> SimResult:
    """Fly ``scenario`` with the vehicle on ``url`` (ArduPilot SITL: ``tcp:127.0.0.1:5760``)
    and return the labelled result, as :func:`perch.sim.runner.run_scenario` does.

    seed : seeds the camera noise, the ground texture (default: the scenario's).
    progress : a tqdm progress bar (vehicle seconds) on stderr.
    on_frame, recorder, camera, pattern, render : as :func:`~perch.sim.runner.run_scenario`.
    config : waiting and pacing (:class:`ExternalConfig`).
    mavlink_config : the adapter's (``clock`` must be ``"vehicle"``).
    on_progress : called with each progress message (connecting, waiting to arm, the
        take-off of an airborne start, the end).

    Raises :class:`~perch.autopilot.base.AutopilotError` (no vehicle, an unsupported one,
    a lost link) and :class:`ExternalVehicleError` (already in the air, never ready).
    The vehicle is left holding (then LOITER) if the run ends with it in the air.
    """
    if mavlink_config.clock != "vehicle":
        raise ValueError(f"run_external paces by the vehicle's clock: MavlinkConfig.clock "
                         f"must be 'vehicle', got {mavlink_config.clock!r}")
    cfg = config if config is not None else ExternalConfig()
    say = on_progress if on_progress is not None else (lambda _text: None)
    seed = scenario.seed if seed is None else int(seed)
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed!r}")
    camera = camera if camera is not None else CameraModel.paper_default()
    wall0 = time.perf_counter()
    say(f"connecting to {url} ...")
    ap = MavlinkAutopilot(url, mavlink_config)
    loop: _ExternalLoop | None = None
    early: list[AutopilotEvent] = []
    try:
        status = ap.status()
        if status.in_air:
            raise ExternalVehicleError(
                f"the vehicle on {url} is already in the air: perch starts a scenario from "
                f"the ground (land and disarm it, or restart SITL)")
        say(f"connected: {ap.kind.value if ap.kind else '?'} in {ap.mode}")
        wait_until_armable(ap, cfg, say, early)
        loop = _ExternalLoop(scenario, seed, pattern, camera, render, on_frame, recorder, ap,
                             cfg)
        pose = ap.local_pose()
        assert pose is not None  # wait_until_armable saw one
        anchor = anchor_for(scenario, loop.world.robot, pose)
        if scenario.vehicle.airborne:
            # The scenario's height is the body's above the pattern; SITL's take-off
            # altitude is above its EKF origin, the body standing on the platform plane.
            height = max(scenario.vehicle.height_m - scenario.vehicle.config.gear_height_m,
                         0.3)
            say(f"the scenario starts in the air: arming and taking off to "
                f"{scenario.vehicle.height_m:g} m above the pattern first")
            ap.arm_and_takeoff(height)
        early.extend(ap.events())
        t0 = math.ceil(ap.time_s() * loop.physics_hz) / loop.physics_hz
        loop.begin(t0, anchor)
        for e in early:
            kind = e.kind.value
            loop.event("autopilot", f"{kind}: {e.message}")
        loop.setup_time_s = time.perf_counter() - wall0
        say(f"flying {scenario.name} from vehicle time {t0:.1f} s")
        sim_end, ended = loop.run(progress)
    finally:
        if loop is not None:
            done = loop.flight.shutdown(loop.now_s())
            if done == "hold":
                try:
                    ap.release("LOITER")
                    loop.event("autopilot", "left in LOITER")
                except (AutopilotError, ValueError) as exc:
                    loop.event("autopilot", f"LOITER refused ({exc}); the vehicle holds in "
                                            f"GUIDED until GUID_TIMEOUT, then stops")
        ap.close()
    assert loop is not None  # otherwise the exception above propagates
    wall = time.perf_counter() - wall0
    log = Table.from_rows(LOG_COLUMNS, loop.rows)
    frames = Table.from_rows(FRAME_COLUMNS, loop.frame_rows)
    if not len(frames):
        frames = Table({name: np.zeros(0) for name in FRAME_COLUMNS})
    metrics = _metrics(loop, sim_end - loop.t0_s, wall, log, frames)
    if not ended and scenario.end is not None:
        loop.event("world", f"the scenario's end condition did not hold by duration_s = "
                            f"{scenario.duration_s:g} s")
    timing = dict(loop.timing)
    timing["setup"] = loop.setup_time_s
    timing["other"] = wall - sum(timing.values())
    return SimResult(scenario=scenario, seed=seed, log=log, frames=frames,
                     events=tuple(loop.events), phases=tuple(loop.phases), metrics=metrics,
                     wall_time_s=wall, sim_time_s=sim_end - loop.t0_s,
                     landing_yaw_rad=loop.landing_yaw, extra={"timing_s": timing})

