"""perch.flight.fleet: the fleet's rules while it flies (landing order, separation, a
vehicle that fails) and a link that drops while the other vehicle flies on."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from perch.autopilot.mavlink import LocalPose, MavlinkAutopilot, MavlinkConfig
from perch.camera import CameraModel
from perch.control import ControlConfig
from perch.flight.fleet import FleetController, FleetFlight, FleetVehicle, LandingGate
from perch.flight.onboard import OnboardConfig, OnboardLoop, ScheduledCommand
from perch.messages import PoseEstimate, RelativePose, VehicleStatus
from perch.mission import HighLevelController, Hold, Land, TakeOff
from perch.mission.commands import CommandResult
from perch.mission.types import Action, ControllerOutput, Mode
from perch.pattern import load_pattern
from perch.sim.mavlink_endpoint import EndpointConfig, MavlinkSimEndpoint
from perch.sim.multirotor import MultirotorConfig, T_w_b_from_attitude
from perch.sim.render import Renderer
from perch.sim.robot import Robot, RobotConfig
from perch.sim.source import SimulatedSource
from perch.sim.wind import Wind, WindConfig
from perch.sim.world import World
from perch.vision import PoseEstimator

PATTERNS = Path(__file__).resolve().parents[1] / "perch" / "data" / "patterns"


def _status(in_air: bool) -> VehicleStatus:
    return VehicleStatus(t_s=0.0, armed=in_air, in_air=in_air, landed=not in_air, guided=True,
                         velocity_s=(0.0, 0.0, 0.0), yaw_rate_rad_s=0.0, altitude_m=2.0,
                         attitude=None)


class _Controller:
    """Records the commands it is given; its step says its state."""

    def __init__(self) -> None:
        self.commands: list[Any] = []
        self.state = "hover"
        self.mode = Mode.AUTONOMOUS

    def command(self, cmd: Any, t_s: float) -> CommandResult:
        self.commands.append(cmd)
        return CommandResult(True, "")

    def step(self, t_s: float, estimate: Any, vehicle: VehicleStatus) -> ControllerOutput:
        return ControllerOutput(t_s=t_s, action=Action.NONE, setpoint=None, mode=self.mode,
                                state=self.state)


def test_a_land_waits_for_the_lower_layer_within_the_radius_then_is_given() -> None:
    gate = LandingGate(["uav-1", "uav-2", "uav-3"], radius_m=2.0)
    gate.update(0, airborne=True, failed=False, landing_xy_m=(0.0, 0.0))
    gate.update(1, airborne=True, failed=False, landing_xy_m=(1.0, 0.5))   # near uav-1
    gate.update(2, airborne=True, failed=False, landing_xy_m=(10.0, 0.0))  # far from both
    inner = _Controller()
    second = FleetController(inner, gate, 1)
    inner.mode = Mode.TELEOPERATED  # a Land the controller refuses is its to refuse, now
    assert second.command(Land(), 0.9).reason == "" and len(inner.commands) == 1
    inner.commands.clear()
    inner.mode = Mode.AUTONOMOUS
    result = second.command(Land(), 1.0)
    assert result.accepted and "held: lands after uav-1" in result.reason
    assert inner.commands == [] and second.held
    out = second.step(1.1, None, _status(True))
    assert inner.commands == [] and out.events == ()
    # A far one is not held; uav-1, priority 0, never waits.
    third_inner, first_inner = _Controller(), _Controller()
    assert FleetController(third_inner, gate, 2).command(Land(), 1.0).reason == ""
    assert FleetController(first_inner, gate, 0).command(Land(), 1.0).reason == ""
    assert len(third_inner.commands) == 1 and len(first_inner.commands) == 1
    # uav-1 lands: the held Land is given at the next step, and said.
    gate.update(0, airborne=False, failed=False, landing_xy_m=(0.0, 0.0))
    out = second.step(2.0, None, _status(True))
    assert len(inner.commands) == 1 and isinstance(inner.commands[0], Land)
    assert out.events[0].startswith("landing order: uav-1 landed or failed: the held Land")
    assert not second.held


def test_a_failed_uav_is_not_waited_for_and_another_command_cancels_a_held_land() -> None:
    gate = LandingGate(["uav-1", "uav-2"], radius_m=2.0)
    gate.update(0, airborne=True, failed=False, landing_xy_m=(0.0, 0.0))
    gate.update(1, airborne=True, failed=False, landing_xy_m=(0.5, 0.0))
    inner = _Controller()
    second = FleetController(inner, gate, 1)
    assert second.command(Land(), 0.0).reason.startswith("held")
    result = second.command(Hold(), 0.1)
    assert result.accepted and "the held Land is cancelled" in result.reason
    assert [type(c) for c in inner.commands] == [Hold] and not second.held
    gate.update(0, airborne=True, failed=True, landing_xy_m=(0.0, 0.0))  # link lost
    assert second.command(Land(), 0.2).reason == ""
    assert gate.waiting_for(1) == ()
    # Where the own landing point is unknown, every higher-priority UAV in the air counts.
    gate.update(0, airborne=True, failed=False, landing_xy_m=(30.0, 0.0))
    gate.update(1, airborne=True, failed=False, landing_xy_m=None)
    assert gate.waiting_for(1) == ("uav-1",)
    assert FleetController(_Controller(), gate, 1).command(TakeOff(2.0), 0.0).accepted


@dataclass
class _Autopilot:
    """An adapter seen from the supervisor: position, heading, link, status."""

    x_m: float
    y_m: float
    yaw_enu_rad: float = 0.0
    link_ok: bool = True
    mode: str = "GUIDED"
    in_air: bool = True
    t_s: float = 10.0
    said: list[str] = field(default_factory=list)

    def status(self) -> VehicleStatus:
        return _status(self.in_air)

    def local_pose(self) -> LocalPose:
        return LocalPose(self.t_s, self.x_m, self.y_m, 3.0, 0.0, 0.0, 0.0, self.yaw_enu_rad, 0.0)

    def time_s(self) -> float:
        return self.t_s


@dataclass
class _Loop:
    autopilot: _Autopilot
    ended_because: str = ""
    failure: str | None = None


class _Session:
    def __init__(self) -> None:
        self.events: list[str] = []

    def add_event(self, t_s: float, source: str, text: str) -> None:
        self.events.append(f"{source}: {text}")


def _estimate(t_s: float, x_m: float, y_m: float) -> PoseEstimate:
    return PoseEstimate(t_s=t_s, pattern_in_stabilized=RelativePose(x_m, y_m, -3.0, 0.0),
                        uav_in_pattern=RelativePose(-x_m, -y_m, 3.0, 0.0), method="test",
                        marker_ids=(0,), marker_areas_px=(100.0,), reprojection_error_px=0.1)


def _alive(n: int) -> list[threading.Thread]:
    threads = []
    for _ in range(n):
        t = threading.Thread(target=time.sleep, args=(60,), daemon=True)
        t.start()
        threads.append(t)
    return threads


def test_supervisor_places_uavs_and_robots_on_the_plan_and_says_separation_and_link_loss(
) -> None:
    aps = [_Autopilot(0.0, 0.0, yaw_enu_rad=math.pi / 2), _Autopilot(1.0, 0.0)]
    gate = LandingGate(["uav-1", "uav-2"], 2.0)
    sessions = [_Session(), _Session()]
    vehicles = [FleetVehicle(f"uav-{k + 1}", f"robot-{k + 1}", _Loop(ap),
                             FleetController(_Controller(), gate, k),
                             origin_xy_m=(0.0, 0.0) if k == 0 else (5.0, 0.0),
                             session=sessions[k]) for k, ap in enumerate(aps)]
    # uav-1 heads north (yaw ENU pi/2) and sees its robot 1 m forward, 0.5 m left.
    vehicles[0].controller.newest = _estimate(9.8, 1.0, 0.5)
    said: list[str] = []
    flight = FleetFlight(vehicles, gate, separation_m=2.0, say=said.append)
    threads = _alive(2)
    snap = flight.supervise(threads)
    rows = {r["id"]: r for r in snap["vehicles"]}
    assert (rows["uav-2"]["x_m"], rows["uav-2"]["y_m"]) == (6.0, 0.0)  # origin + local
    assert snap["robots"] == [{"robot": "robot-1", "of": "uav-1",
                               "x_m": pytest.approx(-0.5), "y_m": pytest.approx(1.0)}]
    assert said == [] and snap["separation"]["closest_m"] == pytest.approx(6.0)
    aps[1].x_m = -4.2  # uav-2 now 0.8 m east of uav-1: too close
    flight.supervise(threads)
    assert said == ["fleet: separation: uav-1 and uav-2 are 0.80 m apart, under the 2 m "
                    "minimum"] * 2
    assert sessions[0].events == sessions[1].events == [f"fleet: {said[0][7:]}"]
    aps[1].x_m = 0.0
    flight.supervise(threads)
    assert said[-1] == "fleet: separation: uav-1 and uav-2 are apart again"
    aps[0].in_air = aps[1].in_air = False  # parked side by side: no conflict
    aps[1].x_m = -4.5
    n = len(said)
    flight.supervise(threads)
    assert len(said) == n
    aps[0].in_air = aps[1].in_air = True
    aps[1].x_m = 0.0
    aps[1].link_ok = False
    snap = flight.supervise(threads)
    assert said[-1].startswith("fleet: uav-2: link lost (no HEARTBEAT from its autopilot): "
                               "it is no longer commanded; the others fly on")
    assert vehicles[1].failed and not vehicles[0].failed
    assert gate.waiting_for(1) == ()  # the landing order: uav-2 is not in the air for it
    assert [r["failed"] for r in snap["vehicles"]] == [None, "its link was lost (no HEARTBEAT)"]
    n = len(said)
    flight.supervise(threads)
    assert len(said) == n  # said once


# --------------------------------------------------------------------------- a link drops


def _world(seed: int) -> World:
    cfg = MultirotorConfig.default()
    robot = Robot(RobotConfig(), cfg.dt_s)
    return World(cfg, robot, Wind(WindConfig(), cfg.dt_s, np.random.default_rng(seed)),
                 np.random.default_rng(seed + 1))


def test_a_uav_whose_link_drops_does_not_stop_the_other() -> None:
    camera = CameraModel.paper_default()
    patterns = [load_pattern(PATTERNS / f"fleet-{k}.yaml") for k in (1, 2)]
    worlds = [_world(k) for k in (1, 2)]
    eps = [MavlinkSimEndpoint(w, config=EndpointConfig(system_id=k + 1, heartbeat_rate_hz=5.0))
           for k, w in enumerate(worlds)]
    config = MavlinkConfig(connect_timeout_s=5.0, link_timeout_s=0.6)
    said: list[str] = []
    aps: list[MavlinkAutopilot] = []
    try:
        for ep in eps:
            ep.start(1.0)
        gate = LandingGate(["uav-1", "uav-2"], 2.0)
        vehicles = []
        for k, (ep, world) in enumerate(zip(eps, worlds, strict=True)):
            ap = MavlinkAutopilot(ep.connect_url, config)
            aps.append(ap)

            def pose_at(t_s: float, ep: MavlinkSimEndpoint = ep, world: World = world) -> Any:
                st = ep.state()
                return (T_w_b_from_attitude(st.yaw_rad, st.pitch_rad, st.roll_rad,
                                            st.position_w), world.robot.T_w_p())

            source = SimulatedSource(Renderer(camera, patterns[k]), pose_at, 10.0)
            controller = FleetController(HighLevelController(strict_transitions=False), gate, k)
            loop = OnboardLoop(source, ap, PoseEstimator(camera, patterns[k],
                                                         foreign=[patterns[1 - k]]),
                               controller,
                               OnboardConfig(control_dt_s=ControlConfig().dt_s,
                                             frames_on_autopilot_clock=False, max_time_s=20.0),
                               commands=[ScheduledCommand(0.1, TakeOff(1.0))],
                               say=lambda text: None)
            vehicles.append(FleetVehicle(f"uav-{k + 1}", f"robot-{k + 1}", loop, controller,
                                         origin_xy_m=(5.0 * k, 0.0)))
        flight = FleetFlight(vehicles, gate, say=said.append)
        stop = threading.Event()
        result: dict[str, str] = {}
        runner = threading.Thread(target=lambda: result.update(flight.run(stop)), daemon=True)
        runner.start()
        deadline = time.monotonic() + 15.0
        while not all(ep.armed for ep in eps):
            assert time.monotonic() < deadline and runner.is_alive()
            time.sleep(0.05)
        eps[1].close()  # uav-2's autopilot is gone: no HEARTBEAT any more
        while not any("uav-2: link lost" in s for s in said):
            assert time.monotonic() < deadline and runner.is_alive(), said
            time.sleep(0.05)
        steps, home_z = vehicles[0].loop.steps, worlds[0].vehicle.position_w[2]
        while eps[0].state().position_w[2] < home_z + 0.6:  # uav-1 climbs on
            assert time.monotonic() < deadline and runner.is_alive(), (
                said, eps[0].state().position_w[2] - home_z, vehicles[0].controller.state)
            time.sleep(0.05)
        assert vehicles[0].loop.steps > steps + 5  # and its loop steps on
        assert runner.is_alive()  # the fleet flies on
        stop.set()
        runner.join(20.0)
    finally:
        for ap in aps:
            ap.close()
        for ep in eps:
            ep.close()
    assert result["uav-1"] == "stopped"
    assert vehicles[1].failed == "its link was lost (no HEARTBEAT)" and not vehicles[0].failed
    assert sum("uav-2: link lost" in s for s in said) == 1
