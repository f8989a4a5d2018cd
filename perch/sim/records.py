"""What a simulation run records, and its metrics.

:class:`SimRecords` is the recorder part of the simulation loop
(:mod:`perch.sim.loop`): the log rows (one per control step,
:data:`~perch.sim.results.LOG_COLUMNS`), the consumed frames
(:data:`~perch.sim.results.FRAME_COLUMNS`), the events and fired timeline entries,
the detection window, and, when given, the MCAP flight log and the ``on_frame``
callback. :func:`compute_metrics` turns them into the typed
:class:`~perch.sim.metrics.SimMetrics` (``docs/simulator.md``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from perch.camera import CameraModel
from perch.flight.loop import FrameEstimate
from perch.flight.record import FlightRecorder
from perch.messages import PoseEstimate, RelativePose, VehicleStatus
from perch.mission.commands import Command, GoTo
from perch.mission.types import Action as ControllerAction
from perch.mission.types import ControllerOutput
from perch.sim.metrics import SimMetrics, landing_attempts, longest_gap_s
from perch.sim.results import FrameRecord, Phase, SimEvent, Table
from perch.sim.robot import Robot
from perch.sim.scenario import Scenario

__all__ = [
    "DETECTION_WINDOW_HEIGHT_M",
    "SimRecords",
    "Touchdown",
    "VehicleRow",
    "compute_metrics",
    "landing_window",
]

#: The robot counts as moving above this speed (m/s) or yaw rate (rad/s).
_MOVING_M_S = 0.05
_MOVING_RAD_S = 0.02
#: The detection metrics start once the UAV is this high above the pattern (m).
DETECTION_WINDOW_HEIGHT_M = 1.0


@dataclass(frozen=True)
class VehicleRow:
    """The vehicle's part of one log row (what the vehicle part reports at a control step).

    truth : the UAV in the pattern frame (``T_p_s``; the ``true_*`` columns).
    mode : the vehicle's flight mode (``flight_mode``).
    vehicle : the ``uav_*`` columns: x, y, z, yaw, vx, vy, vz in ``w`` (m, rad, m/s),
        roll, pitch (rad); None where not known.
    wind_w : the ``wind_*`` columns (m/s in ``w``; None where not simulated).
    """

    truth: RelativePose
    mode: str
    vehicle: tuple[float | None, ...]
    wind_w: tuple[float | None, ...]


@dataclass(frozen=True)
class Touchdown:
    """Where and how the vehicle touched down (the metrics' touchdown fields).

    t_s : touchdown time on the loop's clock (s).
    on_platform : the vehicle stands on the platform.
    error_m : horizontal distance of the body from the pattern origin (m).
    yaw_error_rad : |yaw in p - the last GoTo's yaw| (rad), None without a GoTo.
    vertical_speed_m_s : descent speed at contact (m/s, >= 0).
    """

    t_s: float
    on_platform: bool
    error_m: float | None
    yaw_error_rad: float | None
    vertical_speed_m_s: float


class SimRecords:
    """The run's records (lists of tuples until :func:`compute_metrics` and the result).

    scenario : its vehicle start opens the detection window at once when airborne high
        enough.
    now_s : the loop's clock (events are stamped with it).
    camera : the camera model handed on with every :class:`FrameRecord`.
    flight_log : the MCAP flight log (frames, estimates, truth, steps, events), or None.
    on_frame : called with every consumed frame, or None.
    keep : keep only about the newest ``keep`` rows, frames, phases and events (a live
        run lasts for hours); None keeps all.
    """

    def __init__(self, scenario: Scenario, now_s: Callable[[], float], camera: CameraModel,
                 flight_log: FlightRecorder | None = None,
                 on_frame: Callable[[FrameRecord], None] | None = None,
                 keep: int | None = None) -> None:
        self.now_s = now_s
        self.camera = camera
        self.flight_log = flight_log
        self.on_frame = on_frame
        self.keep = keep
        self.rows: list[tuple[Any, ...]] = []
        self.frame_rows: list[tuple[Any, ...]] = []
        self.events: list[SimEvent] = []
        self.phases: list[Phase] = []
        #: The controller's state at its last step (handed on with every frame).
        self.state = "?"
        v = scenario.vehicle
        self.window_open = v.airborne and v.height_m >= DETECTION_WINDOW_HEIGHT_M
        self.window_start: float | None = 0.0 if self.window_open else None
        self.window_end: float | None = None
        self._listeners: list[Callable[[SimEvent], None]] = []

    def add_listener(self, listener: Callable[[SimEvent], None]) -> None:
        """Call ``listener`` with every event from now on (the live ground station)."""
        self._listeners.append(listener)

    def event(self, source: str, text: str) -> None:
        """Something that happened now: ``source`` is ``timeline``, ``controller``,
        ``autopilot``, ``camera`` or ``world``."""
        t = self.now_s()
        e = SimEvent(t, source, text)
        self.events.append(e)
        if self.flight_log is not None:
            self.flight_log.event(t, source, text)
        for listener in self._listeners:
            listener(e)
        if self.keep is not None and len(self.events) > 2 * self.keep:
            del self.events[:self.keep]

    def close_window(self, t: float) -> None:
        """End the detection window at ``t`` (a Land command), if it is open."""
        if self.window_open:
            self.window_open = False
            self.window_end = t

    def end_run(self) -> None:
        """The run is over: an open detection window ends now."""
        if self.window_open:
            self.window_end = self.now_s()

    def frame(self, t_capture: float, deliver_t: float, image: NDArray[np.uint8],
              frame: FrameEstimate, truth: RelativePose, blur: float) -> None:
        """One consumed frame (a :data:`FRAME_COLUMNS` row, the flight log, ``on_frame``)."""
        attitude, est = frame.attitude, frame.estimate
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
        if self.flight_log is not None:
            self.flight_log.frame(t_capture, image, attitude, est,
                                  {"uav_in_pattern": truth.as_dict()})
        if self.on_frame is not None:
            self.on_frame(FrameRecord(t_capture, deliver_t, image, frame.result, attitude,
                                      truth, self.state, self.camera))

    def log_row(self, t: float, out: ControllerOutput, status: VehicleStatus, row: VehicleRow,
                robot: Robot, phase: str, last_command: Command | None,
                newest: PoseEstimate | None, landing: bool) -> None:
        """One :data:`LOG_COLUMNS` row for the control step at ``t`` (and the detection
        window opened on reaching its height). ``landing``: a Land command was accepted."""
        truth = row.truth
        if not self.window_open and self.window_start is None and status.in_air \
                and truth.z_m >= DETECTION_WINDOW_HEIGHT_M:
            self.window_open = True
            self.window_start = t
        sp = out.setpoint if out.action is ControllerAction.SEND_VELOCITY else None
        goto = last_command.setpoint if isinstance(last_command, GoTo) else None
        est = newest
        u = est.uav_in_pattern if est is not None else None
        moving = abs(robot.speed_m_s) > _MOVING_M_S or abs(robot.yaw_rate_rad_s) > _MOVING_RAD_S
        self.rows.append((
            t, phase, out.mode.value, out.state, out.action.value, row.mode,
            None if sp is None else sp.vx_m_s, None if sp is None else sp.vy_m_s,
            None if sp is None else sp.vz_m_s, None if sp is None else sp.wz_rad_s,
            None if goto is None else goto.x_m, None if goto is None else goto.y_m,
            None if goto is None else goto.z_m, None if goto is None else goto.yaw_rad,
            truth.x_m, truth.y_m, truth.z_m, truth.yaw_rad,
            None if est is None else est.t_s,
            None if u is None else u.x_m, None if u is None else u.y_m,
            None if u is None else u.z_m, None if u is None else u.yaw_rad,
            None if est is None else t - est.t_s,
            *row.vehicle,
            status.altitude_m,
            robot.state.x_m, robot.state.y_m, robot.heading_rad, robot.speed_m_s,
            robot.yaw_rate_rad_s, *row.wind_w,
            float(moving and goto is not None and status.in_air and not landing),
        ))
        if self.keep is not None:
            for rows in (self.rows, self.frame_rows, self.phases):
                if len(rows) > 2 * self.keep:
                    del rows[:self.keep]


# --------------------------------------------------------------------------- metrics


def landing_window(land_command_t: float | None, frames: Table, touchdown_t_s: float | None,
                   now_s: Callable[[], float]) -> tuple[float | None, float | None]:
    """(detection fraction, longest loss in s) of the frames captured from the Land
    command to touchdown (or to the end of the run, ``now_s()``): (None, None) without a
    Land command or without frames then."""
    land_t = land_command_t
    if land_t is None or not len(frames):
        return None, None
    end_t = touchdown_t_s if touchdown_t_s is not None and touchdown_t_s >= land_t \
        else now_s()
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


def compute_metrics(scenario: Scenario, seed: int, records: SimRecords,
                    touchdown: Touchdown | None, *, land_command_t: float | None,
                    end_reached: bool, sim_time_s: float, wall_time_s: float,
                    setup_time_s: float, log: Table, frames: Table) -> SimMetrics:
    """The metrics of ``docs/simulator.md`` (SI units; None where not applicable).

    touchdown : the vehicle part's (:meth:`SimVehicle.touchdown`), None if it did not land.
    land_command_t : when a Land command was accepted (s), or None.
    end_reached : the scenario's end condition held.
    """
    landed = touchdown is not None
    touchdown_t_s = None if touchdown is None else touchdown.t_s
    following = log["following"] > 0.5
    follow_rms = follow_max = None
    if np.any(following):
        err = np.hypot(log["true_x_m"][following] - log["cmd_x_m"][following],
                       log["true_y_m"][following] - log["cmd_y_m"][following])
        follow_rms = float(np.sqrt(np.mean(err ** 2)))
        follow_max = float(np.max(err))
    detection_fraction = longest_loss = None
    in_window = frames["in_window"] > 0.5 if len(frames) else np.zeros(0, bool)
    if records.window_start is not None and records.window_end is not None \
            and np.any(in_window):
        detected = frames["detected"][in_window] > 0.5
        detection_fraction = float(np.mean(detected))
        times = frames["t_capture_s"][in_window][detected]
        longest_loss = longest_gap_s(times, records.window_start, records.window_end)
    time_to_land = None
    if touchdown is not None and land_command_t is not None \
            and touchdown.t_s >= land_command_t:
        time_to_land = float(touchdown.t_s - land_command_t)
    est_err = None
    detected_all = frames["detected"] > 0.5 if len(frames) else np.zeros(0, bool)
    if np.any(detected_all):
        e = np.hypot(frames["est_x_m"][detected_all] - frames["true_x_m"][detected_all],
                     frames["est_y_m"][detected_all] - frames["true_y_m"][detected_all])
        est_err = float(np.sqrt(np.mean(e ** 2)))
    latency = (frames["t_delivered_s"] - frames["t_capture_s"]) if len(frames) else np.zeros(0)
    span = sim_time_s
    landing_fraction, landing_loss = landing_window(land_command_t, frames, touchdown_t_s,
                                                    records.now_s)
    return SimMetrics(
        scenario=scenario.name,
        seed=seed,
        landed=bool(landed),
        landed_on_platform=bool(touchdown is not None and touchdown.on_platform),
        touchdown_error_m=None if touchdown is None else touchdown.error_m,
        touchdown_yaw_error_rad=None if touchdown is None else touchdown.yaw_error_rad,
        touchdown_vertical_speed_m_s=None if touchdown is None
        else touchdown.vertical_speed_m_s,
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
        setup_time_s=float(setup_time_s),
        realtime_factor=float(sim_time_s / wall_time_s) if wall_time_s > 0 else None,
        landing_detection_fraction=landing_fraction,
        landing_longest_loss_s=landing_loss,
        robot_speed_at_touchdown_m_s=_robot_speed_at(log, touchdown_t_s),
        landing_attempts=landing_attempts((e.source, e.text) for e in records.events),
        end_condition_held=None if scenario.end is None else end_reached,
        goal_spec=scenario.expected_goal,
        duration_s=float(scenario.duration_s),
    )
