"""The closed-loop simulator: a scenario flown by perch's own flight code.

One lockstep loop at the physics rate (default 240 Hz) steps the world (wind,
robot, vehicle), the autopilot's attitude stream, the camera, the modelled
companion computer and the high-level controller:

- **Camera** frames are captured every ``1 / camera.rate_hz`` (30 fps), but only
  the frames the estimator consumes are rendered (with sensor noise and the
  motion blur of the vehicle's and the robot's motion over the exposure).
- **Estimator**: busy ``1 / estimator.rate_hz`` per frame (14 Hz, the paper's
  Jetson Xavier NX), it takes the newest frame once free (a frame is consumed
  when the estimator is free before the next frame arrives); each estimate
  reaches the controller ``estimator.delay_s`` after processing started and
  carries its image's capture time. The attitude paired with an image is the
  autopilot's, interpolated at the capture time from the stream as it arrived
  (:meth:`perch.sim.autopilot.SimAutopilot.attitude_at`); without one the frame
  gives no estimate.
- **Controller**: :class:`perch.mission.controller.HighLevelController` steps at
  its control rate with the estimates that arrived since its last step and the
  :class:`~perch.messages.VehicleStatus`; its action goes to the
  :class:`~perch.sim.autopilot.SimAutopilot`. The scenario's timeline sends it
  commands, as a ground station would. Nothing of the world frame reaches it.
  The pairing of frames with the attitude, the controller step and the
  application of its action are :class:`perch.flight.loop.FlightLoop`'s, the
  very code ``perch fly`` runs on a real vehicle.

The same scenario and seed give the same run, bit for bit (every random thing
draws from generators spawned from the seed). :func:`run_scenario` returns a
:class:`SimResult`: the time series (``log``, one row per control step), the
estimator's frames (``frames``), the events and the metrics (``docs/simulator.md``).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import NDArray

from perch.autopilot.base import Autopilot
from perch.camera import CameraModel
from perch.flight.loop import FlightEvent, FlightLoop
from perch.flight.record import FlightRecorder
from perch.geometry import (
    invert_transform,
    pattern_yaw_from_robot_heading,
    rotate_planar_inverse,
    wrap_angle,
)
from perch.messages import Attitude, PoseEstimate, RelativePose, VehicleStatus, VelocitySetpoint
from perch.mission.commands import Command, GoTo, Land, TakeOff
from perch.mission.controller import HighLevelController
from perch.mission.types import Action as ControllerAction
from perch.mission.types import ControllerOutput
from perch.pattern import PAPER_PATTERN, Pattern
from perch.sim.autopilot import SimAutopilot
from perch.sim.ground import default_ground
from perch.sim.metrics import SimMetrics, landing_attempts, longest_gap_s
from perch.sim.multirotor import FlightMode
from perch.sim.render import Renderer
from perch.sim.robot import Robot
from perch.sim.scenario import (
    Action,
    Condition,
    Scenario,
    TimelineEntry,
    Trigger,
)
from perch.sim.wind import Wind
from perch.sim.world import World
from perch.vision import EstimatorConfig, FrameResult, PoseEstimator

if TYPE_CHECKING:
    from perch.sim.loopback import MavlinkLoopback

__all__ = [
    "AUTOPILOTS",
    "LOG_COLUMNS",
    "FrameRecord",
    "SimEvent",
    "SimResult",
    "Table",
    "run_scenario",
]

_EPS_S = 1e-9
#: The robot counts as moving above this speed (m/s) or yaw rate (rad/s).
_MOVING_M_S = 0.05
_MOVING_RAD_S = 0.02
#: The detection metrics start once the UAV is this high above the pattern (m).
_DETECTION_WINDOW_HEIGHT_M = 1.0


# --------------------------------------------------------------------------- results


class Table:
    """Named columns of equal length (NumPy arrays): ``table["t_s"]``, ``len(table)``.

    Numeric columns are float64 (NaN where a value does not exist), text
    columns are arrays of ``str`` objects. Column order is kept.
    """

    def __init__(self, columns: Mapping[str, NDArray[Any]]) -> None:
        lengths = {len(v) for v in columns.values()}
        if len(lengths) > 1:
            raise ValueError(f"columns differ in length: {sorted(lengths)}")
        self.columns: dict[str, NDArray[Any]] = dict(columns)

    @classmethod
    def from_rows(cls, names: tuple[str, ...], rows: list[tuple[Any, ...]]) -> Table:
        columns: dict[str, NDArray[Any]] = {}
        for i, name in enumerate(names):
            values = [row[i] for row in rows]
            if values and all(isinstance(v, str) for v in values):
                columns[name] = np.array(values, dtype=object)
            else:
                columns[name] = np.array([np.nan if v is None else float(v) for v in values],
                                         dtype=np.float64)
        return cls(columns)

    def __getitem__(self, name: str) -> NDArray[Any]:
        return self.columns[name]

    def __contains__(self, name: object) -> bool:
        return name in self.columns

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.columns)

    def equals(self, other: Table) -> bool:
        """Same columns and values (NaN equal to NaN)."""
        if self.names != other.names:
            return False
        for name, a in self.columns.items():
            b = other.columns[name]
            if a.dtype == object or b.dtype == object:
                if a.shape != b.shape or not all(x == y for x, y in zip(a, b, strict=True)):
                    return False
            elif not np.array_equal(a, b, equal_nan=True):
                return False
        return True


@dataclass(frozen=True)
class SimEvent:
    """Something that happened: ``source`` is ``timeline``, ``controller``,
    ``autopilot`` or ``world``."""

    t_s: float
    source: str
    text: str


@dataclass(frozen=True)
class Phase:
    """A fired timeline entry: its time, label and description (figure marks)."""

    t_s: float
    label: str
    text: str


@dataclass(frozen=True)
class FrameRecord:
    """One frame the estimator consumed, as handed to ``on_frame``.

    image : the rendered gray image (H, W) uint8 (what the estimator saw).
    attitude : the attitude paired with it (None: missing, no estimate).
    t_capture_s, t_delivered_s : capture time and time the estimate reached the
        controller.
    truth : true ``T_p_s`` (UAV in the pattern frame) at the capture time.
    state : the controller's state when the frame was delivered.
    """

    t_capture_s: float
    t_delivered_s: float
    image: NDArray[np.uint8]
    result: FrameResult | None
    attitude: Attitude | None
    truth: RelativePose
    state: str
    camera: CameraModel


@dataclass(frozen=True)
class SimResult:
    """Everything a run produced (columns documented in ``docs/simulator.md``)."""

    scenario: Scenario
    seed: int
    log: Table
    frames: Table
    events: tuple[SimEvent, ...]
    phases: tuple[Phase, ...]
    metrics: SimMetrics
    wall_time_s: float
    sim_time_s: float
    landing_yaw_rad: float | None = None
    #: ``timing_s``: wall-clock seconds by part (setup, render, estimator, controller, other).
    extra: dict[str, Any] = field(default_factory=dict)


#: What flies the scenario's vehicle: the simulator's adapter, or MAVLink on loopback.
AUTOPILOTS = ("sim", "mavlink")

#: Columns of :attr:`SimResult.log` (one row per control step), in order.
LOG_COLUMNS: tuple[str, ...] = (
    "t_s", "phase", "mode", "state", "action", "flight_mode",
    "sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s", "sp_wz_rad_s",
    "cmd_x_m", "cmd_y_m", "cmd_z_m", "cmd_yaw_rad",
    "true_x_m", "true_y_m", "true_z_m", "true_yaw_rad",
    "est_t_s", "est_x_m", "est_y_m", "est_z_m", "est_yaw_rad", "est_age_s",
    "uav_x_w_m", "uav_y_w_m", "uav_z_w_m", "uav_yaw_w_rad",
    "uav_vx_w_m_s", "uav_vy_w_m_s", "uav_vz_w_m_s",
    "roll_rad", "pitch_rad", "altitude_m",
    "robot_x_w_m", "robot_y_w_m", "robot_heading_w_rad", "robot_speed_m_s",
    "robot_yaw_rate_rad_s",
    "wind_x_w_m_s", "wind_y_w_m_s", "wind_z_w_m_s",
    "following",
)

#: Columns of :attr:`SimResult.frames` (one row per consumed frame), in order.
FRAME_COLUMNS: tuple[str, ...] = (
    "t_capture_s", "t_delivered_s", "detected", "n_markers", "marker_ids",
    "est_x_m", "est_y_m", "est_z_m", "est_yaw_rad",
    "true_x_m", "true_y_m", "true_z_m", "true_yaw_rad",
    "reprojection_error_px", "blur_px", "attitude_missing", "in_window",
)


# --------------------------------------------------------------------------- controller


def _make_controller(scenario: Scenario) -> HighLevelController:
    """The high-level controller configured by the scenario (``mission`` and ``control``)."""
    return HighLevelController(scenario.mission, control=scenario.control)


# --------------------------------------------------------------------------- the loop


def _uav_in_pattern(world: World) -> RelativePose:
    """True ``T_p_s`` from the world poses (both level: a planar transform), as
    :meth:`World.uav_in_pattern` but with plain floats (it runs every step)."""
    ox, oy, oz = world.robot.pattern_origin_w()
    yaw_p = pattern_yaw_from_robot_heading(world.robot.heading_rad)
    x, y, z = world.vehicle.position_w
    return RelativePose(*rotate_planar_inverse(x - ox, y - oy, yaw_p), z - oz,
                        float(wrap_angle(world.vehicle.yaw_rad - yaw_p)))


def _T_w_b(yaw_rad: float, pitch_rad: float, roll_rad: float,
           position_w: tuple[float, float, float] | NDArray[np.float64]) -> NDArray[np.float64]:
    """Body pose in w: ``Rz(yaw) Ry(pitch) Rx(roll)`` (``Attitude`` convention), 4x4,
    with plain floats (as :meth:`Multirotor.T_w_b`, which builds it through SciPy)."""
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr, position_w[0]],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr, position_w[1]],
        [-sp, cp * sr, cp * cr, position_w[2]],
        [0.0, 0.0, 0.0, 1.0]])


def _T_w_p(robot: Robot) -> NDArray[np.float64]:
    """Pattern pose in w (as :meth:`Robot.T_w_p`), with plain floats."""
    yaw = pattern_yaw_from_robot_heading(robot.heading_rad)
    c, s = math.cos(yaw), math.sin(yaw)
    x, y, z = robot.pattern_origin_w()
    return np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z], [0.0, 0.0, 0.0, 1.0]])


def _project_w(camera: CameraModel, T_w_c: NDArray[np.float64],
               point_w: NDArray[np.float64]) -> NDArray[np.float64] | None:
    T_c_w = invert_transform(T_w_c)
    p_c = T_c_w[:3, :3] @ point_w + T_c_w[:3, 3]
    if p_c[2] <= 0.05:
        return None
    K = camera.camera_matrix
    return np.array([K[0, 0] * p_c[0] / p_c[2] + K[0, 2], K[1, 1] * p_c[1] / p_c[2] + K[1, 2]])


def _ground_under(T_w_c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Where the optical axis meets the ground (or a point 5 m along it)."""
    origin, axis = T_w_c[:3, 3], T_w_c[:3, 2]
    distance = origin[2] / -axis[2] if axis[2] < -0.1 else 5.0
    return np.asarray(origin + min(distance, 50.0) * axis)


def image_motion_px(camera: CameraModel, robot: Robot, T_w_b: NDArray[np.float64],
                    T_w_b_then: NDArray[np.float64], T_w_p: NDArray[np.float64],
                    exposure_s: float) -> tuple[float, float]:
    """Image motion (px) over an exposure, for the motion blur.

    The motion of the pattern centre (moving with the robot) between the body
    poses ``T_w_b_then`` (exposure start) and ``T_w_b`` (its end); of the ground
    under the camera when the pattern is out of view. (0, 0) if not projectable.
    """
    T_b_c = camera.T_b_c
    T_w_c, T_w_c_then = T_w_b @ T_b_c, T_w_b_then @ T_b_c
    point = T_w_p[:3, 3]
    now = _project_w(camera, T_w_c, point)
    if now is not None and 0 <= now[0] < camera.width_px and 0 <= now[1] < camera.height_px:
        vx, vy = robot.point_velocity_w(float(point[0]), float(point[1]))
        point_then = point - exposure_s * np.array([vx, vy, 0.0])
    else:
        point = _ground_under(T_w_c)
        now = _project_w(camera, T_w_c, point)
        point_then = point
    then = _project_w(camera, T_w_c_then, point_then)
    if now is None or then is None:
        return (0.0, 0.0)
    d = now - then
    return (float(d[0]), float(d[1]))


class _NoiseBank:
    """Additive Gaussian sensor noise, fast: a few pre-drawn noise fields a little larger
    than the image, of which each frame takes one at a random shift (two saturating
    8-bit OpenCV operations per frame instead of drawing 400 000 normals). Fields and
    shifts come from ``rng``, so runs stay deterministic; frames are independent as far
    as a detector can tell.

    The noise is kept rounded to whole gray levels and split into its positive and
    negative parts (at most one of them is non-zero at a pixel), so that
    ``image + positive - negative`` with OpenCV's saturation is exactly the rounded,
    saturated ``image + noise``.

    sigma : standard deviation, gray levels; the result saturates at 0 and 255.
    """

    def __init__(self, sigma: float, height_px: int, width_px: int,
                 rng: np.random.Generator, fields: int = 4, margin_px: int = 64) -> None:
        self.shape = (height_px, width_px)
        self.margin = margin_px
        noise = np.rint(rng.standard_normal((fields, height_px + margin_px,
                                             width_px + margin_px)) * sigma)
        noise = np.clip(noise, -255, 255)
        self.positive = np.maximum(noise, 0).astype(np.uint8)
        self.negative = np.maximum(-noise, 0).astype(np.uint8)

    def add(self, image: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
        k, dy, dx = (int(v) for v in rng.integers(0, (len(self.positive), self.margin,
                                                      self.margin)))
        h, w = self.shape
        brighter = cv2.add(image, self.positive[k, dy:dy + h, dx:dx + w])
        return np.asarray(cv2.subtract(brighter, self.negative[k, dy:dy + h, dx:dx + w]),
                          dtype=np.uint8)


class _Loop:
    """The state of one run (private: :func:`run_scenario` is the interface)."""

    def __init__(self, scenario: Scenario, seed: int, pattern: Pattern,
                 camera: CameraModel, render: bool,
                 on_frame: Callable[[FrameRecord], None] | None,
                 recorder: FlightRecorder | None = None, autopilot: str = "sim") -> None:
        if autopilot not in AUTOPILOTS:
            raise ValueError(f"autopilot must be one of {AUTOPILOTS}, got {autopilot!r}")
        self.scenario = scenario
        self.recorder = recorder
        self.seed = seed
        self.camera = camera
        self.render = render
        self.on_frame = on_frame
        ss = np.random.SeedSequence(seed)
        wind_ss, vehicle_ss, image_ss, ground_ss = ss.spawn(4)
        sc = scenario
        vcfg = sc.vehicle.config
        dt = vcfg.dt_s
        self.dt_s = dt
        self.physics_hz = vcfg.physics_rate_hz
        rs = sc.robot
        self._robot_started = not sc.starts_robot_on_timeline
        robot = Robot(rs.config, dt, rs.segments if self._robot_started else (),
                      rs.x_m, rs.y_m, rs.heading_rad)
        wind = Wind(sc.wind, dt, np.random.default_rng(wind_ss))
        position_w: tuple[float, float, float] | None = None
        yaw_w: float | None = None
        if sc.vehicle.airborne:
            T_w_p = robot.T_w_p()
            v = sc.vehicle
            p = T_w_p @ np.array([v.offset_x_m, v.offset_y_m, v.height_m, 1.0])
            position_w = (float(p[0]), float(p[1]), float(p[2]))
            yaw_w = float(wrap_angle(pattern_yaw_from_robot_heading(robot.heading_rad) + v.yaw_rad))
        self.world = World(vcfg, robot, wind, np.random.default_rng(vehicle_ss),
                           vehicle_position_w=position_w, vehicle_yaw_rad=yaw_w,
                           airborne=sc.vehicle.airborne)
        #: The simulator's own adapter (what the flight loop commands with ``autopilot="sim"``).
        self.autopilot = SimAutopilot(self.world)
        #: ``autopilot="mavlink"``: the world behind a MAVLink endpoint, perch's MAVLink
        #: adapter connected to it on loopback, stepped in lockstep (perch.sim.loopback).
        self.link: MavlinkLoopback | None = None
        flight_autopilot: Autopilot = self.autopilot
        if autopilot == "mavlink":
            from perch.sim.loopback import MavlinkLoopback

            self.link = MavlinkLoopback(self.world)
            flight_autopilot = self.link.autopilot
        self.image_rng = np.random.default_rng(image_ss)
        self.noise = (_NoiseBank(sc.camera.noise_sigma, camera.height_px, camera.width_px,
                                 self.image_rng) if sc.camera.noise_sigma > 0 else None)
        ground_seed = (sc.camera.ground_seed if sc.camera.ground_seed is not None
                       else int(ground_ss.generate_state(1)[0] % (2**31)))
        self.renderer = Renderer(camera, pattern, default_ground(sc.camera.ground,
                                                                 ground_seed)) if render else None
        self.estimator = PoseEstimator(camera, pattern,
                                       EstimatorConfig(method=sc.estimator.method))  # type: ignore[arg-type]
        self.controller = _make_controller(sc)
        #: The onboard control step, shared with ``perch fly`` (perch.flight.loop).
        self.flight = FlightLoop(self.controller, flight_autopilot, self.estimator,
                                 background_commands=self.link is not None,
                                 on_event=self._flight_event)
        control_dt = sc.control.dt_s
        self.control_steps = self.world.steps_per(1.0 / control_dt, "control rate")
        self.camera_steps = self.world.steps_per(sc.camera.rate_hz, "camera.rate_hz")
        self.frame_period_s = 1.0 / sc.camera.rate_hz
        self.busy_s = 1.0 / sc.estimator.rate_hz
        # Estimator pipeline.
        self.est_free_t = -math.inf
        self.jobs: deque[tuple[float, float, NDArray[np.uint8], RelativePose, float]] = deque()
        self.mailbox: PoseEstimate | None = None
        self.newest: PoseEstimate | None = None
        # Timeline.
        self.next_entry = 0
        self.armed_at: float | None = None  # when the current entry's trigger first held
        self.retry_at: float | None = None  # when to resend the current entry's command
        self.refusals = 0  # how often the current entry's command was refused
        self.last_fired_t = 0.0
        self.phase = ""
        self.target: Command | None = None
        self.last_command: Command | None = None
        self.landing_yaw: float | None = None
        self.land_command_t: float | None = None
        self.reached_since: float | None = None
        self.flown = sc.vehicle.airborne
        self.end_armed_at: float | None = None
        #: The scenario's end condition held (the run ended by it).
        self.end_reached = False
        # Records.
        self.rows: list[tuple[Any, ...]] = []
        self.frame_rows: list[tuple[Any, ...]] = []
        self.events: list[SimEvent] = []
        self.phases: list[Phase] = []
        self.state = "?"
        self.mode = "?"
        self.window_open = sc.vehicle.airborne and sc.vehicle.height_m >= \
            _DETECTION_WINDOW_HEIGHT_M
        self.window_start: float | None = 0.0 if self.window_open else None
        self.window_end: float | None = None
        self.applied: tuple[ControllerAction, VelocitySetpoint | None, str | None] = (
            ControllerAction.NONE, None, None)
        self.setup_time_s = 0.0
        #: Wall-clock seconds spent rendering, estimating and in the controller.
        self.timing = {"render": 0.0, "estimator": 0.0, "controller": 0.0}

    # -- events ------------------------------------------------------------------------------------

    def now_s(self) -> float:
        """The loop's time now (the world's; perch.sim.external: the vehicle's)."""
        return self.world.t_s

    def climbed(self) -> bool:
        """The take-off climb is over (what REACHED needs besides the height)."""
        return self.world.vehicle.mode is FlightMode.GUIDED

    def event(self, source: str, text: str) -> None:
        t = self.now_s()
        self.events.append(SimEvent(t, source, text))
        if self.recorder is not None:
            self.recorder.event(t, source, text)

    # -- camera and estimator ------------------------------------------------------------------

    def capture(self, t: float) -> None:
        """A camera frame at ``t``: consumed (and rendered) only if the estimator takes it."""
        if self.est_free_t >= t + self.frame_period_s - _EPS_S:
            return  # still busy when the next frame arrives: this one is dropped
        start = max(t, self.est_free_t)
        self.est_free_t = start + self.busy_s
        deliver = start + self.scenario.estimator.delay_s
        T_w_b, truth = self.camera_pose(t)
        t0 = time.perf_counter()
        image, blur = self.render_frame(t, T_w_b)
        self.timing["render"] += time.perf_counter() - t0
        self.jobs.append((deliver, t, image, truth, blur))

    def camera_pose(self, t: float) -> tuple[NDArray[np.float64], RelativePose]:
        """``T_w_b`` to render the frame at ``t`` from, and the UAV in ``p`` then (the truth
        the frame is scored against): the simulated vehicle's state now."""
        st = self.world.vehicle.state
        return (_T_w_b(st.yaw_rad, st.pitch_rad, st.roll_rad, st.position_w),
                _uav_in_pattern(self.world))

    def render_frame(self, t: float,
                     T_w_b: NDArray[np.float64]) -> tuple[NDArray[np.uint8], float]:
        """The camera image from ``T_w_b`` at ``t`` (blurred, noisy as the scenario says)
        and its image motion (px); black without a renderer."""
        cam = self.scenario.camera
        if self.renderer is None:
            return np.zeros((self.camera.height_px, self.camera.width_px), np.uint8), 0.0
        T_w_p = _T_w_p(self.world.robot)
        blur = (0.0, 0.0)
        if cam.motion_blur and cam.exposure_s > 0:
            blur = self.blur_px(t, T_w_b, T_w_p, cam.exposure_s)
        image = self.renderer.render_from_body(T_w_b, T_w_p, motion_blur_px=blur,
                                               exposure_gain=cam.exposure_gain,
                                               exposure_offset=cam.exposure_offset)
        if self.noise is not None:
            image = self.noise.add(image, self.image_rng)
        return image, math.hypot(*blur)

    def blur_px(self, t: float, T_w_b: NDArray[np.float64], T_w_p: NDArray[np.float64],
                exposure_s: float) -> tuple[float, float]:
        """Image motion (px) over the exposure ending at ``t`` (:func:`image_motion_px`), the
        pose at the exposure's start extrapolated from the vehicle's velocity and angular
        rates."""
        s = self.world.vehicle.state
        e = exposure_s
        T_w_b_then = _T_w_b(s.yaw_rad - s.yaw_rate_rad_s * e, s.pitch_rad - s.pitch_rate_rad_s * e,
                            s.roll_rad - s.roll_rate_rad_s * e,
                            np.asarray(s.position_w) - e * np.asarray(s.velocity_w))
        return image_motion_px(self.camera, self.world.robot, T_w_b, T_w_b_then, T_w_p, e)

    def deliver(self, t: float) -> None:
        """Run the estimator on every frame whose estimate is due by ``t``."""
        while self.jobs and self.jobs[0][0] <= t + _EPS_S:
            deliver_t, t_capture, image, truth, blur = self.jobs.popleft()
            t0 = time.perf_counter()
            frame = self.flight.process_frame(image, t_capture)
            self.timing["estimator"] += time.perf_counter() - t0
            attitude, result, est = frame.attitude, frame.result, frame.estimate
            if est is not None:
                self.mailbox = est
                self.newest = est
            in_window = (self.window_start is not None and t_capture >= self.window_start
                         and (self.window_end is None or t_capture <= self.window_end))
            u = est.uav_in_pattern if est is not None else None
            self.frame_rows.append((
                t_capture, deliver_t, float(est is not None),
                len(est.marker_ids) if est is not None else 0,
                " ".join(str(i) for i in est.marker_ids) if est is not None else "",
                None if u is None else u.x_m, None if u is None else u.y_m,
                None if u is None else u.z_m, None if u is None else u.yaw_rad,
                truth.x_m, truth.y_m, truth.z_m, truth.yaw_rad,
                None if est is None else est.reprojection_error_px, blur,
                float(attitude is None), float(in_window)))
            if self.recorder is not None:
                self.recorder.frame(t_capture, image, attitude, est,
                                    {"uav_in_pattern": truth.as_dict()})
            if self.on_frame is not None:
                self.on_frame(FrameRecord(t_capture, deliver_t, image, result, attitude, truth,
                                          self.state, self.camera))

    # -- timeline ----------------------------------------------------------------------------------

    def condition(self, when: Condition, status: VehicleStatus) -> bool:
        if when is Condition.LANDED:
            return self.flown and status.landed
        if when is Condition.ROBOT_DONE:
            robot = self.world.robot
            return (self._robot_started and robot.done and abs(robot.speed_m_s) < 1e-3
                    and abs(robot.yaw_rate_rad_s) < 1e-3)
        return self.reached_since is not None and \
            self.now_s() - self.reached_since >= self.scenario.reach.dwell_s - _EPS_S

    def update_reached(self, t: float, status: VehicleStatus) -> None:
        """Track whether the last TakeOff / GoTo target holds (what REACHED waits for)."""
        reach = self.scenario.reach
        ok = False
        target = self.target
        if target is None:
            ok = True
        elif isinstance(target, TakeOff):
            ok = (status.in_air and status.altitude_m is not None
                  and abs(status.altitude_m - target.height_m) <= reach.z_m
                  and self.climbed())
        elif isinstance(target, GoTo) and self.newest is not None \
                and t - self.newest.t_s <= 0.5:
            u, sp = self.newest.uav_in_pattern, target.setpoint
            ok = (math.hypot(u.x_m - sp.x_m, u.y_m - sp.y_m) <= reach.xy_m
                  and abs(u.z_m - sp.z_m) <= reach.z_m
                  and abs(float(wrap_angle(u.yaw_rad - sp.yaw_rad))) <= reach.yaw_rad)
        if not ok:
            self.reached_since = None
        elif self.reached_since is None:
            self.reached_since = t

    def trigger_holds(self, trigger: Trigger, t: float, status: VehicleStatus,
                      armed_at: float | None) -> tuple[bool, float | None]:
        """(fire now, when the trigger first held)."""
        if armed_at is None:
            if trigger.at_s is not None:
                held = t >= trigger.at_s - _EPS_S
            elif trigger.when is not None:
                held = self.condition(trigger.when, status)
            else:
                held = True
            if not held:
                return False, None
            armed_at = t
        return t >= armed_at + trigger.delay_s - _EPS_S, armed_at

    def run_timeline(self, t: float, status: VehicleStatus) -> None:
        entries = self.scenario.timeline
        while self.next_entry < len(entries):
            entry = entries[self.next_entry]
            if self.retry_at is not None:
                if t < self.retry_at - _EPS_S:
                    return
                self.retry_at = None
            else:
                fire, self.armed_at = self.trigger_holds(entry.trigger, t, status,
                                                         self.armed_at)
                if not fire:
                    return
            if not self.fire(entry, t):
                self.retry_at = t + entry.retry_s
                return
            self.next_entry += 1
            self.armed_at = None

    def fire(self, entry: TimelineEntry, t: float) -> bool:
        """Carry out ``entry``; False if its command was refused and is to be retried."""
        if entry.command is not None:
            result = self.controller.command(entry.command, t)
            verdict = "accepted" if result.accepted else "refused"
            reason = f" ({result.reason})" if result.reason else ""
            retry = not result.accepted and entry.retry_s > 0
            if result.accepted or self.refusals == 0:
                again = f"; resent every {entry.retry_s:g} s until accepted" if retry else ""
                tries = f" after {self.refusals + 1} tries" if self.refusals else ""
                self.event("timeline", f"{entry.describe()}: {verdict}{tries}{reason}{again}")
            if retry:
                self.refusals += 1
                return False
            self.refusals = 0
            if result.accepted:
                self.last_command = entry.command
                if isinstance(entry.command, TakeOff | GoTo):
                    self.target = entry.command
                    self.reached_since = None
                if isinstance(entry.command, GoTo):
                    self.landing_yaw = entry.command.setpoint.yaw_rad
                if isinstance(entry.command, Land):
                    self.land_command_t = t
                    if self.window_open:
                        self.window_open = False
                        self.window_end = t
        elif entry.action is Action.START_ROBOT:
            self.start_robot(t)
            self.event("timeline", entry.describe())
        else:
            self.event("timeline", entry.describe())
        self.last_fired_t = t
        if entry.label:
            self.phase = entry.label
        self.phases.append(Phase(t, entry.label, entry.describe()))
        return True

    def start_robot(self, t: float) -> None:
        if self._robot_started:
            return
        old = self.world.robot
        s = old.state
        self.world.robot = Robot(old.config, self.dt_s, self.scenario.robot.segments,
                                 s.x_m, s.y_m, s.heading_rad, t_s=old.t_s)
        self._robot_started = True

    def finished(self, t: float, status: VehicleStatus) -> bool:
        end = self.scenario.end
        if end is None or self.next_entry < len(self.scenario.timeline):
            return False
        fire, self.end_armed_at = self.trigger_holds(end, t, status, self.end_armed_at)
        self.end_reached = self.end_reached or fire
        return fire

    # -- control -----------------------------------------------------------------------------------

    def _flight_event(self, event: FlightEvent) -> None:
        self.event(event.source, event.text)

    def control(self, t: float) -> None:
        status = self.flight.status()
        if status.in_air:
            self.flown = True
        self.update_reached(t, status)
        self.run_timeline(t, status)
        estimate, self.mailbox = self.mailbox, None
        t0 = time.perf_counter()
        out: ControllerOutput = self.flight.decide(t, estimate, status)
        self.timing["controller"] += time.perf_counter() - t0
        self.state, self.mode = out.state, out.mode.value
        self.apply(out)
        self.record(t, out, status)
        if self.recorder is not None:
            self.recorder.step(out, self.applied[1], status)

    def apply(self, out: ControllerOutput) -> None:
        """Carry out the controller's action (:meth:`FlightLoop.apply`; refusals are events)."""
        self.applied = self.flight.apply(out)

    def record(self, t: float, out: ControllerOutput, status: VehicleStatus) -> None:
        s = self.world.vehicle.state
        self.append_row(t, out, status, _uav_in_pattern(self.world), s.mode.value,
                        (*s.position_w, s.yaw_rad, *s.velocity_w, s.roll_rad, s.pitch_rad),
                        self.world.wind.velocity_w)

    def append_row(self, t: float, out: ControllerOutput, status: VehicleStatus,
                   truth: RelativePose, vehicle_mode: str, vehicle: tuple[float | None, ...],
                   wind_w: tuple[float | None, ...]) -> None:
        """One :data:`LOG_COLUMNS` row for the control step at ``t`` (and the detection
        window opened on reaching its height): ``truth`` the UAV in ``p``, ``vehicle``
        the ``uav_*`` columns (x, y, z, yaw, vx, vy, vz, roll, pitch in ``w``), ``wind_w``
        the ``wind_*`` ones."""
        if not self.window_open and self.window_start is None and status.in_air \
                and truth.z_m >= _DETECTION_WINDOW_HEIGHT_M:
            self.window_open = True
            self.window_start = t
        robot = self.world.robot
        sp = out.setpoint if out.action is ControllerAction.SEND_VELOCITY else None
        goto = self.last_command.setpoint if isinstance(self.last_command, GoTo) else None
        est = self.newest
        u = est.uav_in_pattern if est is not None else None
        moving = abs(robot.speed_m_s) > _MOVING_M_S or abs(robot.yaw_rate_rad_s) > _MOVING_RAD_S
        self.rows.append((
            t, self.phase, out.mode.value, out.state, out.action.value, vehicle_mode,
            None if sp is None else sp.vx_m_s, None if sp is None else sp.vy_m_s,
            None if sp is None else sp.vz_m_s, None if sp is None else sp.wz_rad_s,
            None if goto is None else goto.x_m, None if goto is None else goto.y_m,
            None if goto is None else goto.z_m, None if goto is None else goto.yaw_rad,
            truth.x_m, truth.y_m, truth.z_m, truth.yaw_rad,
            None if est is None else est.t_s,
            None if u is None else u.x_m, None if u is None else u.y_m,
            None if u is None else u.z_m, None if u is None else u.yaw_rad,
            None if est is None else t - est.t_s,
            *vehicle,
            status.altitude_m,
            robot.state.x_m, robot.state.y_m, robot.heading_rad, robot.speed_m_s,
            robot.yaw_rate_rad_s, *wind_w,
            float(moving and goto is not None and status.in_air
                  and self.land_command_t is None),
        ))

    # -- run ---------------------------------------------------------------------------------------

    def advance(self) -> None:
        """One physics step of the world (and the link, over MAVLink)."""
        if self.link is not None:
            self.link.step()
        else:
            self.world.step()
            self.autopilot.poll()

    def sync(self) -> None:
        """Over MAVLink: wait until the adapter has the telemetry streamed up to now."""
        if self.link is not None:
            self.link.sync()

    def run(self, progress: bool) -> tuple[float, bool]:
        """Run to the end; returns (sim time, ended by the scenario's end trigger)."""
        from tqdm import tqdm

        world, link = self.world, self.link
        n_max = round(self.scenario.duration_s * self.physics_hz)
        total = round(self.scenario.duration_s)
        bar = tqdm(total=total, unit="sim s", disable=not progress,
                   leave=False, desc=self.scenario.name, dynamic_ncols=True)
        shown = 0
        ended = False
        try:
            if link is not None and self.scenario.vehicle.airborne:
                link.take_control()  # the vehicle flies in GUIDED: perch takes it over
            n0 = round(world.t_s * self.physics_hz)  # > 0 after connecting over MAVLink
            self.sync()
            self.control(world.t_s)  # first step of the controller
            for n in range(n0 + 1, n_max + 1):
                self.advance()
                t = world.t_s
                if n % self.camera_steps == 0:
                    self.capture(t)
                if self.jobs and self.jobs[0][0] <= t + _EPS_S:
                    self.sync()
                    self.deliver(t)
                if n % self.control_steps == 0:
                    self.sync()
                    self.control(t)
                    if self.finished(t, self.flight.status()):
                        ended = True
                        break
                if progress and int(t) > shown:
                    bar.update(int(t) - shown)
                    shown = int(t)
            if progress and shown < total:  # ended early (landed): the bar ends full
                bar.update(total - shown)
        finally:
            bar.close()
            if link is not None:
                link.close()
        if self.window_open:
            self.window_end = world.t_s
        return world.t_s, ended


# --------------------------------------------------------------------------- metrics


def _landing_window(loop: _Loop, frames: Table, touchdown_t_s: float | None
                    ) -> tuple[float | None, float | None]:
    """(detection fraction, longest loss in s) of the frames captured from the Land
    command to touchdown (or to the end of the run): (None, None) without a Land
    command or without frames then."""
    land_t = loop.land_command_t
    if land_t is None or not len(frames):
        return None, None
    end_t = touchdown_t_s if touchdown_t_s is not None and touchdown_t_s >= land_t \
        else loop.now_s()
    t = frames["t_capture_s"]
    inside = (t >= land_t) & (t <= end_t)
    if not np.any(inside):
        return None, None
    detected = frames["detected"][inside] > 0.5
    return float(np.mean(detected)), longest_gap_s(t[inside][detected], land_t, end_t)


def _robot_speed_at(log: Table, t_s: float | None) -> float | None:
    """The robot's speed (m/s, magnitude) in the last log row at or before ``t_s``."""
    if t_s is None or not len(log):
        return None
    i = int(np.searchsorted(log["t_s"], t_s, side="right")) - 1
    return None if i < 0 else float(abs(log["robot_speed_m_s"][i]))


def compute_metrics(loop: _Loop, sim_time_s: float, wall_time_s: float,
                    log: Table, frames: Table, *,
                    touchdown_t_s: float | None = None) -> SimMetrics:
    """The metrics of ``docs/simulator.md`` (SI units; None where not applicable).

    touchdown_t_s : the touchdown time on the loop's clock when the simulated vehicle
        is not what touched down (the external vehicle's, from its reported pose);
        default: the simulated vehicle's touchdown."""
    world = loop.world
    landed = world.vehicle.landed and world.vehicle.touchdown is not None and loop.flown
    touchdown = world.vehicle.touchdown if landed else None
    if touchdown_t_s is None and touchdown is not None:
        touchdown_t_s = touchdown.t_s
    on_platform = bool(landed and world.landed_on_platform)
    td_error = world.touchdown_error_m() if landed else None
    yaw_error = None
    if landed and loop.landing_yaw is not None:
        value = world.touchdown_yaw_error_rad(loop.landing_yaw)
        yaw_error = None if value is None else abs(value)
    following = log["following"] > 0.5
    follow_rms = follow_max = None
    if np.any(following):
        err = np.hypot(log["true_x_m"][following] - log["cmd_x_m"][following],
                       log["true_y_m"][following] - log["cmd_y_m"][following])
        follow_rms = float(np.sqrt(np.mean(err ** 2)))
        follow_max = float(np.max(err))
    detection_fraction = longest_loss = None
    in_window = frames["in_window"] > 0.5 if len(frames) else np.zeros(0, bool)
    if loop.window_start is not None and loop.window_end is not None and np.any(in_window):
        detected = frames["detected"][in_window] > 0.5
        detection_fraction = float(np.mean(detected))
        times = frames["t_capture_s"][in_window][detected]
        longest_loss = longest_gap_s(times, loop.window_start, loop.window_end)
    time_to_land = None
    if touchdown is not None and loop.land_command_t is not None \
            and touchdown.t_s >= loop.land_command_t:
        time_to_land = float(touchdown.t_s - loop.land_command_t)
    est_err = None
    detected_all = frames["detected"] > 0.5 if len(frames) else np.zeros(0, bool)
    if np.any(detected_all):
        e = np.hypot(frames["est_x_m"][detected_all] - frames["true_x_m"][detected_all],
                     frames["est_y_m"][detected_all] - frames["true_y_m"][detected_all])
        est_err = float(np.sqrt(np.mean(e ** 2)))
    latency = (frames["t_delivered_s"] - frames["t_capture_s"]) if len(frames) else np.zeros(0)
    span = sim_time_s
    landing_fraction, landing_loss = _landing_window(loop, frames, touchdown_t_s)
    return SimMetrics(
        scenario=loop.scenario.name,
        seed=loop.seed,
        landed=bool(landed),
        landed_on_platform=on_platform,
        touchdown_error_m=None if td_error is None else float(td_error),
        touchdown_yaw_error_rad=None if yaw_error is None else float(yaw_error),
        touchdown_vertical_speed_m_s=None if touchdown is None
        else float(touchdown.vertical_speed_m_s),
        follow_rms_error_m=follow_rms,
        follow_max_error_m=follow_max,
        detection_fraction=detection_fraction,
        longest_loss_s=longest_loss,
        time_to_land_s=time_to_land,
        estimate_rms_error_m=est_err,
        estimator_frames=len(frames),
        estimator_rate_hz=float(len(frames) / span) if span > 0 else None,
        estimate_latency_mean_s=float(np.mean(latency)) if len(latency) else None,
        sim_time_s=float(sim_time_s),
        wall_time_s=float(wall_time_s),
        setup_time_s=float(loop.setup_time_s),
        realtime_factor=float(sim_time_s / wall_time_s) if wall_time_s > 0 else None,
        landing_detection_fraction=landing_fraction,
        landing_longest_loss_s=landing_loss,
        robot_speed_at_touchdown_m_s=_robot_speed_at(log, touchdown_t_s),
        landing_attempts=landing_attempts((e.source, e.text) for e in loop.events),
        end_condition_held=None if loop.scenario.end is None else loop.end_reached,
        goal_spec=loop.scenario.expected_goal,
        duration_s=float(loop.scenario.duration_s),
    )


# --------------------------------------------------------------------------- entry point


def run_scenario(scenario: Scenario, seed: int | None = None, *, progress: bool = False,
                 on_frame: Callable[[FrameRecord], None] | None = None,
                 recorder: FlightRecorder | None = None,
                 camera: CameraModel | None = None, pattern: Pattern = PAPER_PATTERN,
                 render: bool = True, autopilot: str = "sim") -> SimResult:
    """Fly ``scenario`` in closed loop and return the labelled result.

    seed : seeds every random input (default: the scenario's ``seed``).
    progress : show a tqdm progress bar (simulated seconds) on stderr.
    on_frame : called with every frame the estimator consumed (for the video).
    recorder : records the run to an MCAP flight log (frames the estimator consumed with
        their attitude, estimates and truth; controller outputs, set-points, events);
        the caller closes it.
    camera : the camera model (default: the paper's, looking down).
    render : False renders black frames (no estimates): physics and control only.
    autopilot : ``"sim"`` (the simulator's adapter, deterministic) or ``"mavlink"``: the
        vehicle behind a MAVLink endpoint that behaves like ArduCopter, perch's MAVLink
        adapter talking to it over UDP on loopback, in lockstep
        (:class:`perch.sim.loopback.MavlinkLoopback`; same outcome, not bit for bit).
    """
    seed = scenario.seed if seed is None else int(seed)
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed!r}")
    camera = camera if camera is not None else CameraModel.paper_default()
    wall0 = time.perf_counter()
    loop = _Loop(scenario, seed, pattern, camera, render, on_frame, recorder, autopilot)
    loop.setup_time_s = time.perf_counter() - wall0
    sim_time_s, ended = loop.run(progress)
    wall = time.perf_counter() - wall0
    log = Table.from_rows(LOG_COLUMNS, loop.rows)
    frames = Table.from_rows(FRAME_COLUMNS, loop.frame_rows)
    if not len(frames):
        frames = Table({name: np.zeros(0) for name in FRAME_COLUMNS})
    metrics = compute_metrics(loop, sim_time_s, wall, log, frames)
    if not ended and scenario.end is not None:
        loop.event("world", f"the scenario's end condition did not hold by duration_s = "
                            f"{scenario.duration_s:g} s")
    timing = dict(loop.timing)
    timing["setup"] = loop.setup_time_s
    timing["other"] = wall - sum(timing.values())  # physics, sensors, records, bookkeeping
    return SimResult(scenario=scenario, seed=seed, log=log, frames=frames,
                     events=tuple(loop.events), phases=tuple(loop.phases), metrics=metrics,
                     wall_time_s=wall, sim_time_s=sim_time_s, landing_yaw_rad=loop.landing_yaw,
                     extra={"timing_s": timing})
