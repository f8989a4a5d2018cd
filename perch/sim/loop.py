"""The simulation loop, composed of parts: one scheduler for every mode of ``perch sim``.

:class:`SimulationLoop` takes physics steps at the vehicle's rate (default 240 Hz) and,
at each, in order:

1. waits for the :class:`~perch.sim.clock.SimClock` to allow the step (lockstep: at once;
   live: the wall clock; an external vehicle: its clock),
2. steps the :class:`~perch.sim.vehicle.SimVehicle` (the world: wind, robot, vehicle,
   the autopilot's attitude stream; or the link; or the robot alone),
3. captures a camera frame at the camera rate and delivers the estimates due
   (:class:`~perch.sim.pipeline.EstimatorPipeline`),
4. at the control rate: the :class:`~perch.sim.timeline.Timeline`, then the
   controller's step and its action through :class:`perch.flight.loop.FlightLoop`
   (the very code ``perch fly`` runs), recorded by
   :class:`~perch.sim.records.SimRecords`; then the end condition and the clock's pacing.

The modes differ only in the vehicle and the clock they hand in:

==========================  =============================================  ==================
mode                        vehicle                                         clock
==========================  =============================================  ==================
``perch sim``               :class:`~perch.sim.vehicle.BuiltinVehicle`      ``LockstepClock``
``--autopilot mavlink``     :class:`~perch.sim.vehicle.LoopbackVehicle`     ``LockstepClock``
``--ground-station`` (live) ``BuiltinVehicle``                              ``WallClock``
``--vehicle external``      :class:`~perch.sim.external.ExternalVehicle`    ``VehicleClock``
==========================  =============================================  ==================
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from perch.camera import CameraModel
from perch.flight.loop import FlightEvent, FlightLoop
from perch.flight.record import FlightRecorder
from perch.geometry import pattern_yaw_from_robot_heading, wrap_angle
from perch.messages import PoseEstimate
from perch.mission.controller import HighLevelController
from perch.mission.types import ControllerOutput
from perch.pattern import Pattern
from perch.pattern_design import mission_heights_problem
from perch.sim.clock import SimClock
from perch.sim.pipeline import EstimatorPipeline
from perch.sim.records import SimRecords, compute_metrics
from perch.sim.results import FRAME_COLUMNS, LOG_COLUMNS, FrameRecord, SimResult, Table
from perch.sim.robot import Robot
from perch.sim.scenario import Scenario, ScenarioWarning
from perch.sim.timeline import Timeline
from perch.sim.vehicle import SimVehicle
from perch.sim.wind import Wind
from perch.sim.world import World
from perch.vision import EstimatorConfig, PoseEstimator

__all__ = ["RunSeeds", "SimulationLoop", "build_world"]


@dataclass(frozen=True)
class RunSeeds:
    """The independent seeds of one run, spawned from its seed
    (``numpy.random.SeedSequence(seed).spawn(4)``): the same seed, the same run."""

    wind: np.random.SeedSequence
    vehicle: np.random.SeedSequence
    image: np.random.SeedSequence
    ground: np.random.SeedSequence

    @classmethod
    def from_seed(cls, seed: int) -> RunSeeds:
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed!r}")
        wind, vehicle, image, ground = np.random.SeedSequence(seed).spawn(4)
        return cls(wind, vehicle, image, ground)


def build_world(scenario: Scenario, seeds: RunSeeds) -> World:
    """The scenario's world at time 0: the robot (still until a ``start_robot`` entry if
    the timeline has one), the wind and the vehicle (landed on the platform, or hovering
    at the scenario's start point in the pattern frame)."""
    sc = scenario
    vcfg = sc.vehicle.config
    dt = vcfg.dt_s
    rs = sc.robot
    robot = Robot(rs.config, dt, () if sc.starts_robot_on_timeline else rs.segments,
                  rs.x_m, rs.y_m, rs.heading_rad)
    wind = Wind(sc.wind, dt, np.random.default_rng(seeds.wind))
    position_w: tuple[float, float, float] | None = None
    yaw_w: float | None = None
    if sc.vehicle.airborne:
        T_w_p = robot.T_w_p()
        v = sc.vehicle
        p = T_w_p @ np.array([v.offset_x_m, v.offset_y_m, v.height_m, 1.0])
        position_w = (float(p[0]), float(p[1]), float(p[2]))
        yaw_w = float(wrap_angle(pattern_yaw_from_robot_heading(robot.heading_rad) + v.yaw_rad))
    return World(vcfg, robot, wind, np.random.default_rng(seeds.vehicle),
                 vehicle_position_w=position_w, vehicle_yaw_rad=yaw_w,
                 airborne=sc.vehicle.airborne)


class SimulationLoop:
    """One run: the parts, and the scheduler that steps them (see the module docstring).

    scenario, seed : what is flown (the timeline's times on the loop's clock).
    world : the robot (and, built in, the wind and the vehicle): :func:`build_world`.
    vehicle : what flies (:class:`~perch.sim.vehicle.SimVehicle`).
    clock : when the steps run (:class:`~perch.sim.clock.SimClock`).
    camera, pattern, render : the camera model, the pattern; False renders black frames.
    on_frame : called with every frame the estimator consumed.
    flight_log : an MCAP flight log to record to (the caller closes it).
    keep_records : keep only about the newest this many records (live runs).
    render_ahead : each consumed frame's pixels drawn on a thread beside the loop
        (:class:`~perch.sim.pipeline.EstimatorPipeline`; the same run, bit for bit);
        False draws them at the capture (a fleet, whose cameras read the other worlds).

    The parts are public attributes: :attr:`vehicle`, :attr:`clock`, :attr:`flight`
    (the onboard loop), :attr:`pipeline`, :attr:`timeline`, :attr:`records`,
    :attr:`controller`. :attr:`around_control`, when set, is called as
    ``around_control(t_s, step)`` instead of ``step()`` for each control step (the live
    mode holds its session's lock around it); ``step()`` returns the controller's output.
    """

    def __init__(self, scenario: Scenario, seed: int, *, world: World, vehicle: SimVehicle,
                 clock: SimClock, camera: CameraModel, pattern: Pattern, render: bool = True,
                 on_frame: Callable[[FrameRecord], None] | None = None,
                 flight_log: FlightRecorder | None = None,
                 keep_records: int | None = None, render_ahead: bool = True) -> None:
        seeds = RunSeeds.from_seed(seed)
        self.scenario = scenario
        self.seed = seed
        self.world = world
        self.vehicle = vehicle
        self.clock = clock
        self.camera = camera
        self.flight_log = flight_log
        #: The scenario's time origin on the loop's clock (0; see :meth:`begin`).
        self.t0_s = 0.0
        self.dt_s = world.dt_s
        self.physics_hz = scenario.vehicle.config.physics_rate_hz
        self.records = SimRecords(scenario, vehicle.now_s, camera, flight_log, on_frame,
                                  keep=keep_records)
        estimator = PoseEstimator(camera, pattern,
                                  EstimatorConfig(method=scenario.estimator.method))  # type: ignore[arg-type]
        self.controller = HighLevelController(scenario.mission, control=scenario.control,
                                              camera=camera)
        #: What is wrong with the mission's heights for this pattern and camera ("": none;
        #: :func:`perch.pattern_design.mission_heights_problem`): warned here, and the
        #: run's first event.
        self.heights_problem = mission_heights_problem(pattern, camera, scenario.mission)
        if self.heights_problem:
            warnings.warn(ScenarioWarning(f"{scenario.source}: mission: "
                                          f"{self.heights_problem}"), stacklevel=2)
        #: The onboard control step, shared with ``perch fly`` (perch.flight.loop).
        self.flight = FlightLoop(self.controller, vehicle.autopilot, estimator,
                                 background_commands=vehicle.background_commands,
                                 on_event=self._flight_event)
        #: Wall-clock seconds spent rendering, estimating and in the controller.
        self.timing = {"render": 0.0, "estimator": 0.0, "controller": 0.0}
        self.pipeline = EstimatorPipeline(scenario, camera, pattern, render, seeds.image,
                                          seeds.ground, world, vehicle,
                                          self.flight.process_frame, self.records,
                                          self.timing, render_ahead=render_ahead)
        self.timeline = Timeline(scenario, self.controller, world, self.records,
                                 lambda: vehicle.climbed(self.flight.pending))
        self.control_steps = world.steps_per(1.0 / scenario.control.dt_s, "control rate")
        self.camera_steps = world.steps_per(scenario.camera.rate_hz, "camera.rate_hz")
        self.around_control: Callable[[float, Callable[[], ControllerOutput]], Any] | None = None
        self.setup_time_s = 0.0
        #: The physics step last taken (set by :meth:`start`).
        self.n = 0
        #: The last physics step of the scenario (``t0_s + duration_s``).
        self.n_end = round(scenario.duration_s * self.physics_hz)
        self._started = False

    # -- the parts' shared services ---------------------------------------------------------------

    def now_s(self) -> float:
        """The loop's time now (the vehicle part's)."""
        return self.vehicle.now_s()

    def event(self, source: str, text: str) -> None:
        """Record an event now (see :meth:`SimRecords.event`)."""
        self.records.event(source, text)

    @property
    def newest(self) -> PoseEstimate | None:
        """The newest estimate delivered."""
        return self.pipeline.newest

    def _flight_event(self, event: FlightEvent) -> None:
        self.records.event(event.source, event.text)

    # -- control ---------------------------------------------------------------------------------

    def control(self, t: float) -> None:
        """The control step at ``t`` (within :attr:`around_control` if set)."""
        if self.around_control is None:
            self._control(t)
        else:
            self.around_control(t, lambda: self._control(t))

    def _control(self, t: float) -> ControllerOutput:
        flight, timeline, records = self.flight, self.timeline, self.records
        status = flight.status()
        timeline.step(t, status, self.pipeline.newest)
        estimate = self.pipeline.take_estimate()
        t0 = time.perf_counter()
        out: ControllerOutput = flight.decide(t, estimate, status)
        self.timing["controller"] += time.perf_counter() - t0
        records.state = out.state
        applied = flight.apply(out)
        landing = timeline.land_command_t is not None
        row = self.vehicle.log_state(t, status, landing=landing, flown=timeline.flown)
        records.log_row(t, out, status, row, self.world.robot, timeline.phase,
                        timeline.last_command, self.pipeline.newest, landing)
        if self.flight_log is not None:
            self.flight_log.step(out, applied[1], status)
        return out

    # -- scheduling ------------------------------------------------------------------------------

    def begin(self, t0_s: float) -> None:
        """Start the scenario's time at ``t0_s`` on the loop's clock (an external vehicle's
        boot clock when it is ready): the timeline's ``at_s`` and ``duration_s`` count from
        it, an open detection window opens then. Before :meth:`start`."""
        if self._started:
            raise RuntimeError("SimulationLoop.begin must come before the run starts")
        self.t0_s = t0_s
        self.timeline.t0_s = t0_s
        if self.records.window_start is not None:
            self.records.window_start = t0_s
        self.n_end = round(t0_s * self.physics_hz) + round(self.scenario.duration_s
                                                           * self.physics_hz)

    def start(self) -> None:
        """Once, before the first physics step: the vehicle's start, the controller's
        first step at the time now."""
        if self._started:
            return
        self._started = True
        self.vehicle.start()
        self.n = round(self.now_s() * self.physics_hz)  # > 0 after connecting over MAVLink
        self.vehicle.sync()
        if self.heights_problem:
            self.records.event("mission", f"heights for this pattern: {self.heights_problem}")
        self.control(self.now_s())

    def run(self, *, until_s: float | None = None, to_end: bool = True,
            should_stop: Callable[[], bool] | None = None, progress: bool = False) -> bool:
        """Step until the scenario's end (``to_end``: its ``end`` condition or its
        ``duration_s``), ``until_s`` (s, checked at control steps), ``should_stop()``, or
        the clock ends the run. Returns True when the scenario's end condition ended it.
        A later call goes on from there."""
        from tqdm import tqdm

        self.start()
        vehicle, clock, dt = self.vehicle, self.clock, self.dt_s
        n_end = self.n_end if to_end else None
        total = round(self.scenario.duration_s)
        bar = tqdm(total=total, unit=clock.progress_unit, disable=not progress,
                   leave=False, desc=self.scenario.name, dynamic_ncols=True)
        shown, ended = 0, False
        clock.begin(self.now_s())
        try:
            while should_stop is None or not should_stop():
                n = self.n + 1
                if n_end is not None and n > n_end:
                    break
                if not clock.wait_until(n * dt):
                    break
                self.n = n
                t = vehicle.step(n)
                if self.sense_and_control(n, t):
                    if to_end and self.timeline.finished(t, self.flight.status()):
                        ended = True
                        break
                    if until_s is not None and t >= until_s - 1e-9:
                        break
                    clock.after_control(t)
                if progress and int(t - self.t0_s) > shown:
                    bar.update(int(t - self.t0_s) - shown)
                    shown = int(t - self.t0_s)
            if progress and shown < total:  # ended early (landed): the bar ends full
                bar.update(total - shown)
        finally:
            bar.close()
        return ended

    def sense_and_control(self, n: int, t: float) -> bool:
        """What follows the vehicle's physics step ``n`` (at ``t`` s): the capture at the
        camera rate, the estimates due, and at the control rate the control step.
        True when it was a control step. :meth:`run` calls it after each step; a fleet
        (``sim/fleet.py``) steps every UAV's vehicle first, then calls it for each."""
        self.sense(n, t)
        return self.control_step(n, t)

    def sense(self, n: int, t: float) -> None:
        """The first half of :meth:`sense_and_control`: the capture at the camera rate
        and the estimates due (what a fleet may run for several UAVs at once)."""
        pipeline = self.pipeline
        if n % self.camera_steps == 0:
            pipeline.capture(t)
        if pipeline.due(t):
            self.vehicle.sync()
            pipeline.deliver(t)

    def control_step(self, n: int, t: float) -> bool:
        """The second half of :meth:`sense_and_control`: the control step at the control
        rate; True when it was one."""
        if n % self.control_steps == 0:
            self.vehicle.sync()
            self.control(t)
            return True
        return False

    def advance(self, t_s: float) -> float:
        """Step to the control step at or after ``t_s`` (or the scenario's end); returns
        the loop's time then."""
        self.run(until_s=t_s)
        return self.now_s()

    def close(self) -> None:
        """End the pipeline's drawing thread (``render_ahead``; idempotent, and
        :meth:`result` does it): for a run that ends without a result (an error, a stop)."""
        self.pipeline.close()

    # -- the result ------------------------------------------------------------------------------

    def result(self, scenario: Scenario, ended: bool, sim_time_s: float,
               wall_time_s: float, metrics_extra: dict[str, Any] | None = None) -> SimResult:
        """The run's :class:`SimResult` (``scenario`` as the caller gave it; metrics with
        ``metrics_extra`` as their extra keys)."""
        records, timeline = self.records, self.timeline
        self.pipeline.close()
        records.end_run()
        log = Table.from_rows(LOG_COLUMNS, records.rows)
        frames = Table.from_rows(FRAME_COLUMNS, records.frame_rows)
        if not len(frames):
            frames = Table({name: np.zeros(0) for name in FRAME_COLUMNS})
        touchdown = self.vehicle.touchdown(timeline.landing_yaw, timeline.flown)
        metrics = compute_metrics(self.scenario, self.seed, records, touchdown,
                                  land_command_t=timeline.land_command_t,
                                  end_reached=timeline.end_reached, sim_time_s=sim_time_s,
                                  wall_time_s=wall_time_s, setup_time_s=self.setup_time_s,
                                  log=log, frames=frames)
        if metrics_extra is not None:
            metrics = metrics.replace(extra=metrics_extra)
        if not ended and scenario.end is not None:
            records.event("world", f"the scenario's end condition did not hold by duration_s = "
                                   f"{scenario.duration_s:g} s")
        timing = dict(self.timing)
        timing["setup"] = self.setup_time_s
        beside = ("render",) if self.pipeline.render_ahead else ()  # on its own thread
        timing["other"] = wall_time_s - sum(v for k, v in timing.items()
                                            if k not in beside)  # physics, sensors, bookkeeping
        return SimResult(scenario=scenario, seed=self.seed, log=log, frames=frames,
                         events=tuple(records.events), phases=tuple(records.phases),
                         metrics=metrics, wall_time_s=wall_time_s, sim_time_s=sim_time_s,
                         landing_yaw_rad=timeline.landing_yaw, extra={"timing_s": timing})
