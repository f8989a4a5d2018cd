"""The flight loop shared by the simulator and ``perch fly``, against the simulator's autopilot."""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest

from perch.camera import CameraModel
from perch.cli import main as cli_main
from perch.flight import FlightEvent, FlightLoop
from perch.logs import TOPICS, FlightLogReader
from perch.messages import PoseEstimate, VelocitySetpoint
from perch.mission import Action, ControllerOutput, HighLevelController, Mode, SetMode, TakeOff
from perch.pattern import PAPER_PATTERN
from perch.sim.autopilot import SimAutopilot
from perch.sim.multirotor import FlightMode, MultirotorConfig
from perch.sim.render import Renderer
from perch.sim.robot import Robot, RobotConfig
from perch.sim.wind import Wind, WindConfig
from perch.sim.world import World
from perch.vision import PoseEstimator


def _world(airborne: bool = False, height_m: float = 1.5) -> World:
    cfg = MultirotorConfig.default()
    robot = Robot(RobotConfig(), cfg.dt_s)
    wind = Wind(WindConfig(), cfg.dt_s, np.random.default_rng(0))
    position = None
    if airborne:
        x, y, z = robot.pattern_origin_w()
        position = (x, y, z + height_m)
    return World(cfg, robot, wind, np.random.default_rng(1), vehicle_position_w=position,
                 airborne=airborne)


def _advance(world: World, ap: SimAutopilot, duration_s: float) -> None:
    for _ in range(round(duration_s / world.dt_s)):
        world.step()
        ap.poll()


def _out(t_s: float, action: Action, setpoint: VelocitySetpoint | None = None,
         height_m: float | None = None) -> ControllerOutput:
    return ControllerOutput(t_s=t_s, action=action, setpoint=setpoint, mode=Mode.AUTONOMOUS,
                            state="test", takeoff_height_m=height_m)


def test_each_action_reaches_the_autopilot_and_the_sent_setpoint_is_reported() -> None:
    world = _world()
    ap = SimAutopilot(world)
    events: list[FlightEvent] = []
    loop = FlightLoop(HighLevelController(), ap, on_event=events.append)

    assert loop.apply(_out(0.0, Action.NONE)) == (Action.NONE, None, None)
    assert loop.apply(_out(0.0, Action.TAKEOFF, height_m=1.5))[0] is Action.TAKEOFF
    assert ap.flight_mode is FlightMode.TAKEOFF
    _advance(world, ap, 4.0)
    assert ap.status().altitude_m == pytest.approx(1.5, abs=0.1)

    sp = VelocitySetpoint(world.t_s, 0.5, 0.0, 0.0, 0.0)
    applied, sent, error = loop.apply(_out(world.t_s, Action.SEND_VELOCITY, sp))
    assert (applied, sent, error) == (Action.SEND_VELOCITY, sp, None)
    assert ap.setpoints_sent == 1
    _advance(world, ap, 1.0)
    assert ap.status().velocity_s is not None and ap.status().velocity_s[0] > 0.3

    applied, sent, _ = loop.apply(_out(world.t_s, Action.HOLD))
    assert applied is Action.HOLD and sent == VelocitySetpoint.zero(world.t_s)

    assert loop.apply(_out(world.t_s, Action.LAND))[0] is Action.LAND
    assert ap.flight_mode is FlightMode.LAND
    assert events == []


def test_a_refusal_is_an_event_once_per_distinct_message() -> None:
    world = _world()  # on the ground: velocity set-points are refused
    ap = SimAutopilot(world)
    events: list[FlightEvent] = []
    loop = FlightLoop(HighLevelController(), ap, on_event=events.append)
    sp = VelocitySetpoint(0.0, 1.0, 0.0, 0.0, 0.0)
    for k in range(3):
        applied, sent, error = loop.apply(_out(0.1 * k, Action.SEND_VELOCITY, sp))
        assert applied is Action.NONE and sent is None
        assert error is not None and "refused" in error
    assert [e.source for e in events] == ["autopilot"]
    assert "refused" in events[0].text
    loop.apply(_out(0.3, Action.TAKEOFF, height_m=-1.0))  # a different refusal
    assert len(events) == 2 and "height_m" in events[1].text


def test_step_runs_the_controller_on_the_status_and_takes_off_once() -> None:
    world = _world()
    ap = SimAutopilot(world)
    controller = HighLevelController()
    loop = FlightLoop(controller, ap)
    assert controller.command(TakeOff(1.5), 0.0).accepted
    actions = []
    for _ in range(120):
        _advance(world, ap, 0.05)
        t = world.t_s
        step = loop.step(t)
        actions.append(step.applied)
        assert step.status.t_s == pytest.approx(t)
    assert actions.count(Action.TAKEOFF) == 1
    assert ap.status().in_air and ap.status().altitude_m == pytest.approx(1.5, abs=0.15)
    assert loop.last_step is not None and loop.last_step.output.state == "teleop"
    texts = [e.text for e in loop.drain_events()]
    assert any("take off" in x for x in texts) and any("take-off complete" in x for x in texts)
    assert loop.drain_events() == []


def test_a_frame_without_attitude_gives_no_estimate_and_says_so_once() -> None:
    world = _world(airborne=True)
    ap = SimAutopilot(world)
    _advance(world, ap, 0.5)
    camera = CameraModel.paper_default()
    estimator = PoseEstimator(camera, PAPER_PATTERN)
    loop = FlightLoop(HighLevelController(), ap, estimator)
    renderer = Renderer(camera, PAPER_PATTERN)
    image = renderer.render_from_body(world.vehicle.T_w_b(), world.robot.T_w_p())
    # Newer than any attitude that has arrived (the stream has latency): none.
    for dt in (0.2, 0.3):
        frame = loop.process_frame(image, world.t_s + dt)
        assert frame.attitude is None and frame.result is None and frame.estimate is None
        assert "no attitude" in frame.reason
    said = loop.drain_events()
    assert len(said) == 1 and said[0].source == "camera" and "no attitude" in said[0].text
    # At a time inside the history: the estimate, with that capture time.
    t_capture = world.t_s - 0.1
    frame = loop.process_frame(image, t_capture)
    assert frame.attitude is not None and frame.attitude.t_s == t_capture
    est = frame.estimate
    assert isinstance(est, PoseEstimate) and est.t_s == t_capture and frame.reason == ""
    assert est.uav_in_pattern.z_m == pytest.approx(1.5, abs=0.1)
    assert [e.text for e in loop.drain_events()] == [
        "the attitude at the frames' capture time is known again"]


class _LookupFails(SimAutopilot):
    def attitude_at(self, t_s: float) -> None:
        raise IndexError("history index out of range")


def test_an_attitude_lookup_that_raises_skips_the_frame_with_the_reason() -> None:
    world = _world(airborne=True)
    ap = _LookupFails(world)
    _advance(world, ap, 0.2)
    loop = FlightLoop(HighLevelController(), ap, PoseEstimator(CameraModel.paper_default(),
                                                               PAPER_PATTERN))
    image = np.zeros((480, 848), np.uint8)
    for t in (0.1, 0.15):
        frame = loop.process_frame(image, t)
        assert frame.attitude is None and frame.estimate is None
        assert "attitude lookup at the capture time" in frame.reason
        assert "IndexError: history index out of range" in frame.reason
    said = loop.drain_events()
    assert len(said) == 1 and "IndexError" in said[0].text


class _SlowTakeoff(SimAutopilot):
    """The simulator's autopilot whose take-off returns only when released, as a real
    autopilot's returns only at the height."""

    def __init__(self, world: World) -> None:
        super().__init__(world)
        self.release = threading.Event()
        self.started = threading.Event()

    def arm_and_takeoff(self, height_m: float) -> None:
        super().arm_and_takeoff(height_m)
        self.started.set()
        assert self.release.wait(5.0)


def test_background_take_off_lets_the_loop_go_on_and_queues_a_land() -> None:
    world = _world()
    ap = _SlowTakeoff(world)
    loop = FlightLoop(HighLevelController(), ap, background_commands=True)
    assert loop.apply(_out(0.0, Action.TAKEOFF, height_m=1.5))[0] is Action.TAKEOFF
    assert ap.started.wait(5.0) and loop.pending.startswith("take-off")
    # While it climbs: set-points are not sent (said once), a LAND waits for it.
    sp = VelocitySetpoint(0.1, 1.0, 0.0, 0.0, 0.0)
    assert loop.apply(_out(0.1, Action.SEND_VELOCITY, sp)) == (Action.NONE, None, None)
    assert loop.apply(_out(0.2, Action.SEND_VELOCITY, sp)) == (Action.NONE, None, None)
    assert loop.apply(_out(0.3, Action.LAND)) == (Action.NONE, None, None)
    assert ap.setpoints_sent == 0
    said = [e.text for e in loop.drain_events()]
    assert said == ["send_velocity not sent: take-off to 1.5 m in progress"]
    ap.release.set()
    assert loop.wait_pending(5.0)
    _advance(world, ap, 1.0)
    loop.decide(1.0, None, ap.status())
    assert loop.apply(_out(1.0, Action.NONE))[0] is Action.LAND  # the queued one
    assert loop.wait_pending(5.0)
    assert ap.flight_mode is FlightMode.LAND


def test_shutdown_holds_or_lands_and_then_sends_nothing() -> None:
    for land in (False, True):
        world = _world(airborne=True)
        ap = SimAutopilot(world)
        loop = FlightLoop(HighLevelController(), ap)
        sp = VelocitySetpoint(0.0, 1.0, 0.0, 0.0, 0.0)
        loop.apply(_out(0.0, Action.SEND_VELOCITY, sp))
        _advance(world, ap, 0.5)
        done = loop.shutdown(world.t_s, land=land)
        assert done == ("LAND" if land else "hold")
        assert ap.flight_mode is (FlightMode.LAND if land else FlightMode.GUIDED)
        n = ap.setpoints_sent
        assert loop.apply(_out(world.t_s, Action.SEND_VELOCITY, sp)) == (Action.NONE, None, None)
        assert ap.setpoints_sent == n
        if not land:
            _advance(world, ap, 2.0)
            v = ap.status().velocity_s
            assert v is not None and math.hypot(*v) < 0.1  # stopped and holding
    world = _world()
    loop = FlightLoop(HighLevelController(), SimAutopilot(world))
    assert loop.shutdown(0.0) == "nothing (on the ground)"


def test_set_mode_through_the_controller_then_hold_sends_zero() -> None:
    world = _world(airborne=True)
    ap = SimAutopilot(world)
    controller = HighLevelController()
    loop = FlightLoop(controller, ap)
    _advance(world, ap, 0.1)
    loop.step(world.t_s)  # on the ground state sees the vehicle in the air: teleop
    assert controller.command(SetMode(Mode.AUTONOMOUS), world.t_s).accepted
    _advance(world, ap, 0.05)
    step = loop.step(world.t_s)
    assert step.output.state == "hold" and step.applied is Action.HOLD
    assert step.sent == VelocitySetpoint.zero(world.t_s)


# ------------------------------------------------------------------- flight log of perch sim


def test_perch_sim_writes_a_flight_log_that_perch_replay_reruns(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert cli_main(["sim", "--scenario", "smoke", "--out", str(out), "--no-video",
                     "--quiet"]) == 0
    assert "log.mcap" in capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    log_path = out / "log.mcap"
    with FlightLogReader(log_path) as log:
        assert log.clock == "sim" and log.camera is not None and log.pattern is not None
        assert log.info["scenario"] == "smoke"
        frames = list(log.values(TOPICS["image"]))
        outputs = list(log.values(TOPICS["mode"]))
        setpoints = list(log.values(TOPICS["setpoint"]))
        events = [e.text for e in log.values(TOPICS["events"])]
        truth = list(log.values(TOPICS["truth"]))
    # Images at most 3.5 a second (open_flight_log), of the 14 a second consumed; the
    # truth (and estimate) of every consumed frame.
    assert len(truth) == metrics["estimator_frames"] > 50 and "uav_in_pattern" in truth[0].values
    assert 0.2 * len(truth) < len(frames) <= 0.25 * len(truth) + 1
    assert outputs[-1].state == "landed" and len(setpoints) > 20
    assert any(e.startswith("timeline: ") and "land: accepted" in e for e in events)
    assert cli_main(["replay", str(log_path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["frames"] == len(frames)
    assert report["recorded_detected"] == report["replayed_detected"] > 15
    # The recorded attitude is the one each frame was paired with: only JPEG differs.
    assert report["replayed_vs_recorded"]["rms_position_m"] < 0.002
    assert report["replayed_vs_truth"]["pairs"] == report["replayed_detected"]
    assert report["replayed_vs_truth"]["rms_position_m"] < 0.03


def test_perch_sim_no_log(tmp_path: Path) -> None:
    scenario = tmp_path / "short.yaml"
    scenario.write_text("name: short\nduration_s: 0.5\nvehicle: {airborne: true, height_m: 1}\n"
                        "timeline: [{at_s: 0.1, command: hold}]\n")
    out = tmp_path / "run"
    assert cli_main(["sim", "--scenario", str(scenario), "--out", str(out), "--no-video",
                     "--quiet", "--no-log"]) == 0
    assert (out / "metrics.json").exists() and not (out / "log.mcap").exists()
