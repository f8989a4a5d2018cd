"""The simulation loop composed of parts (perch.sim.loop): one scheduler for every mode,
the parts' public interfaces, and the clocks."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import perch.sim
from perch.camera import CameraModel
from perch.messages import RelativePose
from perch.mission.commands import GoTo
from perch.pattern import PAPER_PATTERN
from perch.sim.clock import LockstepClock, VehicleClock, WallClock
from perch.sim.loop import RunSeeds, SimulationLoop, build_world
from perch.sim.runner import run_scenario
from perch.sim.scenario import Trigger, load_scenario, scenario_from_dict
from perch.sim.vehicle import BuiltinVehicle

SIM_DIR = Path(perch.sim.__file__).parent

#: Up at 0.2 s, autonomous once there: a short run without rendering.
HOP = {"name": "hop", "duration_s": 3.0,
       "timeline": [{"label": "up", "at_s": 0.2,
                     "command": {"type": "takeoff", "height_m": 1.0}},
                    {"label": "there", "when": "reached",
                     "command": {"type": "set_mode", "mode": "autonomous"}}]}


def _loop(scenario_dict: dict[str, object] = HOP, clock: object | None = None,
          seed: int = 0) -> SimulationLoop:
    scenario = scenario_from_dict(scenario_dict)
    world = build_world(scenario, RunSeeds.from_seed(seed))
    camera = CameraModel.paper_default()
    return SimulationLoop(scenario, seed, world=world, vehicle=BuiltinVehicle(world, camera),
                          clock=clock if clock is not None else LockstepClock(),  # type: ignore[arg-type]
                          camera=camera, pattern=PAPER_PATTERN, render=False)


# --------------------------------------------------------------------------- the code itself


def test_no_sim_class_subclasses_a_private_class_and_one_module_schedules() -> None:
    """Every mode composes SimulationLoop: nothing in perch/sim derives from a private class,
    and the physics-step loop (capture, deliver, control) is written once, in loop.py."""
    schedulers = []
    for path in sorted(SIM_DIR.glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                for base in node.bases:
                    name = base.id if isinstance(base, ast.Name) else \
                        base.attr if isinstance(base, ast.Attribute) else ""
                    assert not name.startswith("_"), f"{path.name}: {node.name}({name})"
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                    and node.func.attr == "capture":
                schedulers.append(path.name)
    assert schedulers == ["loop.py"]


def test_every_mode_runs_on_the_simulation_loop() -> None:
    from perch.sim.external import ExternalVehicle
    from perch.sim.live import LiveSimulation
    from perch.sim.vehicle import LoopbackVehicle

    live = LiveSimulation(load_scenario("empty"), render=False)
    assert isinstance(live._loop, SimulationLoop)
    assert isinstance(live._loop.clock, WallClock)
    assert isinstance(live._loop.vehicle, BuiltinVehicle)
    for part in ("now_s", "step", "sync", "camera_pose", "blur_px", "log_state", "touchdown",
                 "climbed", "start", "close"):
        assert callable(getattr(ExternalVehicle, part)) and callable(getattr(LoopbackVehicle,
                                                                              part))


# --------------------------------------------------------------------------- the loop


def test_advancing_in_pieces_gives_the_run_in_one_piece() -> None:
    whole = _loop()
    whole.run()
    pieces = _loop()
    assert pieces.advance(0.7) == pytest.approx(0.7)
    assert pieces.advance(1.9) == pytest.approx(1.9)
    pieces.run()
    assert pieces.records.rows == whole.records.rows
    assert [(e.t_s, e.text) for e in pieces.records.events] == \
        [(e.t_s, e.text) for e in whole.records.events]
    assert whole.now_s() == pytest.approx(3.0)  # duration_s, no end condition


def test_a_clock_that_refuses_ends_the_run_at_that_step() -> None:
    class Refusing(LockstepClock):
        def wait_until(self, t_s: float) -> bool:
            return t_s < 1.0 - 1e-9

    loop = _loop(clock=Refusing())
    assert loop.run() is False
    assert loop.now_s() == pytest.approx(1.0 - loop.dt_s)
    result = loop.result(loop.scenario, False, loop.now_s(), 1.0)
    assert result.log["t_s"][-1] < 1.0 and result.metrics.sim_time_s == pytest.approx(
        1.0 - loop.dt_s)


def test_the_end_condition_ends_the_run_and_the_result_says_so() -> None:
    ends = {**HOP, "duration_s": 20.0, "end": {"when": "reached", "delay_s": 0.5}}
    loop = _loop(ends)
    assert loop.run() is True
    assert loop.timeline.end_reached and 1.7 <= loop.now_s() < 20.0
    assert loop.result(loop.scenario, True, loop.now_s(), 1.0).metrics.end_condition_held


def test_the_time_origin_shifts_the_timeline_and_the_end() -> None:
    loop = _loop()
    loop.begin(5.0)
    assert loop.n_end == round(8.0 * loop.physics_hz)
    status = loop.flight.status()
    at = Trigger(at_s=0.2)
    assert loop.timeline.trigger_holds(at, 0.2, status, None) == (False, None)
    assert loop.timeline.trigger_holds(at, 5.2, status, None) == (True, 5.2)
    with pytest.raises(RuntimeError, match="before the run starts"):
        loop.start()
        loop.begin(1.0)


def test_ground_station_commands_are_booked_like_the_timeline_s() -> None:
    loop = _loop()
    goto = GoTo(RelativePose(0.1, 0.2, 1.5, 0.3))
    loop.timeline.command_accepted(goto, 2.0)
    assert loop.timeline.landing_yaw == 0.3 and loop.timeline.target is goto
    assert loop.timeline.last_command is goto and loop.timeline.land_command_t is None


def test_run_scenario_is_the_loop_with_the_builtin_vehicle_and_a_lockstep_clock() -> None:
    scenario = scenario_from_dict(HOP)
    a = run_scenario(scenario, 0, render=False)
    loop = _loop()
    loop.run()
    assert a.log.equals(loop.result(scenario, False, loop.now_s(), 1.0).log)


# --------------------------------------------------------------------------- clocks


def test_wall_clock_paces_after_control_steps_and_restarts_when_behind() -> None:
    now = [100.0]
    slept: list[float] = []
    said: list[str] = []
    clock = WallClock(2.0, lambda: now[0], slept.append, max_lag_s=0.5,
                      on_event=lambda source, text: said.append(f"{source}: {text}"))
    clock.begin(10.0)
    assert clock.wait_until(10.5)
    clock.after_control(11.0)  # 1 s simulated at 2x: 0.5 s of wall time ahead
    assert slept == [pytest.approx(0.5)]
    now[0] = 103.0  # 3 s of wall time later, only 0.5 s more simulated: behind
    clock.after_control(11.5)
    clock.after_control(11.5)
    assert slept == [pytest.approx(0.5)] and clock.lag_restarts == 1
    assert said == ["world: the simulation runs behind the wall clock by more than 0.5 s "
                    "(speedup 2): pacing restarted"]
    with pytest.raises(ValueError, match="speedup must be > 0"):
        WallClock(0.0)


def test_vehicle_clock_waits_for_the_vehicle_and_ends_on_a_lost_link() -> None:
    times = iter([1.0, 1.0, 1.02, 3.0])
    link = [True]
    said: list[str] = []
    clock = VehicleClock(lambda: next(times), lambda: link[0], stall_timeout_s=10.0,
                         lag_warning_s=1.0, on_event=lambda s, t: said.append(t), poll_s=0.0)
    clock.begin(1.0)
    assert clock.wait_until(1.01)  # waits while the vehicle is at 1.0 s, goes at 1.02 s
    assert clock.max_lag_s == pytest.approx(0.01) and said == []
    assert clock.wait_until(1.5)  # the vehicle is at 3 s: 1.5 s behind, said once
    assert said == ["perch is 1.5 s behind the vehicle's clock (rendering and estimating "
                    "slower than the vehicle runs; lower SITL's --speedup)"]
    link[0] = False
    stuck = VehicleClock(lambda: 1.0, lambda: link[0], stall_timeout_s=10.0,
                         lag_warning_s=1.0, on_event=lambda s, t: said.append(t), poll_s=0.0)
    stuck.begin(1.0)
    assert not stuck.wait_until(2.0)
    assert said[-1] == "the link to the vehicle is lost: the run ends"
