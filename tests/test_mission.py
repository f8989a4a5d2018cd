"""HighLevelController: every transition, command validation, landing, target loss.

The controller is driven in closed loop with a small kinematic plant (the test's
own, not a mock of perch): a level UAV that does what the output's action says
(TAKEOFF climbs, SEND_VELOCITY integrates the set-point in s, HOLD stops, LAND
descends), a pattern on a ground robot that may drive, and a detector that
sees the pattern while it is in the 69 x 42 deg view between 0.23 m and 4 m,
at 14 Hz with 80 ms latency. Control runs at 20 Hz.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from perch.geometry import (
    invert_transform,
    relative_pose_from_transform,
    transform_from_relative_pose,
    wrap_angle,
)
from perch.messages import Attitude, PoseEstimate, RelativePose, VehicleStatus
from perch.mission import (
    AbortLanding,
    Action,
    Command,
    ControllerOutput,
    Failsafe,
    GoTo,
    HighLevelController,
    Hold,
    Land,
    LandStrictness,
    MissionConfig,
    MissionConfigError,
    Mode,
    SetMode,
    TakeOff,
    Teleop,
    load_mission_config,
)

P_A = RelativePose(0.0, 0.0, 1.5, 0.0)
P_F = RelativePose(0.0, 0.5, 3.0, math.pi / 2)
DT = 0.05
HALF_FOV_X = math.radians(21.0)   # body forward: the image's 42 deg side
HALF_FOV_Y = math.radians(34.5)   # body left: the image's 69 deg side


@dataclass
class Plant:
    """A level UAV (x, y, z, yaw in the world w), a pattern on a robot, a detector."""

    uav_w: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 0.0]))
    pattern_w: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 0.0]))
    robot_v_p: np.ndarray = field(default_factory=lambda: np.zeros(3))  # vx, vy (p axes), wz
    t_s: float = 0.0
    ap_mode: str = "ground"          # ground | takeoff | guided | land
    takeoff_h: float = 0.0
    v_s: np.ndarray = field(default_factory=lambda: np.zeros(4))
    occluded: bool = False
    detect_touchdown: bool = True
    landed: bool = True
    detector_hz: float = 14.0
    latency_s: float = 0.08
    attitude_ok: bool = True
    drift_w: np.ndarray = field(default_factory=lambda: np.zeros(2))  # a gust's push, m/s
    yaw_stuck: bool = False          # the UAV cannot turn (yaw rate set-points ignored)
    _next_capture: float = 0.0
    _queue: list[PoseEstimate] = field(default_factory=list)

    def T_p_s(self) -> np.ndarray:
        T_w_s = transform_from_relative_pose(RelativePose(*self.uav_w))
        T_w_p = transform_from_relative_pose(RelativePose(*self.pattern_w))
        return invert_transform(T_w_p) @ T_w_s

    def uav_in_pattern(self) -> RelativePose:
        return relative_pose_from_transform(self.T_p_s())

    def visible(self) -> bool:
        if self.occluded:
            return False
        p = relative_pose_from_transform(invert_transform(self.T_p_s()))  # T_s_p
        h = -p.z_m
        return (0.23 <= h <= 4.0 and abs(p.x_m) <= h * math.tan(HALF_FOV_X)
                and abs(p.y_m) <= h * math.tan(HALF_FOV_Y))

    def status(self) -> VehicleStatus:
        c, s = math.cos(self.uav_w[3]), math.sin(self.uav_w[3])
        d = self.drift_w if not self.landed else np.zeros(2)
        v = self.v_s + np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], 0.0, 0.0])
        return VehicleStatus(
            t_s=self.t_s, armed=not self.landed, in_air=not self.landed, landed=self.landed,
            guided=self.ap_mode != "land",
            velocity_s=(float(v[0]), float(v[1]), float(v[2])), yaw_rate_rad_s=float(v[3]),
            altitude_m=float(self.uav_w[2]),
            attitude=Attitude.level(self.t_s) if self.attitude_ok else None)

    def apply(self, out: ControllerOutput) -> None:
        if out.action is Action.TAKEOFF:
            assert out.takeoff_height_m is not None
            self.ap_mode, self.takeoff_h, self.landed = "takeoff", out.takeoff_height_m, False
        elif out.action is Action.SEND_VELOCITY and self.ap_mode in ("guided", "takeoff"):
            assert out.setpoint is not None
            s = out.setpoint
            self.ap_mode = "guided"
            self.v_s = np.array([s.vx_m_s, s.vy_m_s, s.vz_m_s, s.wz_rad_s])
        elif out.action is Action.HOLD and self.ap_mode != "ground":
            self.ap_mode = "guided"
            self.v_s = np.zeros(4)
        elif out.action is Action.LAND:
            self.ap_mode = "land"

    def advance(self, dt: float) -> None:
        if self.ap_mode == "takeoff":
            self.v_s = np.array([0.0, 0.0, 1.0 if self.uav_w[2] < self.takeoff_h else 0.0, 0.0])
        elif self.ap_mode == "land":
            self.v_s = np.array([0.0, 0.0, -0.5, 0.0])
        elif self.ap_mode == "ground":
            self.v_s = np.zeros(4)
        n = 5
        h = dt / n
        for _ in range(n):
            c, s = math.cos(self.uav_w[3]), math.sin(self.uav_w[3])
            v = self.v_s * np.array([1.0, 1.0, 1.0, 0.0 if self.yaw_stuck else 1.0])
            d = self.drift_w if self.ap_mode != "ground" else np.zeros(2)
            self.uav_w += h * np.array([c * v[0] - s * v[1] + d[0], s * v[0] + c * v[1] + d[1],
                                        v[2], v[3]])
            c, s = math.cos(self.pattern_w[3]), math.sin(self.pattern_w[3])
            r = self.robot_v_p
            self.pattern_w += h * np.array([c * r[0] - s * r[1], s * r[0] + c * r[1], 0.0, r[2]])
        if self.uav_w[2] <= 0.0 and self.ap_mode != "ground" and self.v_s[2] <= 0.0:
            self.uav_w[2] = 0.0
            if self.detect_touchdown:
                self.landed, self.ap_mode, self.v_s = True, "ground", np.zeros(4)
        self.t_s += dt

    def estimate(self) -> PoseEstimate | None:
        """The newest estimate delivered by now (captured ``latency_s`` earlier)."""
        while self._next_capture <= self.t_s + 1e-9:
            if self.visible():
                T = self.T_p_s()
                self._queue.append(PoseEstimate(
                    t_s=self.t_s, uav_in_pattern=relative_pose_from_transform(T),
                    pattern_in_stabilized=relative_pose_from_transform(invert_transform(T)),
                    method="simulated", marker_ids=(1,), marker_areas_px=(900.0,),
                    reprojection_error_px=0.1))
            self._next_capture += 1.0 / self.detector_hz
        ready = [e for e in self._queue if e.t_s + self.latency_s <= self.t_s + 1e-9]
        self._queue = [e for e in self._queue if e.t_s + self.latency_s > self.t_s + 1e-9]
        return ready[-1] if ready else None


@dataclass
class Log:
    outputs: list[ControllerOutput] = field(default_factory=list)
    truth: list[RelativePose] = field(default_factory=list)

    @property
    def states(self) -> list[str]:
        return [o.state for o in self.outputs]

    @property
    def events(self) -> list[str]:
        return [e for o in self.outputs for e in o.events]

    def first(self, state: str) -> int:
        return self.states.index(state)


def fly(ctrl: HighLevelController, plant: Plant, duration_s: float,
        commands: dict[float, Command] | None = None, until: str | None = None,
        log: Log | None = None) -> Log:
    """Closed loop at 20 Hz for ``duration_s`` (or until ``state == until``)."""
    log = log if log is not None else Log()
    pending = sorted((commands or {}).items(), key=lambda kv: kv[0])
    t_end = plant.t_s + duration_s
    while plant.t_s < t_end - 1e-9:
        plant.advance(DT)
        while pending and pending[0][0] <= plant.t_s + 1e-9:
            _, cmd = pending.pop(0)
            result = ctrl.command(cmd, plant.t_s)
            assert result.accepted, f"{cmd} refused: {result.reason}"
        out = ctrl.step(plant.t_s, plant.estimate(), plant.status())
        plant.apply(out)
        log.outputs.append(out)
        log.truth.append(plant.uav_in_pattern())
        if until is not None and out.state == until:
            break
    return log


def airborne(config: MissionConfig | None = None, at: RelativePose = P_A,
             robot_v_p: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> tuple[
                 HighLevelController, Plant]:
    """A controller in autonomous mode holding ``at`` over a (possibly moving) robot."""
    ctrl = HighLevelController(config)
    plant = Plant()
    plant.uav_w = np.array([0.3, -0.2, 0.0, 0.0])
    fly(ctrl, plant, 6.0, {0.1: TakeOff(2.0)}, until="teleop")
    assert ctrl.state == "teleop"
    fly(ctrl, plant, 0.2, {0.0: SetMode(Mode.AUTONOMOUS)})
    assert ctrl.state == "hold"
    fly(ctrl, plant, 14.0, {0.0: GoTo(at)})
    truth = plant.uav_in_pattern()
    assert ctrl.state == "goto"
    assert math.hypot(truth.x_m - at.x_m, truth.y_m - at.y_m) < 0.03
    plant.robot_v_p = np.array(robot_v_p, dtype=float)
    return ctrl, plant


# -- config ------------------------------------------------------------------------------------

def test_default_config_is_valid_and_round_trips() -> None:
    cfg = MissionConfig()
    assert cfg.land_strictness is LandStrictness.RETRY and cfg.failsafe is Failsafe.HOVER
    assert MissionConfig.from_dict(cfg.to_dict()) == cfg
    assert math.isclose(cfg.land_yaw_error_rad, math.radians(5.0))


@pytest.mark.parametrize(("data", "field_name"), [
    ({"land_dwell_s": float("nan")}, "land_dwell_s"),
    ({"coast_s": -1.0}, "coast_s"),
    ({"land_retries": 1.5}, "land_retries"),
    ({"land_retries": -1}, "land_retries"),
    ({"estimate_max_age_s": True}, "estimate_max_age_s"),
    ({"land_strictness": "sometimes"}, "land_strictness"),
    ({"failsafe": "explode"}, "failsafe"),
    ({"search_height_m": 5.0}, "search_height_m"),
    ({"descent_xy_max_m": 0.05}, "descent_xy_max_m"),
    ({"land_x_m": 11.0}, "land_x_m"),
    ({"land_gain_schedule": "yes"}, "land_gain_schedule"),
    ({"land_kp_xy_per_s": 0.0}, "land_kp_xy_per_s"),
    ({"final_xy_max_m": float("inf")}, "final_xy_max_m"),
    ({"final_commit_height_m": 0.5}, "final_commit_height_m .0.5. must be <= marker_min"),
    ({"final_commit_height_m": 0.0}, "final_commit_height_m must be > 0"),
    ({"no_such_threshold": 1.0}, "no_such_threshold"),
])
def test_config_refuses_impossible_values_naming_the_field(data: dict[str, object],
                                                          field_name: str) -> None:
    with pytest.raises(MissionConfigError, match=field_name):
        MissionConfig.from_dict(data)


def test_config_files_yaml_toml_json(tmp_path) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "m.yaml").write_text("land_strictness: hover\nfailsafe: teleoperated\n")
    (tmp_path / "m.toml").write_text("land_dwell_s = 2.0\n")
    (tmp_path / "m.json").write_text(json.dumps({"land_retries": 4}))
    (tmp_path / "bad.yaml").write_text("coast_s: [1, 2]\n")
    (tmp_path / "m.ini").write_text("")
    y = load_mission_config(tmp_path / "m.yaml")
    assert y.land_strictness is LandStrictness.HOVER and y.failsafe is Failsafe.TELEOPERATED
    assert load_mission_config(tmp_path / "m.toml").land_dwell_s == 2.0
    assert load_mission_config(tmp_path / "m.json").land_retries == 4
    with pytest.raises(MissionConfigError, match=r"bad\.yaml: coast_s"):
        load_mission_config(tmp_path / "bad.yaml")
    with pytest.raises(MissionConfigError, match="unknown config format"):
        load_mission_config(tmp_path / "m.ini")


# -- start, take-off, teleoperation, modes -----------------------------------------------------

def test_starts_on_the_ground_teleoperated_and_takes_off_once() -> None:
    ctrl = HighLevelController()
    assert ctrl.state == "on_ground" and ctrl.mode is Mode.TELEOPERATED
    plant = Plant()
    log = fly(ctrl, plant, 0.5)
    assert {o.action for o in log.outputs} == {Action.NONE}
    log = fly(ctrl, plant, 5.0, {0.0: TakeOff(2.0)})
    takeoffs = [o for o in log.outputs if o.action is Action.TAKEOFF]
    assert len(takeoffs) == 1 and takeoffs[0].takeoff_height_m == 2.0
    assert "taking_off" in log.states and ctrl.state == "teleop"
    # entering teleoperation holds: zero speed until a Teleop set-point arrives
    last = log.outputs[-1]
    assert last.action is Action.SEND_VELOCITY and last.setpoint is not None
    assert (last.setpoint.vx_m_s, last.setpoint.vz_m_s) == (0.0, 0.0)
    assert abs(plant.uav_w[2] - 2.0) <= MissionConfig().takeoff_tolerance_m + 0.01


def test_takeoff_in_autonomous_mode_ends_in_hold() -> None:
    ctrl = HighLevelController()
    assert ctrl.command(SetMode(Mode.AUTONOMOUS), 0.0).accepted
    assert ctrl.state == "on_ground"
    plant = Plant()
    log = fly(ctrl, plant, 5.0, {0.0: TakeOff(1.5)})
    assert ctrl.state == "hold" and log.outputs[-1].action is Action.SEND_VELOCITY


def test_takeoff_times_out_on_the_ground() -> None:
    ctrl = HighLevelController(MissionConfig(takeoff_timeout_s=1.0))
    ctrl.command(TakeOff(2.0), 0.0)
    grounded = VehicleStatus(0.0, False, False, True, True, None, None, 0.0, Attitude.level())
    states = [ctrl.step(0.05 * k, None, grounded).state for k in range(1, 30)]
    assert states[0] == "taking_off" and states[-1] == "on_ground"


def test_vehicle_already_in_the_air_is_held() -> None:
    ctrl = HighLevelController()
    flying = VehicleStatus(0.0, True, True, False, True, (0.0, 0.0, 0.0), 0.0, 2.0,
                           Attitude.level())
    out = ctrl.step(0.05, None, flying)
    assert out.state == "teleop" and out.action is Action.SEND_VELOCITY


@pytest.mark.parametrize("cmd", [TakeOff(float("nan")), TakeOff(0.1), TakeOff(31.0)])
def test_takeoff_refused_with_reason(cmd: TakeOff) -> None:
    ctrl = HighLevelController()
    result = ctrl.command(cmd, 0.0)
    assert not result.accepted and "height_m" in result.reason
    assert ctrl.state == "on_ground"


def test_takeoff_refused_in_the_air() -> None:
    ctrl, plant = airborne()
    result = ctrl.command(TakeOff(2.0), plant.t_s)
    assert not result.accepted and "already flying" in result.reason


def test_teleop_passes_through_limited_and_dead_man_stops() -> None:
    ctrl = HighLevelController()
    plant = Plant()
    fly(ctrl, plant, 5.0, {0.0: TakeOff(2.0)}, until="teleop")
    ok = ctrl.command(Teleop(0.5, -0.2, 0.1, 0.3), plant.t_s)
    assert ok.accepted and ok.reason == ""
    out = fly(ctrl, plant, DT).outputs[-1]
    assert out.setpoint is not None
    assert (out.setpoint.vx_m_s, out.setpoint.vy_m_s, out.setpoint.vz_m_s,
            out.setpoint.wz_rad_s) == (0.5, -0.2, 0.1, 0.3)
    limited = ctrl.command(Teleop(3.0, 4.0, -5.0, 9.0), plant.t_s)
    assert limited.accepted and "limited" in limited.reason
    sp = fly(ctrl, plant, DT).outputs[-1].setpoint
    assert sp is not None
    assert math.isclose(math.hypot(sp.vx_m_s, sp.vy_m_s), 2.0)
    assert math.isclose(sp.vx_m_s / sp.vy_m_s, 0.75)
    assert (sp.vz_m_s, sp.wz_rad_s) == (-1.0, 1.0)
    bad = ctrl.command(Teleop(float("nan"), 0.0, 0.0, 0.0), plant.t_s)
    assert not bad.accepted and "vx_m_s" in bad.reason
    sp = fly(ctrl, plant, DT).outputs[-1].setpoint
    assert sp is not None and sp.vz_m_s == -1.0  # kept doing what it did
    log = fly(ctrl, plant, 1.0)
    speeds = [o.setpoint.vz_m_s for o in log.outputs if o.setpoint is not None]
    assert speeds[0] == -1.0 and speeds[-1] == 0.0
    assert any("dead-man" in e for e in log.events)


def test_teleop_refused_in_autonomous_mode_and_on_the_ground() -> None:
    ctrl = HighLevelController()
    assert "take off first" in ctrl.command(Teleop(0.1, 0.0, 0.0, 0.0), 0.0).reason
    ctrl, plant = airborne()
    result = ctrl.command(Teleop(0.1, 0.0, 0.0, 0.0), plant.t_s)
    assert not result.accepted and "teleoperated mode" in result.reason


def test_mode_switch_is_explicit_logged_and_holds() -> None:
    ctrl, plant = airborne(robot_v_p=(0.0, 0.0, 0.0))
    result = ctrl.command(SetMode(Mode.TELEOPERATED), plant.t_s)
    assert result.accepted and ctrl.state == "teleop"
    out = fly(ctrl, plant, DT).outputs[-1]
    assert any("mode autonomous -> teleoperated" in e for e in out.events)
    assert out.setpoint is not None and out.setpoint.vx_m_s == 0.0
    assert ctrl.command(SetMode(Mode.TELEOPERATED), plant.t_s).reason.startswith("already")
    ctrl.command(SetMode(Mode.AUTONOMOUS), plant.t_s)
    log = fly(ctrl, plant, 2.0)
    assert log.states[0] == "hold"
    assert any("mode teleoperated -> autonomous" in e for e in log.events)
    # holding relative to the pattern where it was: the UAV stays put
    start, end = log.truth[0], log.truth[-1]
    assert math.hypot(end.x_m - start.x_m, end.y_m - start.y_m) < 0.05


# -- GoTo and following ------------------------------------------------------------------------

def test_goto_paper_setpoints_and_follow_a_moving_robot() -> None:
    ctrl, plant = airborne(at=P_A)
    fly(ctrl, plant, 20.0, {0.0: GoTo(P_F)})
    t = plant.uav_in_pattern()
    assert abs(t.x_m - P_F.x_m) < 0.05 and abs(t.y_m - P_F.y_m) < 0.05
    assert abs(t.z_m - P_F.z_m) < 0.05 and abs(wrap_angle(t.yaw_rad - P_F.yaw_rad)) < 0.03
    plant.robot_v_p = np.array([0.0, 0.4, 0.05])  # forward along pattern +y, turning gently
    log = fly(ctrl, plant, 30.0)
    assert set(log.states) == {"goto"}
    err = [math.hypot(p.x_m - P_F.x_m, p.y_m - P_F.y_m) for p in log.truth[-200:]]
    assert max(err) < 0.15


@pytest.mark.parametrize(("setpoint", "word"), [
    (RelativePose(11.0, 0.0, 1.5, 0.0), "x_m"),
    (RelativePose(0.0, -10.5, 1.5, 0.0), "y_m"),
    (RelativePose(0.0, 0.0, 0.1, 0.0), "z_m"),
    (RelativePose(0.0, 0.0, 6.0, 0.0), "z_m"),
])
def test_goto_out_of_limits_refused_and_uav_keeps_going(setpoint: RelativePose,
                                                        word: str) -> None:
    ctrl, plant = airborne(at=P_A)
    result = ctrl.command(GoTo(setpoint), plant.t_s)
    assert not result.accepted and word in result.reason
    fly(ctrl, plant, 3.0)
    t = plant.uav_in_pattern()
    assert ctrl.state == "goto" and abs(t.z_m - 1.5) < 0.05


def test_goto_nan_refused() -> None:
    ctrl, plant = airborne(at=P_A)
    forged = RelativePose(0.0, 0.0, 1.5, 0.0)
    object.__setattr__(forged, "z_m", float("nan"))  # bypasses RelativePose's own check
    result = ctrl.command(GoTo(forged), plant.t_s)
    assert not result.accepted and "z_m" in result.reason and "finite" in result.reason
    assert not ctrl.command(GoTo("up"), plant.t_s).accepted  # type: ignore[arg-type]


def test_autonomous_commands_refused_in_teleop_and_unknown_commands() -> None:
    ctrl = HighLevelController()
    plant = Plant()
    fly(ctrl, plant, 5.0, {0.0: TakeOff(2.0)}, until="teleop")
    for cmd in (GoTo(P_A), Land(), Hold(), AbortLanding()):
        result = ctrl.command(cmd, plant.t_s)
        assert not result.accepted and "autonomous mode" in result.reason
    assert not ctrl.command("land", plant.t_s).accepted  # type: ignore[arg-type]
    assert not ctrl.command(Hold(), float("nan")).accepted
    assert ctrl.state == "teleop"


def test_goto_refused_when_pattern_not_in_view() -> None:
    ctrl, plant = airborne(at=P_A)
    plant.occluded = True
    fly(ctrl, plant, 0.7)
    result = ctrl.command(GoTo(P_F), plant.t_s)
    assert not result.accepted and "not in view" in result.reason


def test_step_times_must_increase() -> None:
    ctrl = HighLevelController()
    status = Plant().status()
    ctrl.step(1.0, None, status)
    with pytest.raises(ValueError, match="increase"):
        ctrl.step(1.0, None, status)
    with pytest.raises(ValueError, match="finite"):
        ctrl.step(float("inf"), None, status)


# -- estimates ---------------------------------------------------------------------------------

def test_stale_estimates_never_drive_the_vehicle() -> None:
    ctrl, plant = airborne(at=P_A)
    plant.latency_s = 0.7  # every estimate arrives older than estimate_max_age_s
    log = fly(ctrl, plant, 1.5)
    assert any("estimate ignored" in e and "old" in e for e in log.events)
    assert "lost_coast" in log.states
    # the set-points sent after loss are the coast (height held), not the generator's
    lost = log.first("lost_coast")
    assert all(o.setpoint is not None and o.setpoint.vz_m_s == 0.0
               for o in log.outputs[lost:] if o.state == "lost_coast")


def test_estimates_without_attitude_or_from_the_future_ignored() -> None:
    ctrl, plant = airborne(at=P_A)
    plant.attitude_ok = False
    log = fly(ctrl, plant, 1.5)
    assert any("no attitude" in e for e in log.events) and "lost_coast" in log.states
    ctrl2, plant2 = airborne(at=P_A)
    future = plant2.estimate() or PoseEstimate(
        plant2.t_s, RelativePose(0, 0, -1.5, 0), RelativePose(0, 0, 1.5, 0), "x", (), (), 0.0)
    future = PoseEstimate(plant2.t_s + 1.0, future.pattern_in_stabilized,
                          future.uav_in_pattern, "x", (), (), 0.0)
    out = ctrl2.step(plant2.t_s + DT, future, plant2.status())
    assert any("clocks disagree" in e for e in out.events)


# -- landing -----------------------------------------------------------------------------------

def _land(ctrl: HighLevelController, plant: Plant, duration_s: float = 25.0) -> Log:
    return fly(ctrl, plant, duration_s, {0.0: Land()}, until="landed")


def test_land_aligns_with_dwell_descends_and_touches_down_centred() -> None:
    ctrl, plant = airborne(at=RelativePose(0.3, -0.2, 1.5, 0.3))  # off-centre, turned
    log = _land(ctrl, plant)
    assert ctrl.state == "landed" and plant.landed
    order = ["land_align", "land_descend", "land_final", "landed"]
    assert [s for i, s in enumerate(log.states) if i == 0 or log.states[i - 1] != s] == order
    # the descent began only after the dwell: the horizontal error's RMS under
    # land_xy_error_m, none past descent_xy_max_m, the last under land_xy_error_m
    cfg = MissionConfig()
    k = log.first("land_descend")
    n_dwell = round(cfg.land_dwell_s / DT)
    window = [math.hypot(p.x_m, p.y_m) for p in log.truth[k - n_dwell:k]]
    assert math.sqrt(sum(e * e for e in window) / len(window)) < cfg.land_xy_error_m + 0.02
    assert max(window) < cfg.descent_xy_max_m + 0.02 and window[-1] < cfg.land_xy_error_m
    assert all(abs(wrap_angle(p.yaw_rad - 0.3)) < cfg.land_yaw_error_rad + 0.01
               for p in log.truth[k - n_dwell:k])
    assert any("landing accepted" in e for e in log.events)
    # the final phase is blind at the configured speed; touchdown on the pattern's centre
    final = [o for o in log.outputs if o.state == "land_final"]
    assert final and all(o.setpoint is not None
                         and o.setpoint.vz_m_s == -cfg.final_descent_speed_m_s for o in final)
    touch = log.truth[-1]
    assert math.hypot(touch.x_m, touch.y_m) < 0.08
    assert ctrl.command(TakeOff(1.5), plant.t_s).accepted  # and it can fly again


def test_alignment_takes_the_error_rms_over_the_dwell_not_each_sample() -> None:
    # Turbulence: the error swings 1-13 cm (RMS ~8 cm). Each sample under 8 cm for 1.5 s
    # never happens; the RMS over the dwell under land_xy_error_m (and the newest sample)
    # starts the descent. A swing past descent_xy_max_m starts the dwell again; a steady
    # 9 cm never aligns.
    from types import SimpleNamespace

    from perch.mission.landing import LandingInput, LandingSequence
    from perch.mission.states import State

    cfg = MissionConfig()
    seq = LandingSequence(cfg)

    def step(t: float, x: float) -> bool:
        g = SimpleNamespace(estimated=RelativePose(x, 0.0, 1.5, 0.0))
        inp = LandingInput(t, g, True, np.zeros(3), 0.0, np.zeros(2), 1.0)  # type: ignore[arg-type]
        return seq.step_align(inp).enter is State.LAND_DESCEND

    seq.begin(RelativePose(0.0, 0.0, 1.5, 0.0), "test", True)
    swing = [0.065 + 0.06 * math.sin(2 * math.pi * 1.3 * k * 0.02) for k in range(300)]
    entered = next((k for k, x in enumerate(swing) if step(k * 0.02, x)), None)
    assert entered is not None and entered * 0.02 >= cfg.land_dwell_s
    assert max(swing[entered - 75:entered]) > cfg.land_xy_error_m  # the old rule waits

    seq.begin(RelativePose(0.0, 0.0, 1.5, 0.0), "test", True)
    assert not any(step(10 + k * 0.02, 0.09) for k in range(200))
    seq.begin(RelativePose(0.0, 0.0, 1.5, 0.0), "test", True)
    pushes = [0.16 if k % 60 == 59 else 0.02 for k in range(200)]  # past 0.15 every 1.2 s
    assert not any(step(20 + k * 0.02, x) for k, x in enumerate(pushes))


def test_land_on_a_moving_robot() -> None:
    ctrl, plant = airborne(at=P_A, robot_v_p=(0.0, 0.3, 0.0))
    fly(ctrl, plant, 10.0)  # the integrators learn the robot's speed
    log = _land(ctrl, plant, 40.0)
    assert ctrl.state == "landed"
    touch = log.truth[-1]
    assert math.hypot(touch.x_m, touch.y_m) < 0.15  # on a 0.5 x 0.56 m platform


def test_land_refused_when_pattern_not_in_view_or_already_landing() -> None:
    ctrl, plant = airborne(at=P_A)
    plant.occluded = True
    fly(ctrl, plant, 0.7)
    result = ctrl.command(Land(), plant.t_s)
    assert not result.accepted and "not in view" in result.reason
    plant.occluded = False
    fly(ctrl, plant, 1.0)
    assert ctrl.command(Land(), plant.t_s).accepted
    again = ctrl.command(Land(), plant.t_s)
    assert not again.accepted and "already landing" in again.reason


def test_dwell_restarts_when_the_error_grows() -> None:
    ctrl, plant = airborne(at=P_A)
    log = fly(ctrl, plant, 1.0, {0.0: Land()})
    assert ctrl.state == "land_align"
    plant.uav_w[0] += 0.2  # a gust pushes the UAV 0.2 m off: the dwell restarts
    t_push = plant.t_s
    log = fly(ctrl, plant, 15.0, until="land_descend", log=log)
    t_descend = log.outputs[-1].t_s
    assert ctrl.state == "land_descend"
    assert t_descend - t_push > MissionConfig().land_dwell_s + 0.5


def test_descent_waits_for_the_yaw_gate_even_with_x_and_y_aligned() -> None:
    cfg = MissionConfig()
    ctrl, plant = airborne(at=P_A)
    plant.uav_w[3] += cfg.land_yaw_error_rad * 2.0  # turned 10 deg off the landing yaw...
    plant.yaw_stuck = True                          # ...and it stays so; x, y are centred
    log = fly(ctrl, plant, 3 * cfg.land_dwell_s, {0.0: Land()})
    assert set(log.states) == {"land_align"}
    assert all(math.hypot(p.x_m, p.y_m) < cfg.land_xy_error_m / 2 for p in log.truth)
    assert all(o.setpoint is None or o.setpoint.vz_m_s > -0.05 for o in log.outputs)
    plant.yaw_stuck = False  # it can turn again: aligned in yaw, the dwell runs, it descends
    log = fly(ctrl, plant, 10.0, until="land_descend")
    assert ctrl.state == "land_descend"
    k = log.first("land_descend")
    window = log.truth[k - round(cfg.land_dwell_s / DT):k]
    assert all(abs(wrap_angle(p.yaw_rad)) < cfg.land_yaw_error_rad + 0.01 for p in window)


def _descending(config: MissionConfig | None = None) -> tuple[HighLevelController, Plant, Log]:
    ctrl, plant = airborne(config, at=P_A)
    log = fly(ctrl, plant, 15.0, {0.0: Land()}, until="land_descend")
    assert ctrl.state == "land_descend"
    log = fly(ctrl, plant, 1.5, log=log)  # part of the way down
    assert ctrl.state == "land_descend" and plant.uav_in_pattern().z_m < 1.4
    return ctrl, plant, log


def test_descent_pauses_while_off_centre_and_resumes() -> None:
    ctrl, plant, _ = _descending()
    plant.uav_w[1] += 0.25  # pushed off: 0.15 m < error < 0.4 m
    log = fly(ctrl, plant, 1.0)
    assert any("descent paused" in e for e in log.events)
    z_paused = log.truth[-1].z_m
    assert ctrl.state == "land_descend"
    log = fly(ctrl, plant, 25.0, until="landed", log=log)
    assert any("descent resumed" in e for e in log.events)
    i = next(i for i, e in enumerate(o.events for o in log.outputs)
             if any("descent resumed" in m for m in e))
    assert abs(log.truth[i].z_m - z_paused) < 0.1  # height was held while paused
    assert ctrl.state == "landed" and math.hypot(log.truth[-1].x_m, log.truth[-1].y_m) < 0.08


def test_final_phase_is_not_entered_off_centre() -> None:
    # A push just above the final height: the descent pauses there and re-centres in
    # view; the final phase starts only once centred (it used to start at once, 25 cm
    # off, where the pattern soon leaves the view).
    ctrl, plant, log = _descending()
    while plant.uav_in_pattern().z_m > MissionConfig().final_gate_height_m + 0.1:
        log = fly(ctrl, plant, DT, log=log)
        assert ctrl.state == "land_descend"
    plant.uav_w[1] += 0.25  # 0.15 m < error < 0.4 m
    log = fly(ctrl, plant, 25.0, until="landed")
    assert any("descent paused" in e for e in log.events)
    k = log.first("land_final")
    assert math.hypot(log.truth[k].x_m, log.truth[k].y_m) < MissionConfig().land_xy_error_m
    assert ctrl.state == "landed" and math.hypot(log.truth[-1].x_m, log.truth[-1].y_m) < 0.05

def test_error_past_limit_aborts_climbs_and_retries() -> None:
    ctrl, plant, _ = _descending()
    plant.uav_w[1] += 0.6  # error past abort_xy_error_m
    log = fly(ctrl, plant, 15.0, until="land_align")
    assert any("attempt 1 failed" in e and "abort_xy_error_m" in e for e in log.events)
    assert "land_abort" in log.states and ctrl.landing_attempt == 1
    assert abs(plant.uav_in_pattern().z_m - MissionConfig().abort_height_m) < 0.15
    log = fly(ctrl, plant, 25.0, until="landed")
    assert ctrl.state == "landed"


def test_retries_exhausted_holds_above_the_robot() -> None:
    ctrl, plant, _ = _descending(MissionConfig(land_retries=0))
    plant.uav_w[1] += 0.6
    log = fly(ctrl, plant, 15.0, until="goto")
    assert ctrl.state == "goto" and any("no retries left" in e for e in log.events)
    fly(ctrl, plant, 3.0)
    t = plant.uav_in_pattern()
    assert abs(t.z_m - 1.5) < 0.1 and math.hypot(t.x_m, t.y_m) < 0.1
    assert ctrl.state == "goto"


def test_alignment_resumes_where_the_pattern_was_regained() -> None:
    # Lost while aligning (a gust pushed the pattern out of the view): the search climbs
    # as the view needs; once regained, the alignment stays at that height instead of
    # going back down to where the pattern was lost (real-land trial 46 lost it again
    # and again at 0.5 m in a 4.6 m/s wind), and the landing goes on from there.
    ctrl, plant = airborne(at=P_A)
    log = fly(ctrl, plant, 0.5, {0.0: Land()})
    assert ctrl.state == "land_align"
    plant.occluded = True
    log = fly(ctrl, plant, 4.0, log=log)
    assert ctrl.state == "lost_search"
    h_regained = plant.uav_in_pattern().z_m
    assert h_regained > P_A.z_m + 0.1  # the search climbed
    plant.occluded = False
    log = fly(ctrl, plant, 0.2, log=log)
    assert ctrl.state == "land_align"
    assert any(e.startswith("realigning at") and "(was 1.50 m)" in e for e in log.events)
    assert ctrl._target is not None and ctrl._target.z_m > P_A.z_m + 0.1
    log = fly(ctrl, plant, 1.0, log=log)
    assert plant.uav_in_pattern().z_m > P_A.z_m + 0.08  # not back down to 1.5 m
    log = fly(ctrl, plant, 30.0, until="landed", log=log)
    assert ctrl.state == "landed"


def test_pattern_lost_during_descent_fails_the_attempt() -> None:
    ctrl, plant, _ = _descending()
    plant.occluded = True
    log = fly(ctrl, plant, 1.5)
    assert any("pattern lost for more than" in e for e in log.events)
    assert "land_abort" in log.states and ctrl.state == "lost_coast"
    plant.occluded = False
    log = fly(ctrl, plant, 20.0, until="land_align")
    assert "land_abort" in log.states and ctrl.state == "land_align"


def test_short_occlusion_during_descent_coasts_height_held() -> None:
    ctrl, plant, _ = _descending()
    plant.occluded = True
    log = fly(ctrl, plant, 0.8)  # stale after 0.5 s, then < descent_lost_s
    assert set(log.states) == {"land_descend"}
    assert log.outputs[-1].setpoint is not None and log.outputs[-1].setpoint.vz_m_s == 0.0
    plant.occluded = False
    log = fly(ctrl, plant, 20.0, until="landed")
    assert ctrl.state == "landed"


def test_final_phase_timeout_without_touchdown_fails_the_attempt() -> None:
    ctrl, plant, _ = _descending(MissionConfig(land_retries=0))
    plant.detect_touchdown = False  # the vehicle never reports landed
    log = fly(ctrl, plant, 20.0, until="land_abort")
    assert "land_final" in log.states
    assert any("final_timeout_s" in e for e in log.events)
    k = log.first("land_final")
    assert log.outputs[-1].t_s - log.outputs[k].t_s > MissionConfig().final_timeout_s


def _final(config: MissionConfig | None = None) -> tuple[HighLevelController, Plant, Log]:
    ctrl, plant, log = _descending(config)
    log = fly(ctrl, plant, 15.0, until="land_final", log=log)
    assert ctrl.state == "land_final"
    return ctrl, plant, log


def test_landing_flies_stiffer_horizontal_gains_and_goto_flies_table_2() -> None:
    table2 = HighLevelController().gains
    ctrl, plant = airborne(at=P_A)
    assert ctrl.gains == table2  # goto: the generator's defaults (Table 2)
    assert math.isclose(table2[0][0], 0.4) and math.isclose(table2[1][0], 0.14)
    fly(ctrl, plant, 0.2, {0.0: Land()})
    cfg = MissionConfig()
    kp, ki = ctrl.gains
    assert kp[:2] == (cfg.land_kp_xy_per_s,) * 2 and ki[:2] == (cfg.land_ki_xy_per_s2,) * 2
    assert kp[2:] == table2[0][2:] and ki[2:] == table2[1][2:]  # z and yaw untouched
    assert ctrl.damping == (cfg.land_kd_xy, cfg.land_kd_xy, 0.0, 0.0) and cfg.land_kd_xy > 0
    fly(ctrl, plant, 0.2, {0.0: GoTo(P_A)})  # landing cancelled: back to Table 2
    assert ctrl.state == "goto" and ctrl.gains == table2
    assert ctrl.damping == (0.0,) * 4
    off, off_plant = airborne(MissionConfig(land_gain_schedule=False), at=P_A)
    fly(off, off_plant, 0.2, {0.0: Land()})
    assert off.gains == table2


def _gust(ctrl: HighLevelController, plant: Plant, drift_w: tuple[float, float],
          duration_s: float, log: Log | None = None) -> Log:
    """Push the UAV over ground (the autopilot measures it) for ``duration_s``."""
    plant.drift_w = np.array(drift_w, dtype=float)
    log = fly(ctrl, plant, duration_s, until="landed", log=log)
    plant.drift_w = np.zeros(2)
    return log


def test_final_phase_keeps_centring_on_the_estimates() -> None:
    ctrl, plant, log = _final()
    log = _gust(ctrl, plant, (0.0, 0.15), 0.2)  # 3 cm off, seen by the estimates
    log = fly(ctrl, plant, 10.0, until="landed", log=log)
    assert ctrl.state == "landed"
    final = [o.setpoint for o in log.outputs if o.state == "land_final"]
    assert any(sp is not None and sp.vy_m_s < -0.01 for sp in final)  # steering back
    assert math.hypot(log.truth[-1].x_m, log.truth[-1].y_m) < 0.02


def test_final_phase_backs_up_to_the_gate_while_off_centre_then_lands_centred() -> None:
    # A late gust (12 cm off): the final descent climbs back to final_gate_height_m and
    # re-centres there in view (the pattern would leave the view lower down), then
    # starts again centred and lands centred.
    ctrl, plant, log = _final()
    cfg = MissionConfig()
    log = fly(ctrl, plant, 0.3, log=log)  # the final descent under way, below the gate
    log = _gust(ctrl, plant, (0.8, 0.0), 0.15, log=log)
    assert any("final descent backed up (1 of 3)" in e for e in log.events), log.events
    k = log.first("land_descend")
    log = fly(ctrl, plant, 10.0, until="land_final", log=log)
    assert max(p.z_m for p in log.truth[k:]) > cfg.final_gate_height_m - 0.05  # climbed
    centred = log.truth[-1]  # swinging back (the estimates' latency): near, not yet at 0
    assert math.hypot(centred.x_m, centred.y_m) < cfg.final_xy_max_m + 0.01
    log = fly(ctrl, plant, 10.0, until="landed", log=log)
    assert ctrl.state == "landed"
    touch = log.truth[-1]
    assert math.hypot(touch.x_m, touch.y_m) < cfg.final_xy_max_m / 2 + 0.01


def test_back_up_climbs_to_the_gate_briskly_even_when_pushed_off_centre_again() -> None:
    # Backed up below the gate, the UAV climbs to the gate at up to final_descent_speed_m_s
    # (the generator's height loop is slow, and the pattern leaves the view low down),
    # and a second push past descent_xy_max_m on the way does not hold it low.
    ctrl, plant, log = _final()
    cfg = MissionConfig()
    log = fly(ctrl, plant, 0.3, log=log)  # the final descent under way
    log = _gust(ctrl, plant, (0.8, 0.0), 0.15, log=log)
    assert ctrl.state == "land_descend", log.events
    k = len(log.outputs)
    low = log.truth[-1].z_m
    assert low < cfg.final_gate_height_m - 0.1
    log = _gust(ctrl, plant, (0.0, 0.8), 0.3, log=log)  # pushed ~0.2 m sideways
    log = fly(ctrl, plant, 1.5, until="land_final", log=log)
    climb = [o.setpoint.vz_m_s for o in log.outputs[k:k + 5] if o.setpoint is not None]
    # brisk from the start: 2 1/s x the height below the gate (the generator's height
    # loop gave 0.5 1/s, ~0.06 m/s here)
    assert climb and climb[0] > 0.15, climb
    assert not any(o.setpoint is not None and o.setpoint.vz_m_s <= 0.0
                   for o, p in zip(log.outputs[k:], log.truth[k:], strict=True)
                   if p.z_m < cfg.final_gate_height_m - 0.1)
    assert max(p.z_m for p in log.truth[k:]) > cfg.final_gate_height_m - 0.06


def test_back_up_enters_the_final_phase_again_only_from_the_gate() -> None:
    # A short push backs the final descent up at 0.37 m; the UAV is centred again long
    # before it is back at the gate. It climbs on to the gate and starts the final phase
    # from there, with the pattern in view (before: from 0.35 m, where land-moving-gusty
    # trial 105 re-entered at 0.24 m with no back-up left and landed 11 cm off).
    ctrl, plant, log = _final()
    cfg = MissionConfig()
    log = fly(ctrl, plant, 0.3, log=log)
    log = _gust(ctrl, plant, (0.4, 0.0), 0.1, log=log)
    assert ctrl.state == "land_descend", log.events
    k = len(log.outputs)
    log = fly(ctrl, plant, 3.0, until="land_final", log=log)
    assert ctrl.state == "land_final", log.events
    assert log.truth[-1].z_m >= cfg.final_gate_height_m - 0.05 - 0.005
    assert min(p.z_m for p in log.truth[k:]) < cfg.final_gate_height_m - 0.1  # it was low


def test_final_phase_without_back_ups_holds_height_while_off_centre() -> None:
    # final_backups_max 0: the behaviour before the back-up: the height is held in the
    # final phase while off-centre, then it lands centred.
    cfg = MissionConfig(final_backups_max=0, final_gate_height_m=0.35)
    ctrl, plant, _ = _final(cfg)
    log = _gust(ctrl, plant, (0.4, 0.0), 0.3)  # a late gust: 12 cm off
    assert ctrl.state == "land_final"
    assert any(o.setpoint is not None and o.setpoint.vz_m_s == 0.0 for o in log.outputs)
    log = fly(ctrl, plant, 10.0, until="landed", log=log)
    assert ctrl.state == "landed"  # full speed again once under half of final_xy_max_m
    assert "land_descend" not in log.states
    touch = log.truth[-1]
    assert math.hypot(touch.x_m, touch.y_m) < cfg.final_xy_max_m / 2 + 0.01


def test_final_phase_holds_once_its_back_ups_are_used_and_still_lands() -> None:
    # final_backups_max back-ups an attempt; the next push holds the height while
    # off-centre (as with final_backups_max 0), said once, and the landing goes on.
    ctrl, plant, log = _final(MissionConfig(final_backups_max=1))
    log = fly(ctrl, plant, 0.3, log=log)
    log = _gust(ctrl, plant, (0.8, 0.0), 0.15, log=log)
    assert any("final descent backed up (1 of 1)" in e for e in log.events)
    log = fly(ctrl, plant, 10.0, until="land_final", log=log)
    log = fly(ctrl, plant, 0.3, log=log)
    k = len(log.outputs)
    log = _gust(ctrl, plant, (0.8, 0.0), 0.15, log=log)
    assert sum("back-ups used; holding while off-centre" in e for e in log.events) == 1
    assert "land_descend" not in log.states[k:]  # no second back-up
    assert any(o.setpoint is not None and o.setpoint.vz_m_s > -0.5 * MissionConfig()
               .final_descent_speed_m_s for o in log.outputs[k:])  # held or slowed
    log = fly(ctrl, plant, 10.0, until="landed", log=log)
    assert ctrl.state == "landed"
    assert not any("attempt 1 failed" in e for e in log.events)


def test_final_phase_at_the_gate_holds_instead_of_backing_up() -> None:
    # Pushed off-centre while still at the gate: the hold keeps the pattern in view
    # there, so no back-up is spent.
    ctrl, plant, _ = _final()
    log = _gust(ctrl, plant, (0.4, 0.0), 0.3)
    assert not any("backed up" in e for e in log.events), log.events
    log = fly(ctrl, plant, 10.0, until="landed", log=log)
    assert ctrl.state == "landed"


def test_blind_final_phase_steers_to_the_predicted_landing_point() -> None:
    ctrl, plant, _ = _final(MissionConfig(final_backups_max=0))
    plant.occluded = True  # nothing seen from here on
    log = _gust(ctrl, plant, (0.0, 0.3), 0.2)  # 6 cm off, measured by the autopilot only
    log = fly(ctrl, plant, 10.0, until="landed", log=log)
    assert ctrl.state == "landed"
    blind = [o.setpoint for o in log.outputs if o.state == "land_final"]
    assert any(sp is not None and sp.vy_m_s < -0.03 and sp.wz_rad_s == 0.0 for sp in blind)
    assert math.hypot(log.truth[-1].x_m, log.truth[-1].y_m) < 0.03  # from 6 cm


def _fly_blind_down_to(ctrl: HighLevelController, plant: Plant, height_m: float) -> Log:
    """From the final phase, the pattern unseen, descend centred to ``height_m``."""
    plant.occluded = True
    log = Log()
    while plant.uav_in_pattern().z_m > height_m:
        log = fly(ctrl, plant, DT, log=log)
        assert ctrl.state == "land_final"
    return log


def test_blind_final_phase_commits_below_final_commit_height() -> None:
    # Below final_commit_height_m, unseen, a steady push the blind steering cannot take
    # back (0.3 m/s: 30 cm of predicted offset at kp 1 /s) no longer holds the UAV a few
    # centimetres above the platform until final_timeout_s: it touches down.
    ctrl, plant, _ = _final()
    cfg = MissionConfig()
    log = _fly_blind_down_to(ctrl, plant, cfg.final_commit_height_m - 0.02)
    log = _gust(ctrl, plant, (0.3, 0.0), cfg.final_timeout_s + 1.0, log=log)
    assert ctrl.state == "landed", log.events
    assert not any("final_timeout_s" in e for e in log.events)


def test_final_timeout_starts_again_below_the_commit_height() -> None:
    """A final phase that held off-centre for most of final_timeout_s and then goes
    below final_commit_height_m is not aborted 0.2 m above the platform (a climb
    there, with the legs about to touch, is the worst moment for it): the timeout
    counts again from the commit, and it lands (without back-ups, which climb instead of
    holding)."""
    # the push below holds the UAV ~9 cm off with these gains (the stiffer, damped
    # defaults hold it closer, under the final phase's limit)
    cfg = MissionConfig(final_backups_max=0, land_kp_xy_per_s=1.0, land_ki_xy_per_s2=0.5,
                        land_kd_xy=0.0)
    ctrl, plant, log = _final(cfg)
    t_final = plant.t_s
    # a sustained push holds the descent, seen, above the commit height...
    while plant.t_s < t_final + cfg.final_timeout_s - 0.6:
        log = _gust(ctrl, plant, (0.15, 0.0), DT, log=log)  # ~9 cm off: held
        assert ctrl.state == "land_final", log.events
    assert plant.uav_in_pattern().z_m > cfg.final_commit_height_m
    # ...then it ends: centred again, the UAV descends through the commit height as the
    # old timeout (from the final phase's start) runs out
    log = fly(ctrl, plant, 10.0, until="landed", log=log)
    assert ctrl.state == "landed", log.events
    assert not any("final_timeout_s" in e for e in log.events)
    assert plant.t_s > t_final + cfg.final_timeout_s  # it needed the time after the commit


def test_blind_final_phase_above_the_commit_height_climbs_back_to_the_view() -> None:
    # Above final_commit_height_m, unseen and pushed off: the final descent backs up and
    # climbs blind towards final_gate_height_m (where the pattern is in view again),
    # steering to the predicted landing point; it does not hold where it cannot see.
    ctrl, plant, _ = _final()
    cfg = MissionConfig()
    _fly_blind_down_to(ctrl, plant, cfg.final_commit_height_m + 0.06)
    log = _gust(ctrl, plant, (0.3, 0.0), 0.2)
    assert ctrl.state == "land_descend" and any("backed up" in e for e in log.events)
    sp = log.outputs[-1].setpoint
    assert sp is not None and sp.vz_m_s == cfg.final_descent_speed_m_s and sp.vx_m_s < -0.03
    plant.occluded = False  # seen again higher up: re-centres, descends, lands centred
    log = fly(ctrl, plant, 20.0, until="landed", log=log)
    assert ctrl.state == "landed", log.events
    assert math.hypot(log.truth[-1].x_m, log.truth[-1].y_m) < cfg.final_xy_max_m / 2


def test_blind_final_phase_without_back_ups_holds_off_centre() -> None:
    # final_backups_max 0: above final_commit_height_m the gate holds the height.
    cfg = MissionConfig(final_backups_max=0)
    ctrl, plant, _ = _final(cfg)
    _fly_blind_down_to(ctrl, plant, cfg.final_commit_height_m + 0.06)
    log = _gust(ctrl, plant, (0.3, 0.0), 1.0)
    final = [o.setpoint for o in log.outputs[-10:] if o.state == "land_final"]
    assert final and all(sp is not None and sp.vz_m_s == 0.0 for sp in final)


def test_user_abort_climbs_and_holds_above() -> None:
    ctrl, plant, _ = _descending()
    log = fly(ctrl, plant, 15.0, {0.0: AbortLanding()}, until="goto")
    assert log.states[0] == "land_abort" and ctrl.state == "goto"
    assert abs(plant.uav_in_pattern().z_m - 1.5) < 0.15
    result = ctrl.command(AbortLanding(), plant.t_s)
    assert not result.accepted and "no landing in progress" in result.reason


def test_goto_cancels_landing_but_not_the_committed_final_phase() -> None:
    ctrl, plant, _ = _descending()
    assert ctrl.command(GoTo(P_A), plant.t_s).accepted and ctrl.state == "goto"
    ctrl.command(Land(), plant.t_s)
    fly(ctrl, plant, 25.0, until="land_final")
    result = ctrl.command(GoTo(P_A), plant.t_s)
    assert not result.accepted and "committed" in result.reason
    assert not ctrl.command(Hold(), plant.t_s).accepted
    assert ctrl.command(AbortLanding(), plant.t_s).accepted and ctrl.state == "land_abort"


def test_strictness_hover_holds_after_a_failed_attempt() -> None:
    ctrl, plant, _ = _descending(MissionConfig(land_strictness=LandStrictness.HOVER))
    plant.uav_w[1] += 0.6
    log = fly(ctrl, plant, 0.5)
    assert ctrl.state == "hold" and "land_abort" not in log.states


def test_strictness_land_anyway_hands_over_to_the_autopilot() -> None:
    ctrl, plant, _ = _descending(MissionConfig(land_strictness="land_anyway"))  # type: ignore[arg-type]
    plant.uav_w[1] += 0.6
    log = fly(ctrl, plant, 10.0, until="landed")
    assert [o.action for o in log.outputs].count(Action.LAND) == 1
    assert "autopilot_land" in log.states and ctrl.state == "landed"
    assert any("left the guided mode" in e for e in log.events)


# -- target loss ----------------------------------------------------------------------------------

def test_short_loss_coasts_then_regains_and_resumes() -> None:
    ctrl, plant = airborne(at=P_A, robot_v_p=(0.0, 0.3, 0.0))
    fly(ctrl, plant, 8.0)
    plant.occluded = True
    log = fly(ctrl, plant, 1.0)
    assert ctrl.state == "lost_coast"
    coast = [o.setpoint for o in log.outputs if o.state == "lost_coast"]
    assert all(s is not None and s.vz_m_s == 0.0 and s.vy_m_s > 0.2 for s in coast)  # robot speed
    plant.occluded = False
    log = fly(ctrl, plant, 8.0)
    assert log.states[-1] == "goto" and any("pattern regained" in e for e in log.events)
    t = plant.uav_in_pattern()
    assert math.hypot(t.x_m, t.y_m) < 0.1 and abs(t.z_m - 1.5) < 0.1


def test_longer_loss_searches_towards_the_robot_climbing_and_regains() -> None:
    ctrl, plant = airborne(at=P_A, robot_v_p=(0.6, 0.0, 0.0))
    fly(ctrl, plant, 8.0)
    plant.occluded = True
    log = fly(ctrl, plant, 3.0)
    assert ctrl.state == "lost_search" and "lost_coast" in log.states
    search = [o.setpoint for o in log.outputs if o.state == "lost_search"]
    assert search and all(s is not None for s in search)
    vx = np.array([s.vx_m_s for s in search if s is not None])
    vz = np.array([s.vz_m_s for s in search if s is not None])
    assert np.all(vx >= 0.5)  # at least the robot's speed, towards it
    # it climbs only once the view at its height no longer covers where the robot may be
    assert vz[0] == 0.0 and vz[-1] > 0.0 and np.all(np.diff(vz) >= 0.0)
    assert plant.uav_in_pattern().z_m > 1.6  # climbing widens the view
    plant.occluded = False
    log = fly(ctrl, plant, 10.0)
    assert log.states[-1] == "goto" and any("pattern regained" in e for e in log.events)
    t = plant.uav_in_pattern()
    assert math.hypot(t.x_m, t.y_m) < 0.15 and abs(t.z_m - 1.5) < 0.1


def test_search_climbs_no_higher_than_its_ceiling() -> None:
    # a robot that may accelerate hard: the view soon needs more than the 2 m ceiling
    cfg = MissionConfig(search_height_m=2.0, search_s=8.0, search_robot_accel_m_s2=0.3,
                        search_give_up_view_fraction=1.0)
    ctrl, plant = airborne(cfg, at=P_A)
    plant.occluded = True
    log = fly(ctrl, plant, cfg.estimate_max_age_s + cfg.coast_s + cfg.search_s - 0.5)
    search = [(o, p) for o, p in zip(log.outputs, log.truth, strict=True)
              if o.state == "lost_search"]
    heights = [p.z_m for _, p in search]
    assert max(heights) <= cfg.search_height_m + cfg.search_climb_m_s * DT + 1e-6
    assert heights[-1] > P_A.z_m + 0.1  # it did climb, as the view needed
    # and gave up below the ceiling by the rule (the view there is too small), not search_s
    assert ctrl.state == "failsafe"
    assert any("the view covers at search_height_m 2.0 m" in e for e in log.events)
    assert len(search) * DT < cfg.search_s


def test_search_finds_a_robot_that_drove_out_of_view() -> None:
    """The robot speeds away while the camera is blind; coasting alone would not
    bring it back into view, the search (robot velocity + approach) does."""
    ctrl, plant = airborne(at=P_A, robot_v_p=(0.3, 0.0, 0.0))
    fly(ctrl, plant, 6.0)
    plant.occluded = True
    plant.robot_v_p = np.array([0.9, 0.0, 0.0])
    fly(ctrl, plant, 2.0)
    plant.robot_v_p = np.array([0.0, 0.0, 0.0])  # it stops, out of view
    plant.occluded = False
    assert not plant.visible()
    log = fly(ctrl, plant, 8.0)
    assert "lost_search" in log.states and log.states[-1] == "goto"


def test_loss_gives_up_to_hover_and_says_so() -> None:
    ctrl, plant = airborne(at=P_A)
    plant.occluded = True
    cfg = MissionConfig()
    log = fly(ctrl, plant, cfg.estimate_max_age_s + cfg.coast_s + cfg.search_s + 1.0)
    assert ctrl.state == "failsafe" and log.outputs[-1].action is Action.HOLD
    assert any("search gave up" in e and "hovering" in e for e in log.events)
    assert not ctrl.command(Land(), plant.t_s).accepted
    assert ctrl.command(SetMode(Mode.TELEOPERATED), plant.t_s).accepted
    assert ctrl.state == "teleop"


def test_loss_gives_up_to_the_operator() -> None:
    ctrl, plant = airborne(MissionConfig(failsafe=Failsafe.TELEOPERATED, search_s=1.0), at=P_A)
    plant.occluded = True
    log = fly(ctrl, plant, 3.0)
    assert ctrl.state == "teleop" and ctrl.mode is Mode.TELEOPERATED
    assert any("handed back to the operator" in e for e in log.events)
    last = log.outputs[-1].setpoint
    assert last is not None and (last.vx_m_s, last.vy_m_s, last.vz_m_s) == (0.0, 0.0, 0.0)
    assert ctrl.command(Teleop(0.2, 0.0, 0.0, 0.0), plant.t_s).accepted


def test_loss_during_alignment_resumes_the_landing() -> None:
    ctrl, plant = airborne(at=P_A)
    fly(ctrl, plant, 0.5, {0.0: Land()})
    plant.occluded = True
    log = fly(ctrl, plant, 1.0)
    assert ctrl.state == "lost_coast" and "land_align" in log.states
    plant.occluded = False
    log = fly(ctrl, plant, 25.0, until="landed")
    assert log.states[0] in ("lost_coast", "lost_search") and "land_align" in log.states
    assert ctrl.state == "landed"


def test_abort_while_lost_in_a_landing_resumes_as_abort() -> None:
    ctrl, plant = airborne(at=P_A)
    fly(ctrl, plant, 0.5, {0.0: Land()})
    plant.occluded = True
    fly(ctrl, plant, 1.5)
    result = ctrl.command(AbortLanding(), plant.t_s)
    assert result.accepted and "once regained" in result.reason
    plant.occluded = False
    log = fly(ctrl, plant, 15.0, until="goto")
    assert "land_abort" in log.states and ctrl.state == "goto"


def test_hold_follows_the_pattern_and_falls_back_to_position_hold() -> None:
    ctrl, plant = airborne(at=RelativePose(0.2, 0.0, 2.0, 0.0))
    fly(ctrl, plant, 3.0, {0.0: Hold()})
    assert ctrl.state == "hold"
    held = plant.uav_in_pattern()
    plant.robot_v_p = np.array([0.0, 0.3, 0.0])
    fly(ctrl, plant, 15.0)
    t = plant.uav_in_pattern()
    assert math.hypot(t.x_m - held.x_m, t.y_m - held.y_m) < 0.1  # held relative to the pattern
    plant.occluded = True
    log = fly(ctrl, plant, 2.0)
    assert set(log.states) == {"hold"} and log.outputs[-1].action is Action.HOLD
    assert any("autopilot position hold" in e for e in log.events)


def test_commands_from_failsafe_and_lost_states() -> None:
    ctrl, plant = airborne(MissionConfig(search_s=0.5), at=P_A)
    plant.occluded = True
    fly(ctrl, plant, 1.0)
    assert ctrl.state == "lost_coast"
    assert ctrl.command(Hold(), plant.t_s).accepted and ctrl.state == "hold"
    ctrl.command(GoTo(P_A), plant.t_s - 0.9)  # refused: not in view at that time either
    fly(ctrl, plant, 0.1)
    plant.occluded = False
    fly(ctrl, plant, 1.0)
    assert ctrl.command(GoTo(P_A), plant.t_s).accepted
    plant.occluded = True
    fly(ctrl, plant, 3.0)
    assert ctrl.state == "failsafe"
    plant.occluded = False
    fly(ctrl, plant, 1.0)
    assert ctrl.state == "failsafe"  # after giving up it waits for the operator
    assert ctrl.command(GoTo(P_A), plant.t_s).accepted and ctrl.state == "goto"


def test_unexpected_touchdown_is_reported() -> None:
    ctrl, plant = airborne(at=P_A)
    plant.landed = True  # e.g. the pilot landed it with the radio
    out = fly(ctrl, plant, DT).outputs[-1]
    assert out.state == "landed" and out.action is Action.NONE
    assert any("reports it landed" in e for e in out.events)


def test_importing_the_package_is_cheap() -> None:
    import subprocess
    import sys
    code = ("import sys, perch.mission as m; assert 'scipy' not in sys.modules; "
            "assert m.HighLevelController.__name__ == 'HighLevelController'")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("memory_s", [4.0, 0.01])
def test_a_loss_soon_after_the_target_filter_restarted_searches_with_the_motion_from_before(
        memory_s: float) -> None:
    """Seen again for a moment after a gap (the target filter restarts: not ready), then
    lost: the search predicts the robot at the velocity known from before the gap
    (search_motion_memory_s), not standing still with its whole speed uncertain (which
    gave up at once, in an abort's climb over a 1.5 m/s robot)."""
    cfg = MissionConfig(search_motion_memory_s=memory_s)
    ctrl, plant = airborne(cfg, at=P_A, robot_v_p=(0.0, 0.8, 0.0))
    fly(ctrl, plant, 8.0)  # following: the filter is ready
    plant.occluded = True
    fly(ctrl, plant, 0.7)  # a gap over target.max_gap_s: the next estimate restarts it
    plant.occluded = False
    fly(ctrl, plant, 0.15)
    assert ctrl.state == "goto"
    plant.occluded = True
    log = fly(ctrl, plant, cfg.estimate_max_age_s + cfg.coast_s + 0.2)
    start = next(e for e in log.events if "lost_coast -> lost_search" in e)
    pred = ctrl._loss.prediction
    assert pred is not None
    speed = float(np.hypot(*pred.v_s))
    radius = float(start.split("it may be ")[1].split(" m")[0])
    if memory_s > 1.0:
        assert abs(speed - 0.8) < 0.15 and radius < 0.5, (speed, start)
    else:  # the old behaviour: a robot taken as stopped, its whole speed uncertain
        assert speed < 0.05 and radius > 0.8, (speed, start)
