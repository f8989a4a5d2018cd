"""Several UAVs and robots in one simulated world (issue 16): ``perch sim --scenario fleet-*``.

Each UAV is flown exactly as a single one is: its own
:class:`~perch.sim.loop.SimulationLoop` of the same parts (its
:class:`~perch.sim.vehicle.BuiltinVehicle` in its :class:`~perch.sim.world.World`, its
estimator pipeline, controller, generator, timeline and records). What makes them one
world:

- one wind (every world's wind is drawn from the fleet's one wind seed, so all feel the
  same gusts) and one ground (the same ground seed: every camera sees the same field);
- every world knows the other robots (:attr:`World.other_robots`): their platforms are
  surfaces a UAV can touch down on (``"other platform"``: not its own robot);
- every camera draws every robot's platform with its pattern
  (:meth:`perch.sim.render.Renderer.render_from_body` ``others``);
- every UAV's estimator knows the other patterns as foreign
  (:class:`perch.vision.estimator.PoseEstimator` ``foreign``): it never takes another
  robot's markers for its own robot's.

The fleet coordinates the landings at run time (:class:`perch.fleet.LandingCoordinator`):
a UAV's Land is held (refused with the reason, resent by its timeline every ``retry_s``)
while a UAV of higher priority (earlier in the fleet: a lower altitude layer) whose
robot is within 2 m of its own is still to land or landing; it goes on once that one
has landed or failed. Each hold, release and failure is an event (source ``fleet``) in
the UAVs' ``events.jsonl``. A failed UAV (its target-loss failsafe hovering or handing
control back, a touchdown anywhere but on its own robot, its run ended unlanded)
changes nothing for the others but the landing order: they keep their layers and
timelines.

The loops are stepped in lockstep, physics step by physics step, in the order of
:meth:`SimulationLoop.run`: first every world steps (so every robot is where it is at
that time before any camera renders it), then every UAV's camera and the estimates due
(:meth:`SimulationLoop.sense`; with ``threads`` > 1 on that many threads at once: they
share nothing but the read-only ground texture and the robots' poses, which do not change
until the next world step), then, UAV by UAV in the fleet's order, the control steps
(:meth:`SimulationLoop.control_step`: the landing order reads the UAVs before). The run
is the same whatever ``threads`` (tested); rendering and detection spend most of their
time in OpenCV and NumPy, which release the GIL, so the threads use several cores. The
run ends when every UAV's scenario end has held, or at the fleet's ``duration_s``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from perch.camera import CameraModel
from perch.fleet import LandingCoordinator, LandingPhase, SeparationMonitor, SeparationViolation
from perch.geometry import invert_transform
from perch.mission.commands import Command, CommandResult, Land
from perch.mission.controller import HighLevelController
from perch.mission.states import State
from perch.sim.clock import LockstepClock
from perch.sim.fleet_scenario import FleetScenario
from perch.sim.loop import RunSeeds, SimulationLoop, build_world
from perch.sim.render import Renderer
from perch.sim.results import FrameRecord, SimResult
from perch.sim.vehicle import BuiltinVehicle
from perch.sim.world import World
from perch.vision import EstimatorConfig, PoseEstimator

if TYPE_CHECKING:
    from perch.flight.record import FlightRecorder

__all__ = ["MIN_SEPARATION_M", "FleetResult", "FleetRun", "fleet_metrics", "run_fleet"]

#: The separation the fleet's rule keeps (perch.fleet.separation), m: closer is recorded.
MIN_SEPARATION_M = 2.0


class _FleetRenderer:
    """One UAV's camera in the fleet's world: its robot's platform and every other one.
    Counts the frames in which another robot's pattern origin is in the image
    (:attr:`shared_view_frames`)."""

    def __init__(self, own: Renderer, others: list[tuple[Renderer, World]]) -> None:
        self.own = own
        self.others = others
        self.shared_view_frames = 0

    def render_from_body(self, T_w_b: NDArray[np.float64], T_w_p: NDArray[np.float64],
                         **kwargs: Any) -> NDArray[np.uint8]:
        # world.robot, read now: the timeline replaces a robot when it starts it.
        others = [(renderer, world.robot.T_w_p()) for renderer, world in self.others]
        camera = self.own.camera
        T_c_w = invert_transform(T_w_b @ camera.T_b_c)
        for _, T_w_q in others:
            origin_c = T_c_w[:3, :3] @ T_w_q[:3, 3] + T_c_w[:3, 3]
            if origin_c[2] > 0.05:
                u, v = camera.project(origin_c.reshape(1, 3))[0]
                if 0 <= u < camera.width_px and 0 <= v < camera.height_px:
                    self.shared_view_frames += 1
                    break
        return self.own.render_from_body(T_w_b, T_w_p, others=others, **kwargs)


@dataclass
class _Member:
    name: str
    loop: SimulationLoop
    foreign_frames: int = 0
    ended_t_s: float | None = None
    #: The UAVs its Land is held for now (empty when it is not held).
    held_for: tuple[int, ...] = ()


class _LandingGate:
    """What UAV ``k``'s timeline sends its commands to: its controller, except that a
    Land the landing order holds is refused (the timeline resends it), with an event
    when the hold starts and when it ends."""

    def __init__(self, controller: HighLevelController, k: int, members: list[_Member],
                 coordinator: LandingCoordinator, worlds: list[World]) -> None:
        self.controller = controller
        self.k = k
        self.members = members
        self.coordinator = coordinator
        self.worlds = worlds

    def command(self, cmd: Command, t_s: float) -> CommandResult:
        member, coordinator = self.members[self.k], self.coordinator
        if isinstance(cmd, Land):
            points = np.array([w.robot.T_w_p()[:2, 3] for w in self.worlds])
            waits = coordinator.waits_for(self.k, points)
            if waits:
                why = coordinator.describe_wait(waits)
                if set(waits) != set(member.held_for):
                    member.loop.event("fleet", f"holds its Land: {why}")
                member.held_for = waits
                return CommandResult(False, f"held by the landing order: {why}")
            if member.held_for:
                member.loop.event("fleet", "Land released: "
                                  + coordinator.describe_release(member.held_for))
                member.held_for = ()
        return self.controller.command(cmd, t_s)


def _landing_phase(member: _Member, ended: bool) -> tuple[LandingPhase, str]:
    """Where UAV ``member`` is with its landing now, and why if it failed."""
    loop = member.loop
    timeline, vehicle = loop.timeline, loop.world.vehicle
    touchdown = vehicle.touchdown
    if vehicle.landed and timeline.flown and touchdown is not None:
        if touchdown.surface == "platform":
            return LandingPhase.LANDED, ""
        return LandingPhase.FAILED, f"touched down on the {touchdown.surface}"
    state = loop.controller.state
    if state == State.FAILSAFE.value:
        return LandingPhase.FAILED, "its target-loss policy gave up (failsafe: hovering)"
    if state == State.TELEOP.value and timeline.land_command_t is not None:
        return LandingPhase.FAILED, "control handed back to the operator (failsafe)"
    # autopilot_land is still landing: the centred hand-off of the final metres, or the
    # failsafe "land where it is"; its touchdown says whether it landed on its robot.
    if timeline.land_command_t is not None:
        phase = LandingPhase.LANDING
    elif any(isinstance(e.command, Land)
             for e in timeline.scenario.timeline[timeline.next_entry:]):
        phase = LandingPhase.TO_LAND
    else:
        return LandingPhase.NOT_LANDING, ""
    if ended:
        return LandingPhase.FAILED, "its run ended before it landed"
    return phase, ""


def _update_landing(coordinator: LandingCoordinator, members: list[_Member], k: int) -> None:
    """UAV ``k``'s landing phase into ``coordinator``; when it has just failed, an event
    for every other UAV (what they do: keep their layers, stop waiting for it)."""
    member = members[k]
    phase, reason = _landing_phase(member, member.ended_t_s is not None)
    if coordinator.set_phase(k, phase, reason) and phase is LandingPhase.FAILED:
        for j, other in enumerate(members):
            if j != k:
                other.loop.event("fleet", f"{member.name} failed ({reason}): keeping my "
                                          f"layer; the landing order no longer waits for it")


@dataclass(frozen=True)
class FleetResult:
    """A fleet run: each UAV's own :class:`SimResult` (by name, in the fleet's order),
    and the fleet's figures (:func:`fleet_metrics`)."""

    fleet: FleetScenario
    seed: int
    results: dict[str, SimResult]
    robots: dict[str, str]
    foreign_frames: dict[str, int]
    shared_view_frames: dict[str, int]
    touchdown_t_s: dict[str, float | None]
    min_separation_m: float
    min_separation_t_s: float | None
    separation_violations: tuple[SeparationViolation, ...]
    sim_time_s: float
    wall_time_s: float
    #: With a ``robots`` list: each UAV's robot name and how it got it.
    assignment: dict[str, dict[str, str]] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)


def _member_seeds(seed: int, k: int) -> RunSeeds:
    """UAV ``k``'s world seeds: the fleet's one wind (shared world) and its own vehicle
    noise; UAV 0's are exactly a single run's (a one-UAV fleet flies as ``perch sim``
    does). Every UAV's loop gets the fleet's ``seed``: the same ground texture for all,
    and the same sequence of sensor-noise draws (a camera's noise is its own image's)."""
    shared = RunSeeds.from_seed(seed)
    if k == 0:
        return shared
    (vehicle,) = np.random.SeedSequence([seed, k]).spawn(1)
    return RunSeeds(wind=shared.wind, vehicle=vehicle, image=shared.image,
                    ground=shared.ground)


def run_fleet(fleet: FleetScenario, seed: int | None = None, *, progress: bool = False,
              camera: CameraModel | None = None,
              on_frame: Callable[[str, FrameRecord], None] | None = None,
              threads: int = 1,
              recorders: Mapping[str, FlightRecorder] | None = None) -> FleetResult:
    """Fly every UAV of ``fleet`` in one world (module docstring); ``seed`` defaults to
    the fleet's. ``on_frame(name, record)`` is called with every frame a UAV's estimator
    consumed (from a worker thread when ``threads`` > 1: the UAVs' cameras and estimators
    run on that many threads; the same run whatever the number). ``recorders``: a UAV's
    MCAP flight log by its name (the caller closes them; a name not in the fleet is a
    ``ValueError``)."""
    from tqdm import tqdm

    run = FleetRun(fleet, seed, camera=camera, on_frame=on_frame, threads=threads,
                   recorders=recorders)
    bar = tqdm(total=round(fleet.duration_s), unit="sim s", disable=not progress, leave=False,
               desc=fleet.name, dynamic_ncols=True)
    shown = 0
    try:
        while not run.done():
            t = run.step()
            if progress and int(t) > shown:
                bar.update(int(t) - shown)
                shown = int(t)
    finally:
        bar.close()
        run.close()
    return run.result()


class FleetRun:
    """The fleet's world and its UAVs' loops, stepped one physics step at a time
    (:meth:`step`) until :meth:`done`; :func:`run_fleet` in batch, the live fleet
    (:mod:`perch.sim.live_fleet`) paced to the wall clock (each UAV loop's own clock is
    lockstep: the fleet's stepping paces them all); ``keep_records``, ``render``: as
    :class:`~perch.sim.loop.SimulationLoop`'s."""

    def __init__(self, fleet: FleetScenario, seed: int | None = None, *,
                 camera: CameraModel | None = None,
                 on_frame: Callable[[str, FrameRecord], None] | None = None,
                 threads: int = 1, keep_records: int | None = None,
                 render: bool = True,
                 recorders: Mapping[str, FlightRecorder] | None = None) -> None:
        seed = fleet.seed if seed is None else int(seed)
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed!r}")
        if not (isinstance(threads, int) and not isinstance(threads, bool) and threads >= 1):
            raise ValueError(f"threads must be a whole number >= 1, got {threads!r}")
        recorders = dict(recorders or {})
        unknown = sorted(set(recorders) - {m.name for m in fleet.members})
        if unknown:
            raise ValueError(f"recorders for {unknown}: no such UAV in the fleet "
                             f"({', '.join(m.name for m in fleet.members)})")
        self.fleet, self.seed = fleet, seed
        camera = camera if camera is not None else CameraModel.paper_default()
        self._wall0 = time.perf_counter()
        worlds = [build_world(m.scenario, _member_seeds(seed, k))
                  for k, m in enumerate(fleet.members)]
        _link_robots(worlds)
        members: list[_Member] = []
        for k, (m, world) in enumerate(zip(fleet.members, worlds, strict=True)):
            member = _Member(m.name, None)  # type: ignore[arg-type]

            def frame(record: FrameRecord, member: _Member = member) -> None:
                if record.result is not None and record.result.foreign_ids:
                    member.foreign_frames += 1
                if on_frame is not None:
                    on_frame(member.name, record)

            loop = SimulationLoop(m.scenario, seed, world=world,
                                  vehicle=BuiltinVehicle(world, camera), clock=LockstepClock(),
                                  camera=camera, pattern=m.pattern, on_frame=frame,
                                  render=render, keep_records=keep_records,
                                  flight_log=recorders.get(m.name),
                                  render_ahead=False)  # _FleetRenderer reads the worlds
            foreign = [o.pattern for j, o in enumerate(fleet.members) if j != k]
            loop.flight.estimator = PoseEstimator(
                camera, m.pattern, EstimatorConfig(method=m.scenario.estimator.method),  # type: ignore[arg-type]
                foreign=foreign)
            member.loop = loop
            members.append(member)
        coordinator = LandingCoordinator(tuple(mb.name for mb in members),
                                         conflict_radius_m=MIN_SEPARATION_M)
        for k, mb in enumerate(members):
            mb.loop.timeline.controller = _LandingGate(  # type: ignore[assignment]
                mb.loop.controller, k, members, coordinator, worlds)
            _update_landing(coordinator, members, k)
        renderers = [mb.loop.pipeline.renderer for mb in members]
        for k, mb in enumerate(members):
            own = renderers[k]
            if own is not None:
                mb.loop.pipeline.renderer = _FleetRenderer(  # type: ignore[assignment]
                    own, [(r, worlds[j]) for j, r in enumerate(renderers)
                          if j != k and r is not None])
        setup_s = time.perf_counter() - self._wall0
        for k, (mb, m) in enumerate(zip(members, fleet.members, strict=True)):
            mb.loop.setup_time_s = setup_s / len(members)
            if m.robot_name:  # chosen from the scenario's robots list
                mb.loop.event("fleet", f"follows {m.robot_name} ({m.assignment})")
            mb.loop.start()
            _update_landing(coordinator, members, k)
        first = members[0].loop
        self._dt_s = first.dt_s
        self.control_steps, camera_steps = first.control_steps, first.camera_steps
        for mb in members[1:]:
            if (mb.loop.dt_s, mb.loop.control_steps, mb.loop.camera_steps) != (
                    self._dt_s, self.control_steps, camera_steps):
                raise ValueError(f"{mb.name}: its physics, control or camera rate differs "
                                 f"from {members[0].name}'s: a fleet runs one schedule")
        self.worlds, self.members, self.coordinator = worlds, members, coordinator
        self._n_end = round(fleet.duration_s * first.physics_hz)
        self.monitor = SeparationMonitor(min_separation_m=MIN_SEPARATION_M)
        self._open_spans: set[tuple[int, int]] = set()
        self.n = first.n
        self._pool = ThreadPoolExecutor(min(threads, len(members))) if threads > 1 else None

    @property
    def loops(self) -> list[SimulationLoop]:
        """Each UAV's loop, in the fleet's order."""
        return [mb.loop for mb in self.members]

    def now_s(self) -> float:
        """Simulated time of the last physics step (s)."""
        return self.members[0].loop.now_s()

    def done(self, to_end: bool = True) -> bool:
        """The fleet's ``duration_s`` is reached, or (``to_end``) every UAV's end held."""
        return self.n >= self._n_end or (
            to_end and all(mb.ended_t_s is not None for mb in self.members))

    def step(self) -> float:
        """One physics step of every world, the cameras and estimates due, then the control
        steps due, UAV by UAV (module docstring); returns the step's simulated time."""
        members, worlds = self.members, self.worlds
        self.n += 1
        n = self.n
        _link_robots(worlds)  # a timeline's start_robot replaces its world's robot
        times = []
        for mb in members:
            mb.loop.n = n
            times.append(mb.loop.vehicle.step(n))
        _sense(self._pool, members, n, times)
        for k, (mb, t) in enumerate(zip(members, times, strict=True)):
            loop = mb.loop
            if loop.control_step(n, t):
                if mb.ended_t_s is None and loop.timeline.finished(t, loop.flight.status()):
                    mb.ended_t_s = t
                _update_landing(self.coordinator, members, k)
        if n % self.control_steps == 0:
            self.monitor.update(times[0], [w.vehicle.position_w for w in worlds])
            _say_separation(self.monitor, self._open_spans, members)
        return times[0]

    def close(self) -> None:
        """Stop the camera threads and every vehicle (once; :meth:`result` still works)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        for mb in self.members:
            mb.loop.vehicle.close()

    def result(self) -> FleetResult:
        """The run so far as a :class:`FleetResult` (each UAV's result and the fleet's
        figures, :func:`fleet_metrics`)."""
        fleet, members = self.fleet, self.members
        wall = time.perf_counter() - self._wall0
        sim_time = self.now_s()
        results = {mb.name: mb.loop.result(mb.loop.scenario, mb.ended_t_s is not None,
                                           sim_time, wall / len(members)) for mb in members}
        robots = {m.name: m.pattern_source.rsplit("/", 1)[-1] for m in fleet.members}
        assignment = {m.name: {"robot": m.robot_name, "how": m.assignment}
                      for m in fleet.members if m.robot_name}
        monitor = self.monitor
        out = FleetResult(fleet=fleet, seed=self.seed, results=results, robots=robots,
                          foreign_frames={mb.name: mb.foreign_frames for mb in members},
                          shared_view_frames={
                              mb.name: getattr(mb.loop.pipeline.renderer,
                                               "shared_view_frames", 0)
                              for mb in members},
                          touchdown_t_s={mb.name: _touchdown_t_s(mb.loop) for mb in members},
                          min_separation_m=monitor.closest_m,
                          min_separation_t_s=monitor.closest_t_s,
                          separation_violations=tuple(monitor.all_violations()),
                          sim_time_s=sim_time, wall_time_s=wall, assignment=assignment)
        out.metrics.update(fleet_metrics(out))
        return out


def _sense(pool: ThreadPoolExecutor | None, members: list[_Member], n: int,
           times: list[float]) -> None:
    """Every UAV's camera and estimates due after physics step ``n`` (at ``times``), on
    ``pool``'s threads when more than one has something to do."""
    work = [(mb.loop, t) for mb, t in zip(members, times, strict=True)
            if n % mb.loop.camera_steps == 0 or mb.loop.pipeline.due(t)]
    if pool is None or len(work) < 2:
        for loop, t in work:
            loop.sense(n, t)
        return
    for future in [pool.submit(loop.sense, n, t) for loop, t in work]:
        future.result()


def _link_robots(worlds: list[World]) -> None:
    """Every world's other robots are the other worlds' robots now."""
    for k, world in enumerate(worlds):
        world.other_robots = tuple(w.robot for j, w in enumerate(worlds) if j != k)


def _touchdown_t_s(loop: SimulationLoop) -> float | None:
    """When the UAV touched down after flying (s; None: it did not)."""
    vehicle = loop.world.vehicle
    td = vehicle.touchdown
    return float(td.t_s) if vehicle.landed and td is not None and loop.timeline.flown else None


def _say_separation(monitor: SeparationMonitor, open_spans: set[tuple[int, int]],
                    members: list[_Member]) -> None:
    """An event in both UAVs' records when two come closer than the minimum, and when
    they are apart again."""
    now = {(v.a, v.b) for v in monitor.all_violations() if v.t_end_s is None}
    for a, b in sorted(now - open_spans):
        for me, other in ((a, b), (b, a)):
            members[me].loop.event("fleet", f"closer than {monitor.min_separation_m:g} m to "
                                            f"{members[other].name}")
    for a, b in sorted(open_spans - now):
        for me, other in ((a, b), (b, a)):
            members[me].loop.event("fleet", f"{monitor.min_separation_m:g} m from "
                                            f"{members[other].name} again")
    open_spans.clear()
    open_spans.update(now)


def fleet_metrics(result: FleetResult) -> dict[str, Any]:
    """``metrics.json`` of a fleet run: each UAV's single-run metrics in ``vehicles`` (a
    list in the fleet's order, each with its ``id``, ``robot`` (its pattern file),
    ``foreign_frames`` (frames whose estimate named another robot's markers as foreign)
    and ``shared_view_frames`` (frames with another robot's pattern origin in the
    image)), and:

    - ``all_landed_on_own_robot``: every UAV whose goal is to land touched down on its
      own robot's platform, and no UAV touched down anywhere else (null: no UAV is to
      land);
    - ``min_separation_m``: closest approach of two UAVs (body origins, sampled at the
      control rate), with its time ``min_separation_t_s``;
    - ``time_to_land_all_s``: the last of the landing UAVs' touchdowns (s; null unless
      ``all_landed_on_own_robot``);
    - ``goal_met``: every UAV met its own goal;
    - ``assignment`` (only with a ``robots`` list): for each UAV, ``robot`` (its robot's
      name) and ``how`` (``named``, or ``auto: ...`` with its distance);
    - ``realtime_factor``: simulated over wall seconds for the whole fleet."""
    names = list(result.results)
    vehicles = []
    touchdowns = []
    landers = 0
    all_own = True
    for name, res in result.results.items():
        metrics = res.metrics.to_dict()
        vehicles.append({"id": name, "robot": result.robots[name],
                         "foreign_frames": result.foreign_frames[name],
                         "shared_view_frames": result.shared_view_frames[name], **metrics})
        own = bool(metrics.get("landed_on_platform"))
        touchdown_t = result.touchdown_t_s[name]
        if res.metrics.goal == "land":
            landers += 1
            all_own = all_own and own and touchdown_t is not None
            if touchdown_t is not None:
                touchdowns.append(float(touchdown_t))
        elif touchdown_t is not None and not own:
            all_own = False  # touched down elsewhere (the ground, another robot)
    return {
        "scenario": result.fleet.name,
        "seed": result.seed,
        "vehicles": vehicles,
        "all_landed_on_own_robot": all_own if landers else None,
        "goal_met": all(res.metrics.goal_met for res in result.results.values()),
        "min_separation_m": (None if not math.isfinite(result.min_separation_m)
                             else round(result.min_separation_m, 4)),
        "min_separation_t_s": (None if result.min_separation_t_s is None
                               else round(result.min_separation_t_s, 4)),
        "separation_rule_m": MIN_SEPARATION_M,
        "separation_violations": [
            {"uavs": [names[v.a], names[v.b]], "t_start_s": round(v.t_start_s, 4),
             "t_end_s": None if v.t_end_s is None else round(v.t_end_s, 4),
             "min_m": round(v.min_m, 4)} for v in result.separation_violations],
        "time_to_land_all_s": round(max(touchdowns), 4) if landers and all_own else None,
        **({"assignment": result.assignment} if result.assignment else {}),
        "realtime_factor": round(result.sim_time_s / result.wall_time_s, 3)
        if result.wall_time_s > 0 else None,
        "sim_time_s": round(result.sim_time_s, 4),
        "wall_time_s": round(result.wall_time_s, 3),
    }
