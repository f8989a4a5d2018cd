"""The closed-loop simulator: a scenario flown by perch's own flight code.

:func:`run_scenario` flies a scenario on the simulation loop
(:class:`perch.sim.loop.SimulationLoop`) with the built-in vehicle
(:class:`~perch.sim.vehicle.BuiltinVehicle`: wind, robot and multirotor stepped at the
physics rate, default 240 Hz) or, with ``autopilot="mavlink"``, the same vehicle behind
MAVLink on loopback (:class:`~perch.sim.vehicle.LoopbackVehicle`), in lockstep
(:class:`~perch.sim.clock.LockstepClock`):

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
  gives no estimate (:class:`perch.sim.pipeline.EstimatorPipeline`).
- **Controller**: :class:`perch.mission.controller.HighLevelController` steps at
  its control rate with the estimates that arrived since its last step and the
  :class:`~perch.messages.VehicleStatus`; its action goes to the autopilot. The
  scenario's timeline (:class:`perch.sim.timeline.Timeline`) sends it commands, as a
  ground station would. Nothing of the world frame reaches it. The pairing of frames
  with the attitude, the controller step and the application of its action are
  :class:`perch.flight.loop.FlightLoop`'s, the very code ``perch fly`` runs on a real
  vehicle.

The same scenario and seed give the same run, bit for bit (every random thing
draws from generators spawned from the seed). :func:`run_scenario` returns a
:class:`SimResult`: the time series (``log``, one row per control step), the
estimator's frames (``frames``), the events and the metrics (``docs/simulator.md``).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from perch.camera import CameraModel
from perch.flight.record import FlightRecorder
from perch.pattern import PAPER_PATTERN, Pattern
from perch.sim.clock import LockstepClock
from perch.sim.loop import RunSeeds, SimulationLoop, build_world
from perch.sim.pipeline import image_motion_px
from perch.sim.results import (
    FRAME_COLUMNS,
    LOG_COLUMNS,
    FrameRecord,
    Phase,
    SimEvent,
    SimResult,
    Table,
)
from perch.sim.scenario import Scenario
from perch.sim.vehicle import BuiltinVehicle, LoopbackVehicle, SimVehicle

__all__ = [
    "AUTOPILOTS",
    "FRAME_COLUMNS",
    "LOG_COLUMNS",
    "FrameRecord",
    "Phase",
    "SimEvent",
    "SimResult",
    "Table",
    "image_motion_px",
    "run_scenario",
]

#: What flies the scenario's vehicle: the simulator's adapter, or MAVLink on loopback.
AUTOPILOTS = ("sim", "mavlink")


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
    if autopilot not in AUTOPILOTS:
        raise ValueError(f"autopilot must be one of {AUTOPILOTS}, got {autopilot!r}")
    camera = camera if camera is not None else CameraModel.paper_default()
    wall0 = time.perf_counter()
    world = build_world(scenario, RunSeeds.from_seed(seed))
    vehicle: SimVehicle = (LoopbackVehicle(world, camera, scenario.vehicle.airborne)
                           if autopilot == "mavlink" else BuiltinVehicle(world, camera))
    loop: SimulationLoop | None = None
    try:
        loop = SimulationLoop(scenario, seed, world=world, vehicle=vehicle,
                              clock=LockstepClock(), camera=camera, pattern=pattern,
                              render=render, on_frame=on_frame, flight_log=recorder)
        loop.setup_time_s = time.perf_counter() - wall0
        ended = loop.run(progress=progress)
    except BaseException:
        if loop is not None:
            loop.close()
        raise
    finally:
        vehicle.close()
    wall = time.perf_counter() - wall0
    return loop.result(scenario, ended, loop.now_s(), wall)
