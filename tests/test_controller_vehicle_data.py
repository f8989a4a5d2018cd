"""HighLevelController with vehicle data that goes missing (or stale: the MAVLink adapter
reports a field older than its limit as None): it holds, resumes when the data comes
back, and goes to the failsafe when it does not.

The scene is static and the controller's set-points are not flown: a UAV hovering
1.5 m over the pattern, seen at every step. Only the controller's decisions matter.
"""

from __future__ import annotations

from dataclasses import replace

from perch.messages import Attitude, PoseEstimate, RelativePose, VehicleStatus
from perch.mission import (
    Action,
    ControllerOutput,
    Failsafe,
    GoTo,
    HighLevelController,
    MissionConfig,
    Mode,
    SetMode,
    TakeOff,
)
from perch.mission.controller import VEHICLE_DATA_HOLD_S

DT = 0.05


def status(t_s: float, flying: bool = True) -> VehicleStatus:
    return VehicleStatus(t_s=t_s, armed=flying, in_air=flying, landed=not flying, guided=True,
                         velocity_s=(0.0, 0.0, 0.0), yaw_rate_rad_s=0.0,
                         altitude_m=1.5 if flying else 0.0, attitude=Attitude.level(t_s))


def seen(t_s: float) -> PoseEstimate:
    return PoseEstimate(t_s=t_s - 0.02, pattern_in_stabilized=RelativePose(0.1, 0.0, -1.5, 0.0),
                        uav_in_pattern=RelativePose(-0.1, 0.0, 1.5, 0.0), method="test",
                        marker_ids=(1,), marker_areas_px=(900.0,), reprojection_error_px=0.2)


class Flight:
    def __init__(self, config: MissionConfig | None = None) -> None:
        self.ctrl = HighLevelController(config)
        self.t_s = 0.0
        self.events: list[str] = []

    def step(self, vehicle: VehicleStatus | None = None) -> ControllerOutput:
        self.t_s += DT
        out = self.ctrl.step(self.t_s, seen(self.t_s),
                             vehicle if vehicle is not None else status(self.t_s))
        self.events.extend(out.events)
        return out

    def to_goto(self) -> None:
        self.ctrl.command(TakeOff(1.5), self.t_s)
        self.step(status(self.t_s + DT, flying=False))
        for _ in range(3):
            self.step()
        assert self.ctrl.state == "teleop"
        self.ctrl.command(SetMode(Mode.AUTONOMOUS), self.t_s)
        self.step()
        result = self.ctrl.command(GoTo(RelativePose(0.0, 0.0, 1.5, 0.0)), self.t_s)
        assert result.accepted, result.reason
        for _ in range(5):
            out = self.step()
        assert self.ctrl.state == "goto" and out.action is Action.SEND_VELOCITY


def missing(t_s: float, **fields: object) -> VehicleStatus:
    return replace(status(t_s), **fields)  # type: ignore[arg-type]


def test_missing_velocity_holds_then_resumes() -> None:
    f = Flight()
    f.to_goto()
    outs = [f.step(missing(f.t_s + DT, velocity_s=None)) for _ in range(20)]  # 1 s
    assert all(o.action is Action.HOLD for o in outs)
    assert any("vehicle data missing or stale (velocity_s): holding" in e for e in f.events)
    out = f.step()
    assert out.action is Action.SEND_VELOCITY and f.ctrl.state == "goto"
    assert any("vehicle data back: resuming" in e for e in f.events)


def test_missing_attitude_for_long_is_the_failsafe() -> None:
    f = Flight()
    f.to_goto()
    n = round(VEHICLE_DATA_HOLD_S / DT) + 3
    outs = [f.step(missing(f.t_s + DT, attitude=None)) for _ in range(n)]
    assert all(o.action is Action.HOLD for o in outs)
    assert f.ctrl.state == "failsafe"
    assert any("missing for" in e and "failsafe: hovering" in e for e in f.events)
    assert f.step().action is Action.HOLD  # the failsafe waits for a command


def test_failsafe_teleoperated_hands_back_to_the_operator() -> None:
    f = Flight(MissionConfig(failsafe=Failsafe.TELEOPERATED))
    f.to_goto()
    for _ in range(round(VEHICLE_DATA_HOLD_S / DT) + 3):
        out = f.step(missing(f.t_s + DT, velocity_s=None))
    assert f.ctrl.state == "teleop" and out.action is Action.SEND_VELOCITY
    assert out.setpoint is not None and out.setpoint.vx_m_s == 0.0


def test_a_vehicle_that_never_reports_velocity_flies_as_before() -> None:
    f = Flight()
    f.ctrl.command(TakeOff(1.5), f.t_s)
    f.step(missing(f.t_s + DT, velocity_s=None, landed=True, in_air=False, armed=False))
    for _ in range(3):
        f.step(missing(f.t_s + DT, velocity_s=None))
    f.ctrl.command(SetMode(Mode.AUTONOMOUS), f.t_s)
    f.step(missing(f.t_s + DT, velocity_s=None))
    assert f.ctrl.command(GoTo(RelativePose(0.0, 0.0, 1.5, 0.0)), f.t_s).accepted
    outs = [f.step(missing(f.t_s + DT, velocity_s=None)) for _ in range(60)]
    assert f.ctrl.state == "goto"
    assert outs[-1].action is Action.SEND_VELOCITY
    assert not any("vehicle data" in e for e in f.events)
