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
3. runs the simulation loop every mode shares (:class:`perch.sim.loop.SimulationLoop`:
   the same timeline, estimator timing model, controller and records as ``perch sim``)
   with this module's :class:`ExternalVehicle` as its vehicle, paced by the
   vehicle's clock (:class:`perch.sim.clock.VehicleClock`): the robot is stepped,
   frames are captured, estimates delivered and the controller stepped at the
   physics-step times the vehicle's clock has passed, so SITL's ``--speedup``
   speeds the whole run up and a slow perch falls behind (said as an event)
   rather than bending time;
4. renders each frame from the vehicle's pose at the capture time (PX4 SIH: its ground
   truth; otherwise the reported pose: ``LOCAL_POSITION_NED`` position and heading
   interpolated, :meth:`~perch.autopilot.mavlink.MavlinkAutopilot.local_pose`, roll and
   pitch from :meth:`~perch.autopilot.mavlink.MavlinkAutopilot.attitude_at`, the very
   attitude the estimator is given; see "Truth"), the flight loop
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
    The pose the camera is rendered from, the touchdown and every metric (the log's
    ``true_*`` columns, the frames' ``true_*``) come from one pose source, named in
    ``metrics["pose_source"]``:

    - PX4 SITL (SIH): the simulator's own state, ``HIL_STATE_QUATERNION``
      (:mod:`perch.sim.sih_truth`, :func:`px4_ground_truth`), position and attitude:
      SIH's EKF strays from it by 0.37 m RMS, so rendering from the estimate made the
      run land in the estimate's frame and scored it against a wrong truth. The camera
      now sees the vehicle's attitude error as a real one would, and the touchdown is
      SIH's real contact. Without the stream (refused, or none within
      ``ExternalConfig.truth_timeout_s``) the estimate, said at the start.
    - ArduPilot SITL: the autopilot's reported pose (``LOCAL_POSITION_NED`` and
      ``ATTITUDE``, its EKF estimate), as before; the camera's roll and pitch are the
      estimator's, so SITL's attitude error is not in the images.

    perch's flight code (estimator, controller) reads only what a real vehicle sends
    (``ATTITUDE``, ``LOCAL_POSITION_NED``, ...), never the truth.
    Touchdown is the first control step after flying at which the autopilot reports
    the vehicle landed, or, once a landing was commanded, its landing gear is 5 cm or
    less above the platform plane (by the pose source). The vehicle's dynamics are its
    own (of the scenario's ``vehicle.config`` only the physics step, with which the
    robot is stepped, and ``gear_height_m`` are used).

Wind
    The scenario's ``wind`` reaches an ArduPilot SITL as its ``SIM_WIND_*`` parameters,
    set by ``PARAM_SET`` (and read back) before take-off, the direction turned into the
    vehicle's north by the anchor; gusts change ``SIM_WIND_SPD`` / ``SIM_WIND_DIR``
    while they blow (:mod:`perch.sim.sitl_wind`, which says what SITL models
    differently; each difference is an event). A vehicle without ``SIM_WIND_SPD`` is not
    a SITL: a windy scenario is refused there (:class:`ExternalVehicleError`) unless
    ``wind=False`` (``--external-wind off``), with which the vehicle flies in whatever
    wind it has. SITL keeps parameters in its eeprom: a calm scenario sets the wind to 0.

Guidance
    ``guidance="precland"`` (``--guidance precland``): perch follows with its own
    set-points and, for landing, sends ``LANDING_TARGET`` from its estimates and
    commands LAND; the autopilot lands itself (:mod:`perch.flight.precland`).
    ``PLND_ENABLED`` and ``PLND_TYPE`` must be 1 at the vehicle's boot; if not, perch sets
    them and refuses (restart SITL with them, e.g. in a second ``--defaults`` file).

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

from perch.autopilot.base import Autopilot, AutopilotError
from perch.autopilot.mavlink import (
    AutopilotEvent,
    AutopilotKind,
    CommandRefused,
    EventKind,
    LinkLost,
    LocalPose,
    MavlinkAutopilot,
    MavlinkConfig,
    mavlink,
    px4_mission_config,
)
from perch.camera import CameraModel
from perch.checks import positive
from perch.flight.precland import GUIDANCE, PrecisionLandingGuidance, check_precland_params
from perch.flight.record import FlightRecorder
from perch.geometry import pattern_yaw_from_robot_heading, rotate_planar_inverse, wrap_angle
from perch.messages import RelativePose, VehicleStatus
from perch.pattern import PAPER_PATTERN, Pattern
from perch.sim.clock import VehicleClock
from perch.sim.loop import RunSeeds, SimulationLoop, build_world
from perch.sim.multirotor import T_w_b_from_attitude
from perch.sim.pipeline import image_motion_px
from perch.sim.records import Touchdown, VehicleRow
from perch.sim.results import FrameRecord, SimResult
from perch.sim.robot import Robot
from perch.sim.scenario import Scenario
from perch.sim.sih_truth import GroundTruth
from perch.sim.sitl_wind import GustSchedule, sitl_wind_limits, sitl_wind_params
from perch.sim.wind import WindConfig
from perch.sim.world import World

__all__ = [
    "ESTIMATE_POSE_SOURCE",
    "EXTERNAL_MAVLINK_CONFIG",
    "TRUTH_POSE_SOURCE",
    "Anchor",
    "ExternalConfig",
    "ExternalVehicle",
    "ExternalVehicleError",
    "WorldPose",
    "anchor_for",
    "px4_ground_truth",
    "run_external",
    "send_sitl_wind",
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
#: Vehicle seconds without a ground-truth sample after which the run says so.
_TRUTH_STALE_S = 1.0
#: ``metrics["pose_source"]``: the run rendered from and scored against the estimate.
ESTIMATE_POSE_SOURCE = ("the autopilot's estimate (LOCAL_POSITION_NED + ATTITUDE), "
                        "not ground truth")
#: ``metrics["pose_source"]``: the run rendered from and scored against the simulator.
TRUTH_POSE_SOURCE = ("the simulator's ground truth (PX4 HIL_STATE_QUATERNION); the flight "
                     "code flew on the autopilot's estimate (LOCAL_POSITION_NED + ATTITUDE)")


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
    truth_timeout_s : wall seconds to wait for PX4's first ground-truth sample
        (``HIL_STATE_QUATERNION``) before going on with its estimate.
    """

    armable_timeout_s: float = 180.0
    progress_every_s: float = 5.0
    sys_status_rate_hz: float = 2.0
    sys_status_grace_s: float = 10.0
    stall_timeout_s: float = 10.0
    lag_warning_s: float = 1.0
    truth_timeout_s: float = 3.0

    def __post_init__(self) -> None:
        for name in ("armable_timeout_s", "progress_every_s", "sys_status_rate_hz",
                     "sys_status_grace_s", "stall_timeout_s", "lag_warning_s",
                     "truth_timeout_s"):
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


class ExternalVehicle:
    """The vehicle part (:class:`~perch.sim.vehicle.SimVehicle`) of an external vehicle:
    the flight loop commands ``ap`` (take-off and LAND on a worker); only the robot is
    simulated (stepped with the scenario's physics step); frames are rendered from, and
    scored against, the reported pose (see the module docstring).

    ap : the adapter connected to the vehicle (``clock="vehicle"``).
    world : its robot is stepped (its vehicle is not used).
    camera : the camera model (its mounting, for the motion blur).
    gear_height_m : the body origin's height above the landing gear (m).
    on_event : called with ``("world", text)`` at touchdown.
    truth : the simulator's ground truth (:class:`~perch.sim.sih_truth.GroundTruth`, PX4
        SIH) to render from and score against; None: the autopilot's estimate (``ap``).
    """

    background_commands = True

    def __init__(self, ap: MavlinkAutopilot, world: World, camera: CameraModel,
                 gear_height_m: float,
                 on_event: Callable[[str, str], None] | None = None,
                 truth: GroundTruth | None = None) -> None:
        self.ap = ap
        self.truth = truth
        #: Where the camera is and the vehicle touches down: the truth, else the estimate.
        self.source: GroundTruth | MavlinkAutopilot = truth if truth is not None else ap
        self.autopilot: Autopilot = ap
        self.world = world
        self.camera = camera
        self.on_event = on_event
        self.dt_s = world.dt_s
        self.t0_s = 0.0
        self.anchor: Anchor | None = None
        self._t = 0.0
        self._pose_t: list[float] = []
        self._poses: list[LocalPose] = []
        #: (t_s, UAV in p, descent speed m/s, over the platform) at touchdown.
        self.touchdown_at: tuple[float, RelativePose, float, bool] | None = None
        self._gear_m = gear_height_m
        #: SITL's wind during the scenario's gusts (set by run_external), or None.
        self.gusts: GustSchedule | None = None
        self._estimate_anchor: Anchor | None = None
        self._truth_stale = False
        self._est_t = -math.inf
        #: (horizontal m, height m, horizontal velocity m/s): estimate minus truth.
        self._est_err: list[tuple[float, float, float, float]] = []

    def begin(self, t0_s: float, anchor: Anchor,
              estimate_anchor: Anchor | None = None) -> None:
        """The run starts at ``t0_s`` (vehicle clock), the vehicle placed by ``anchor``;
        with a :attr:`truth`, ``estimate_anchor`` places the autopilot's estimate (where it
        stood at the same moment) to measure the estimate against the truth."""
        self._t = self.t0_s = t0_s
        self.anchor = anchor
        self._estimate_anchor = estimate_anchor

    def _check_truth_fresh(self) -> None:
        """Say it (once per gap) when the ground truth stops coming: the camera then holds
        the last true pose (extrapolated at most 0.2 s) instead of following the vehicle."""
        newest = self._pose_t[-1] if self._pose_t else self.t0_s
        stale = self.ap.time_s() - newest > _TRUTH_STALE_S
        if stale and not self._truth_stale and self.on_event is not None:
            self.on_event("world", f"no ground truth (HIL_STATE_QUATERNION) for more than "
                                   f"{_TRUTH_STALE_S:g} s: the camera holds its last pose")
        elif not stale and self._truth_stale and self.on_event is not None:
            self.on_event("world", "ground truth (HIL_STATE_QUATERNION) back")
        self._truth_stale = stale

    def _compare_estimate(self) -> None:
        """Accumulate the autopilot's estimate minus the truth, in the air (truth more than
        0.3 m above the platform plane), at the estimate's sample times."""
        if self._estimate_anchor is None or not self._poses:
            return
        est = self.ap.local_pose()
        if est is None or est.t_s <= self._est_t or est.t_s > self._pose_t[-1]:
            return
        self._est_t = est.t_s
        tr = self.pose_at(est.t_s)
        if tr.z_m - self.world.robot.config.platform_height_m - self._gear_m < 0.3:
            return
        e = world_pose(self._estimate_anchor, est)
        self._est_err.append((math.hypot(e.x_m - tr.x_m, e.y_m - tr.y_m), e.z_m - tr.z_m,
                              math.hypot(e.vx_m_s - tr.vx_m_s, e.vy_m_s - tr.vy_m_s),
                              e.vz_m_s - tr.vz_m_s))

    def estimate_vs_truth(self) -> dict[str, float | int | None]:
        """The autopilot's estimate against the truth in the air (metrics; all None
        without a truth): horizontal position error RMS and max (m), height error mean
        (m, + estimate above the truth), horizontal velocity error RMS (m/s), vertical
        velocity error mean and RMS (m/s, + the estimate climbing faster than the truth:
        PX4 then sinks under a zero set-point), samples."""
        err = self._est_err
        if self._estimate_anchor is None or not err:
            return {"estimate_vs_truth_xy_rms_m": None, "estimate_vs_truth_xy_max_m": None,
                    "estimate_vs_truth_z_mean_m": None,
                    "estimate_vs_truth_v_xy_rms_m_s": None,
                    "estimate_vs_truth_vz_mean_m_s": None,
                    "estimate_vs_truth_vz_rms_m_s": None, "estimate_vs_truth_samples": 0}
        a = np.asarray(err)
        return {"estimate_vs_truth_xy_rms_m": float(np.sqrt(np.mean(a[:, 0] ** 2))),
                "estimate_vs_truth_xy_max_m": float(a[:, 0].max()),
                "estimate_vs_truth_z_mean_m": float(a[:, 1].mean()),
                "estimate_vs_truth_v_xy_rms_m_s": float(np.sqrt(np.mean(a[:, 2] ** 2))),
                "estimate_vs_truth_vz_mean_m_s": float(a[:, 3].mean()),
                "estimate_vs_truth_vz_rms_m_s": float(np.sqrt(np.mean(a[:, 3] ** 2))),
                "estimate_vs_truth_samples": len(err)}

    # -- the SimVehicle part -----------------------------------------------------------------------

    def now_s(self) -> float:
        return self._t

    def start(self) -> None:
        pass

    def step(self, n: int) -> float:
        """Step the robot to ``n * dt`` (the clock waited for the vehicle to pass it) and
        keep the pose reported meanwhile."""
        self._t = n * self.dt_s
        self.world.robot.step()
        self.poll_pose()
        if self.truth is not None:
            self._compare_estimate()
            self._check_truth_fresh()
        if self.gusts is not None:
            values = self.gusts.due(self._t - self.t0_s)
            for name, value in (values or {}).items():
                self.ap.send_param(name, value)
        return self._t

    def sync(self) -> None:
        self.poll_pose()

    def climbed(self, pending: str) -> bool:
        return self.ap.in_control and pending == ""

    def close(self) -> None:
        pass  # run_external owns the adapter

    # -- the reported pose -----------------------------------------------------------------------

    def poll_pose(self) -> None:
        """Keep the newest pose of :attr:`source`, if new (5 s of history)."""
        pose = self.source.local_pose()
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
        att = self.source.attitude_at(t_s) or self.source.latest_attitude()
        roll, pitch = (att.roll_rad, att.pitch_rad) if att is not None else (0.0, 0.0)
        return T_w_b_from_attitude(pose.yaw_rad, pitch, roll,
                                   (pose.x_m, pose.y_m, pose.z_m)), pose

    # -- camera ----------------------------------------------------------------------------------

    def camera_pose(self, t_s: float) -> tuple[NDArray[np.float64], RelativePose]:
        """Frames are rendered from the reported pose at ``t_s`` (and scored against it)."""
        T_w_b, pose = self._T_w_b_at(t_s)
        return T_w_b, _in_pattern(self.world.robot, pose)

    def blur_px(self, t_s: float, T_w_b: NDArray[np.float64], T_w_p: NDArray[np.float64],
                exposure_s: float) -> tuple[float, float]:
        """Image motion (px) over the exposure of the pattern centre (or the ground under
        the camera), from the reported poses at ``t - exposure`` and ``t``."""
        T_w_b_then, _ = self._T_w_b_at(t_s - exposure_s)
        return image_motion_px(self.camera, self.world.robot, T_w_b, T_w_b_then, T_w_p,
                               exposure_s)

    # -- records ---------------------------------------------------------------------------------

    def log_state(self, t_s: float, status: VehicleStatus, *, landing: bool,
                  flown: bool) -> VehicleRow:
        """The reported pose's log columns (no wind); the touchdown is detected here."""
        t = t_s
        pose = self.pose_at(t)
        robot = self.world.robot
        truth = _in_pattern(robot, pose)
        height = pose.z_m - robot.config.platform_height_m - self._gear_m
        down = not status.in_air or (height <= _CONTACT_M and landing)
        if self.touchdown_at is None and flown and down:
            recent = [p.vz_u_m_s for p in self._poses if t - 0.3 <= p.t_s <= t]
            descent = max(0.0, -min(recent)) if recent else max(0.0, -pose.vz_m_s)
            self.touchdown_at = (t, truth, descent, robot.platform_contains(pose.x_m, pose.y_m))
            if self.on_event is not None:
                whose = ("the simulator's ground truth" if self.truth is not None
                         else "the autopilot's estimate")
                self.on_event("world", f"touchdown at {truth.x_m:+.3f}, {truth.y_m:+.3f} m "
                                       f"from the pattern origin ({whose}), "
                                       f"{'on' if self.touchdown_at[3] else 'off'} the platform")
        att = status.attitude
        if self.truth is not None:
            att = self.truth.attitude_at(t) or self.truth.latest_attitude()
        return VehicleRow(truth, self.ap.mode,
                          (pose.x_m, pose.y_m, pose.z_m, pose.yaw_rad, pose.vx_m_s, pose.vy_m_s,
                           pose.vz_m_s, None if att is None else att.roll_rad,
                           None if att is None else att.pitch_rad),
                          (None, None, None))

    def touchdown(self, landing_yaw_rad: float | None, flown: bool) -> Touchdown | None:
        """From the reported pose at the touchdown detected by :meth:`log_state`."""
        td = self.touchdown_at
        if td is None:
            return None
        yaw_error = None
        if landing_yaw_rad is not None:
            yaw_error = abs(float(wrap_angle(td[1].yaw_rad - landing_yaw_rad)))
        return Touchdown(t_s=td[0], on_platform=bool(td[3]),
                         error_m=float(math.hypot(td[1].x_m, td[1].y_m)),
                         yaw_error_rad=yaw_error, vertical_speed_m_s=float(td[2]))


# --------------------------------------------------------------------------- wind


def send_sitl_wind(ap: MavlinkAutopilot, wind: WindConfig, rotation_rad: float,
                   say: Callable[[str], None]) -> bool:
    """Set SITL's ``SIM_WIND_*`` to ``wind`` (:func:`perch.sim.sitl_wind.sitl_wind_params`),
    each read back; returns False for a vehicle without ``SIM_WIND_SPD`` (not a SITL)
    when ``wind`` is calm; raises :class:`ExternalVehicleError` for it when windy."""
    windy = wind.speed_m_s > 0 or wind.turbulence_std_m_s > 0 or bool(wind.gusts)
    try:
        ap.get_param("SIM_WIND_SPD")
    except AutopilotError:
        if windy:
            raise ExternalVehicleError(
                f"the scenario has wind ({wind.speed_m_s:g} m/s, turbulence "
                f"{wind.turbulence_std_m_s:g} m/s, {len(wind.gusts)} gust(s)) but the vehicle "
                f"has no SIM_WIND_SPD parameter: it is not an ArduPilot SITL, so perch cannot "
                f"make its wind; pass --external-wind off to fly in the vehicle's own wind"
            ) from None
        say("the vehicle has no SIM_WIND_* parameters (not an ArduPilot SITL); the "
            "scenario is calm: nothing to set")
        return False
    params = sitl_wind_params(wind, rotation_rad)
    for name, value in params.items():
        ap.set_param(name, value)
    say("SITL wind: " + ", ".join(f"{k}={v:g}" for k, v in params.items()))
    for text in sitl_wind_limits(wind):
        say(f"SITL wind: {text}")
    return True


# --------------------------------------------------------------------------- ground truth


def px4_ground_truth(ap: MavlinkAutopilot, mavlink_config: MavlinkConfig,
                     config: ExternalConfig, say: Callable[[str], None]) -> GroundTruth | None:
    """PX4 SITL's ground truth (``HIL_STATE_QUATERNION``, :mod:`perch.sim.sih_truth`) at the
    position rate, or None (said) when PX4 refuses the stream or sends none within
    ``config.truth_timeout_s`` (a real vehicle, a simulator without ground-truth topics):
    then the run renders from and scores against the estimate, as for ArduPilot."""
    truth = GroundTruth(ap, mavlink_config.history_s)
    try:
        truth.start(mavlink_config.position_rate_hz)
    except CommandRefused as exc:
        say(f"no ground truth from PX4 (HIL_STATE_QUATERNION refused: {exc}): the camera "
            f"and the touchdown use its estimate")
        return None
    if not truth.wait(config.truth_timeout_s):
        say(f"no ground truth from PX4 (no HIL_STATE_QUATERNION within "
            f"{config.truth_timeout_s:g} s: not a simulator?): the camera and the touchdown "
            f"use its estimate")
        return None
    say("ground truth: PX4's HIL_STATE_QUATERNION (the simulator's own state) places the "
        "camera and the touchdown; perch's flight code reads only ATTITUDE and "
        "LOCAL_POSITION_NED")
    return truth


# --------------------------------------------------------------------------- entry point


def run_external(scenario: Scenario, url: str, seed: int | None = None, *,
                 progress: bool = False,
                 on_frame: Callable[[FrameRecord], None] | None = None,
                 recorder: FlightRecorder | None = None, camera: CameraModel | None = None,
                 pattern: Pattern = PAPER_PATTERN, render: bool = True,
                 config: ExternalConfig | None = None,
                 mavlink_config: MavlinkConfig = EXTERNAL_MAVLINK_CONFIG,
                 on_progress: Callable[[str], None] | None = None,
                 guidance: str = "perch", wind: bool = True) -> SimResult:
    """Fly ``scenario`` with the vehicle on ``url`` (ArduPilot SITL: ``tcp:127.0.0.1:5760``)
    and return the labelled result, as :func:`perch.sim.runner.run_scenario` does.

    seed : seeds the camera noise, the ground texture (default: the scenario's).
    progress : a tqdm progress bar (vehicle seconds) on stderr.
    on_frame, recorder, camera, pattern, render : as :func:`~perch.sim.runner.run_scenario`.
    config : waiting and pacing (:class:`ExternalConfig`).
    mavlink_config : the adapter's (``clock`` must be ``"vehicle"``).
    on_progress : called with each progress message (connecting, waiting to arm, the
        take-off of an airborne start, the end).
    guidance : ``"perch"`` (perch lands with its own set-points) or ``"precland"``
        (the autopilot lands on perch's LANDING_TARGET; see the module docstring).
    wind : set the scenario's wind on a SITL (``SIM_WIND_*``); False leaves the
        vehicle's own.

    Raises :class:`~perch.autopilot.base.AutopilotError` (no vehicle, an unsupported one,
    a lost link) and :class:`ExternalVehicleError` (already in the air, never ready).
    The vehicle is left holding (then LOITER) if the run ends with it in the air.
    """
    if guidance not in GUIDANCE:
        raise ValueError(f"guidance must be one of {GUIDANCE}, got {guidance!r}")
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
    loop: SimulationLoop | None = None
    early: list[AutopilotEvent] = []
    try:
        status = ap.status()
        if status.in_air:
            raise ExternalVehicleError(
                f"the vehicle on {url} is already in the air: perch starts a scenario from "
                f"the ground (land and disarm it, or restart SITL)")
        say(f"connected: {ap.kind.value if ap.kind else '?'} in {ap.mode}")
        if guidance == "precland":
            say(f"precision landing: {check_precland_params(ap)}")
        wait_until_armable(ap, cfg, say, early)
        truth = None
        truth_notes: list[str] = []
        if ap.kind is AutopilotKind.PX4:  # PX4's land detector needs a commanded descent
            scenario = replace(scenario, mission=px4_mission_config(scenario.mission))
            truth = px4_ground_truth(ap, mavlink_config, cfg, truth_notes.append)
        world = build_world(scenario, RunSeeds.from_seed(seed))
        vehicle = ExternalVehicle(ap, world, camera, scenario.vehicle.config.gear_height_m,
                                  truth=truth)
        clock = VehicleClock(ap.time_s, lambda: ap.link_ok,
                             stall_timeout_s=cfg.stall_timeout_s,
                             lag_warning_s=cfg.lag_warning_s)
        loop = SimulationLoop(scenario, seed, world=world, vehicle=vehicle, clock=clock,
                              camera=camera, pattern=pattern, render=render,
                              on_frame=on_frame, flight_log=recorder)
        vehicle.on_event = clock.on_event = loop.event
        if guidance == "precland":
            loop.flight.controller = PrecisionLandingGuidance(loop.controller,
                                                              ap.send_landing_target)
        pose = vehicle.source.local_pose()
        assert pose is not None  # wait_until_armable saw one, px4_ground_truth too
        anchor = anchor_for(scenario, world.robot, pose)
        estimate_anchor = None  # the estimate placed as the truth is, to compare them
        if truth is not None:
            here = ap.local_pose()
            assert here is not None  # wait_until_armable saw one
            estimate_anchor = anchor_for(scenario, world.robot, here)
        wind_notes: list[str] = []
        if wind and send_sitl_wind(ap, scenario.wind, anchor.rotation_rad,
                                   wind_notes.append) and scenario.wind.gusts:
            vehicle.gusts = GustSchedule(scenario.wind, anchor.rotation_rad)
        for text in truth_notes + wind_notes:
            say(text)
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
        # The scenario's time starts at t0 (vehicle clock): the robot there, the
        # timeline's at_s counted from it.
        rs = scenario.robot
        world.robot = Robot(rs.config, world.dt_s,
                            () if scenario.starts_robot_on_timeline else rs.segments,
                            rs.x_m, rs.y_m, rs.heading_rad, t_s=t0)
        vehicle.begin(t0, anchor, estimate_anchor)
        loop.begin(t0)
        for e in early:
            kind = e.kind.value
            loop.event("autopilot", f"{kind}: {e.message}")
        for text in truth_notes + wind_notes:
            loop.event("world", text)
        if not wind:
            loop.event("world", "the scenario's wind is not sent (--external-wind off): "
                                "the vehicle flies in its own")
        loop.setup_time_s = time.perf_counter() - wall0
        say(f"flying {scenario.name} from vehicle time {t0:.1f} s")
        loop_wall0 = time.monotonic()
        try:
            ended = loop.run(progress=progress)
        finally:
            loop_wall_s = time.monotonic() - loop_wall0
        sim_end = loop.now_s()
    finally:
        if loop is not None:
            loop.close()  # the drawing thread (result() closes it too)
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
    return loop.result(scenario, ended, sim_end - t0, wall, metrics_extra={
        "vehicle": "external",
        "connect": ap.url,
        "pose_source": (TRUTH_POSE_SOURCE if vehicle.truth is not None
                        else ESTIMATE_POSE_SOURCE),
        "t0_s": float(t0),
        "max_lag_s": float(clock.max_lag_s),
        "loop_wall_time_s": float(loop_wall_s),
        **vehicle.estimate_vs_truth(),
        "guidance": guidance,
        "landing_targets_sent": (loop.flight.controller.targets_sent
                                 if isinstance(loop.flight.controller,
                                               PrecisionLandingGuidance) else 0),
    })
