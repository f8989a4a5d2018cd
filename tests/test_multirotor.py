"""Physics sanity of the simulated multirotor, its GUIDED-mode rules and the world contact."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from perch.messages import VelocitySetpoint
from perch.sim.multirotor import (
    FlightMode,
    Multirotor,
    MultirotorConfig,
    MultirotorConfigError,
    check_rate_divides,
    load_multirotor_config,
)
from perch.sim.robot import Circle, Robot, RobotConfig, Straight
from perch.sim.wind import Wind, WindConfig
from perch.sim.world import World

CONTROL_HZ = 20.0
DATA_FILE = Path(__file__).resolve().parents[1] / "perch" / "data" / "multirotor_default.yaml"


def hovering(config: MultirotorConfig | None = None, yaw_rad: float = 0.0, seed: int = 0,
             ) -> Multirotor:
    return Multirotor(config or MultirotorConfig.default(), np.random.default_rng(seed),
                      position_w=(0.0, 0.0, 3.0), yaw_rad=yaw_rad, airborne=True)


def fly(m: Multirotor, duration_s: float, setpoint: tuple[float, float, float, float] | None,
        wind_w: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> list:
    """Step ``duration_s``, sending ``setpoint`` (vx, vy, vz, wz in s) at 20 Hz
    (None: send nothing); return the state after every step."""
    every = check_rate_divides(m.config.physics_rate_hz, CONTROL_HZ, "control")
    states = []
    for i in range(round(duration_s / m.dt_s)):
        if setpoint is not None and i % every == 0:
            m.command_velocity(VelocitySetpoint(m.t_s, *setpoint))
        m.step(wind_w)
        states.append(m.state)
    return states


# --------------------------------------------------------------------------- config


def test_default_file_documents_every_parameter() -> None:
    data = yaml.safe_load(DATA_FILE.read_text())
    names = {f for f in MultirotorConfig.__dataclass_fields__}
    assert set(data) == names
    for name, entry in data.items():
        for key in ("value", "unit", "description", "source"):
            assert str(entry.get(key, "")).strip(), f"{name} lacks a {key}"
    config = MultirotorConfig.default()
    assert config.physics_rate_hz == 240
    assert config.guided_timeout_s == 3.0
    assert config.angle_max_deg == 30.0


def test_every_parameter_is_documented() -> None:
    doc = (DATA_FILE.parents[2] / "docs" / "simulator-models.md").read_text()
    for name in MultirotorConfig.__dataclass_fields__:
        assert f"`{name}`" in doc, name
    for name in RobotConfig.__dataclass_fields__:
        assert f"`{name}`" in doc, name


def test_config_refuses_unknown_nonfinite_and_nonpositive_naming_the_field(
        tmp_path: Path) -> None:
    base = MultirotorConfig.default()
    with pytest.raises(MultirotorConfigError, match="wind_speed"):
        base.replace(wind_speed=3.0)
    with pytest.raises(MultirotorConfigError, match=r"accel_max_xy_m_s2.*nan"):
        base.replace(accel_max_xy_m_s2=float("nan"))
    with pytest.raises(MultirotorConfigError, match=r"guided_timeout_s.*> 0"):
        base.replace(guided_timeout_s=0.0)
    with pytest.raises(MultirotorConfigError, match=r"drag_linear_1_s.*>= 0"):
        base.replace(drag_linear_1_s=-0.1)
    with pytest.raises(MultirotorConfigError, match="physics_rate_hz"):
        base.replace(physics_rate_hz=240.5)
    with pytest.raises(MultirotorConfigError, match="angle_max_deg"):
        base.replace(angle_max_deg=85.0)
    assert base.replace(drag_linear_1_s=0.0).drag_linear_1_s == 0.0
    override = tmp_path / "fast.yaml"
    override.write_text("accel_max_xy_m_s2: 5.0\nland_speed_m_s: {value: 0.3}\n")
    loaded = load_multirotor_config(override)
    assert loaded.accel_max_xy_m_s2 == 5.0 and loaded.land_speed_m_s == 0.3
    assert loaded.jerk_max_xy_m_s3 == base.jerk_max_xy_m_s3
    override.write_text("land_sped_m_s: 0.3\n")
    with pytest.raises(MultirotorConfigError, match="land_sped_m_s"):
        load_multirotor_config(override)


def test_rates_must_divide_the_physics_rate() -> None:
    assert check_rate_divides(240, 30.0, "camera") == 8
    assert check_rate_divides(240, 20.0, "control") == 12
    with pytest.raises(ValueError, match="estimator = 14"):
        check_rate_divides(240, 14.0, "estimator")
    m = hovering()
    with pytest.raises(ValueError, match="whole number"):
        m.advance(0.001)


# --------------------------------------------------------------------------- flight


def test_hover_holds_position_and_level_attitude() -> None:
    m = hovering(yaw_rad=0.4)
    fly(m, 10.0, (0.0, 0.0, 0.0, 0.0))
    s = m.state
    assert np.allclose(s.position_w, (0.0, 0.0, 3.0), atol=1e-9)
    assert abs(s.roll_rad) < 1e-9 and abs(s.pitch_rad) < 1e-9
    assert s.yaw_rad == pytest.approx(0.4)
    assert s.mode is FlightMode.GUIDED and not s.guided_timed_out


def test_commanded_speed_reached_within_the_lag_in_the_stabilized_frame() -> None:
    # 1 m/s forward at heading 0.7 rad: 95 % within 1.5 s (shaping lag 0.5 s,
    # acceleration 2.5 m/s^2 and jerk 5 m/s^3 limits, attitude lag 0.15 s), not instantly.
    m = hovering(yaw_rad=0.7)
    states = fly(m, 8.0, (1.0, 0.0, 0.0, 0.0))
    forward = np.array([s.velocity_s[0] for s in states])
    lateral = np.array([s.velocity_s[1] for s in states])
    t = np.array([s.t_s for s in states])
    t95 = t[np.argmax(forward >= 0.95)]
    assert 0.6 < t95 < 1.5
    assert forward.max() < 1.05  # no more than 5 % overshoot
    assert np.all(forward[t > 1.5] > 0.94)  # drag is learned by the integral, no big sag
    assert abs(forward[-1] - 1.0) < 0.02
    assert np.abs(lateral).max() < 1e-9
    vx, vy, _ = states[-1].velocity_w
    assert math.atan2(vy, vx) == pytest.approx(0.7, abs=1e-6)


def test_acceleration_limited_and_tilt_matches_acceleration() -> None:
    config = MultirotorConfig.default().replace(drag_linear_1_s=0.0, drag_quadratic_1_m=0.0)
    m = hovering(config)
    states = fly(m, 5.0, (5.0, 0.0, 0.0, 0.0))
    v = np.array([s.velocity_w[0] for s in states])
    a = np.diff(v) / m.dt_s
    tilt = np.array([s.pitch_rad for s in states[1:]])
    # WPNAV_ACCEL limits the shaped target; the feedback that catches up with the
    # attitude lag adds up to about a quarter on top, briefly.
    assert a.max() < 1.3 * config.accel_max_xy_m_s2
    assert np.mean(a[: round(2.0 / m.dt_s)]) < config.accel_max_xy_m_s2
    steady = a > 0.95 * config.accel_max_xy_m_s2  # the constant-acceleration phase
    assert steady.sum() > 100
    assert np.allclose(np.tan(tilt[steady]) * config.gravity_m_s2, a[steady], rtol=0.01)
    assert np.all(tilt[steady] > 0)  # accelerating forward = nose down = pitch > 0


def test_tilt_is_limited_to_angle_max() -> None:
    config = MultirotorConfig.default().replace(accel_max_xy_m_s2=20.0, jerk_max_xy_m_s3=200.0)
    m = hovering(config)
    states = fly(m, 2.0, (0.0, -8.0, 0.0, 0.0))
    roll = np.array([s.roll_rad for s in states])
    assert roll.max() <= math.radians(30.0) + 1e-9
    assert roll.max() > math.radians(29.0)  # right side down to accelerate right


def test_steady_wind_gives_steady_tilt_into_the_wind_and_holds_position() -> None:
    config = MultirotorConfig.default()
    m = hovering(config, yaw_rad=1.0)
    wind = (5.0, 0.0, 0.0)
    states = fly(m, 25.0, (0.0, 0.0, 0.0, 0.0), wind)
    s = states[-1]
    assert np.allclose(s.position_w, (0.0, 0.0, 3.0), atol=0.01)
    drag = (config.drag_linear_1_s + config.drag_quadratic_1_m * 5.0) * 5.0
    z_b = m.T_w_b()[:3, 2]
    tilt = math.atan2(math.hypot(z_b[0], z_b[1]), z_b[2])
    assert math.tan(tilt) * config.gravity_m_s2 == pytest.approx(drag, rel=0.01)
    assert z_b[0] < 0 and abs(z_b[1]) < 1e-3 * abs(z_b[0])  # thrust leans into the wind
    roll_late = [st.roll_rad for st in states[-240:]]
    assert np.ptp(roll_late) < 1e-4  # steady


def test_yaw_rate_is_limited_and_lagged() -> None:
    m = hovering()
    states = fly(m, 3.0, (0.0, 0.0, 0.0, 3.0))
    rates = np.array([s.yaw_rate_rad_s for s in states])
    assert rates.max() == pytest.approx(math.radians(60.0), rel=1e-6)
    accel = np.diff(rates) / m.dt_s
    assert accel.max() <= math.radians(270.0) + 1e-6
    m = hovering()
    states = fly(m, 2.0, (0.0, 0.0, 0.0, 0.5))
    rates = np.array([s.yaw_rate_rad_s for s in states])
    t = np.array([s.t_s for s in states])
    t95 = t[np.argmax(rates >= 0.95 * 0.5)]
    assert 0.2 < t95 < 0.6
    assert rates[-1] == pytest.approx(0.5, rel=1e-4)


def test_climb_and_descent_rates_are_limited() -> None:
    m = hovering()
    up = fly(m, 6.0, (0.0, 0.0, 5.0, 0.0))
    assert max(s.velocity_w[2] for s in up) == pytest.approx(2.5, abs=0.05)
    down = fly(m, 6.0, (0.0, 0.0, -5.0, 0.0))
    assert min(s.velocity_w[2] for s in down) == pytest.approx(-1.5, abs=0.05)


def test_guided_timeout_brakes_and_holds_after_3_s_without_setpoints() -> None:
    m = hovering()
    m.command_velocity(VelocitySetpoint(0.0, 1.0, 0.0, 0.0, 0.0))
    states = fly(m, 12.0, None)
    t = np.array([s.t_s for s in states])
    speed = np.array([s.velocity_w[0] for s in states])
    assert speed[np.searchsorted(t, 2.95)] > 0.95
    assert not states[np.searchsorted(t, 2.95)].guided_timed_out
    assert states[np.searchsorted(t, 3.05)].guided_timed_out
    assert abs(speed[np.searchsorted(t, 7.0)]) < 0.02
    x_9 = states[np.searchsorted(t, 9.0)].position_w[0]
    assert states[-1].position_w[0] == pytest.approx(x_9, abs=0.005)  # holds
    assert 2.8 < x_9 < 3.4  # 3 s at 1 m/s, then the braking distance
    # A new set-point resumes velocity control.
    fly(m, 3.0, (0.0, 0.5, 0.0, 0.0))
    assert m.state.velocity_s[1] == pytest.approx(0.5, abs=0.03)
    assert not m.state.guided_timed_out


def test_takeoff_reaches_the_height_above_the_takeoff_point_then_holds() -> None:
    m = Multirotor(MultirotorConfig.default(), np.random.default_rng(0))
    assert m.landed and not m.command_velocity(VelocitySetpoint.zero(0.0))
    z0 = m.position_w[2]
    assert z0 == pytest.approx(m.config.gear_height_m)
    assert m.takeoff(3.5)
    states = fly(m, 6.0, None)
    assert max(s.velocity_w[2] for s in states) <= 2.5 + 0.05
    assert m.mode is FlightMode.GUIDED
    assert m.position_w[2] == pytest.approx(z0 + 3.5, abs=0.05)
    assert m.height_above_home_m == pytest.approx(3.5, abs=0.05)
    assert max(s.position_w[2] for s in states) < z0 + 3.5 + 0.1
    assert not m.takeoff(2.0)  # only from the ground


def test_land_mode_touches_down_on_the_ground_at_land_speed() -> None:
    m = hovering()
    assert m.land()
    assert not m.command_velocity(VelocitySetpoint(0.0, 1.0, 0.0, 0.0, 0.0))
    fly(m, 10.0, None)
    td = m.touchdown
    assert m.landed and td is not None and td.surface == "ground"
    assert td.vertical_speed_m_s == pytest.approx(0.5, abs=0.02)
    assert td.t_s == pytest.approx((3.0 - m.config.gear_height_m) / 0.5, abs=0.5)
    assert m.position_w == pytest.approx((0.0, 0.0, m.config.gear_height_m))
    assert m.state.velocity_w == (0.0, 0.0, 0.0) and not m.state.armed


def test_guided_descent_onto_the_ground_is_a_touchdown() -> None:
    m = hovering()
    fly(m, 5.0, (0.0, 0.0, -1.0, 0.0))
    assert m.landed and m.touchdown is not None
    assert m.touchdown.vertical_speed_m_s == pytest.approx(1.0, abs=0.05)


def test_reported_attitude_has_latency_bias_and_noise() -> None:
    config = MultirotorConfig.default()
    m = hovering(config, seed=3)
    rate = config.attitude_rate_hz
    bias = m.attitude_bias_rad
    assert bias != (0.0, 0.0)
    for i in range(round(10.0 / m.dt_s)):
        if i % 12 == 0:  # wobble so that truth changes
            m.command_velocity(VelocitySetpoint(m.t_s, math.sin(i * 1e-3), 0.0, 0.0, 0.0))
        m.step()
        report = m.reported_attitude()
        if m.t_s < 0.1:
            continue  # no sample is older than the latency yet
        assert m.t_s - config.attitude_latency_s - 1.0 / rate - m.dt_s <= report.t_s
        assert report.t_s <= m.t_s - config.attitude_latency_s + 1e-9
    assert m.reported_attitude() is m.reported_attitude()  # same sample, same value
    # Zero noise: the report is the true attitude at its timestamp plus the bias.
    quiet = hovering(config.replace(attitude_noise_std_deg=0.0), seed=3)
    truth = {0: quiet.true_attitude().pitch_rad}
    for _ in range(480):
        quiet.command_velocity(VelocitySetpoint(quiet.t_s, 1.0, 0.0, 0.0, 0.0))
        quiet.step()
        truth[round(quiet.t_s / quiet.dt_s)] = quiet.true_attitude().pitch_rad
        r = quiet.reported_attitude()
        assert r.pitch_rad - quiet.attitude_bias_rad[1] == pytest.approx(
            truth[round(r.t_s / quiet.dt_s)], abs=1e-12)


def test_reported_attitude_noise_statistics() -> None:
    config = MultirotorConfig.default().replace(attitude_bias_std_deg=0.0)
    m = hovering(config, seed=5)
    samples = []
    for _ in range(3000):
        m.advance(6 * m.dt_s)  # polled at 40 Hz, a 50 Hz stream: a new sample each time
        samples.append(m.reported_attitude().roll_rad)
    std = np.std(samples)
    assert std == pytest.approx(math.radians(config.attitude_noise_std_deg), rel=0.1)


def test_T_w_b_matches_the_state() -> None:
    m = hovering(yaw_rad=2.0)
    fly(m, 0.6, (1.5, -1.0, 0.3, 0.4))
    s = m.state
    T = m.T_w_b()
    assert T[:3, 3] == pytest.approx(s.position_w)
    yaw, pitch, roll = Rotation.from_matrix(T[:3, :3]).as_euler("ZYX")
    assert (yaw, pitch, roll) == pytest.approx((s.yaw_rad, s.pitch_rad, s.roll_rad))
    assert s.pitch_rad > 0 and T[2, 0] < 0  # pitching to go forward puts the nose down


def test_same_seed_same_trajectory() -> None:
    def run(seed: int) -> tuple[list, list]:
        rng = np.random.default_rng(seed)
        wind = Wind(WindConfig(speed_m_s=3.0, turbulence_std_m_s=1.0), 1 / 240,
                    rng.spawn(1)[0])
        m = hovering(seed=seed)
        states, reports = [], []
        for i in range(1200):
            if i % 12 == 0:
                m.command_velocity(VelocitySetpoint(m.t_s, 0.5, 0.2, -0.1, 0.3))
            m.step(wind.step())
            states.append(m.state)
            reports.append(m.reported_attitude())
        return states, reports

    a, b, c = run(7), run(7), run(8)
    assert a == b
    assert a[0][-1] != c[0][-1]


# --------------------------------------------------------------------------- world


def make_world(segments: tuple, *, airborne_at: tuple[float, float, float] | None = None,
               ) -> World:
    config = MultirotorConfig.default()
    rng = np.random.default_rng(0)
    robot = Robot(RobotConfig(), config.dt_s, segments, x_m=1.0, y_m=-2.0, heading_rad=0.3)
    wind = Wind(WindConfig(), config.dt_s, rng.spawn(1)[0])
    return World(config, robot, wind, rng, vehicle_position_w=airborne_at,
                 airborne=airborne_at is not None)


def test_vehicle_starts_on_the_platform_and_rides_a_circling_robot() -> None:
    world = make_world((Circle(speed_m_s=0.5, radius_m=4.0, laps=0.5),))
    assert world.vehicle.landed
    assert world.vehicle.position_w[2] == pytest.approx(0.40 + world.vehicle.config.gear_height_m)
    before = world.uav_in_pattern()
    world.advance(30.0)
    assert world.robot.done  # half a lap driven
    after = world.uav_in_pattern()
    assert world.vehicle.landed
    assert (after.x_m, after.y_m, after.z_m) == pytest.approx(
        (before.x_m, before.y_m, before.z_m), abs=1e-6)
    assert after.yaw_rad == pytest.approx(before.yaw_rad, abs=1e-6)
    assert world.vehicle.state.velocity_w[:2] == pytest.approx((0.0, 0.0), abs=1e-6)


def test_landing_on_a_moving_platform_is_detected_and_the_vehicle_rides_it() -> None:
    world = make_world((Straight(speed_m_s=0.5, duration_s=60.0),),
                       airborne_at=(1.0, -2.0, 2.5))
    every = world.steps_per(CONTROL_HZ)
    for i in range(round(20.0 / world.dt_s)):
        if i % every == 0 and not world.vehicle.landed:
            # Ground-truth follow: feed the robot's velocity forward and close the
            # position error, descending once over the pattern.
            rel = world.pattern_in_stabilized()
            heading = world.vehicle.yaw_rad
            rvx, rvy = world.robot.state.velocity_w
            c, s = math.cos(heading), math.sin(heading)
            vx = c * rvx + s * rvy + 1.0 * rel.x_m
            vy = -s * rvx + c * rvy + 1.0 * rel.y_m
            vz = -0.4 if math.hypot(rel.x_m, rel.y_m) < 0.1 else 0.0
            world.vehicle.command_velocity(VelocitySetpoint(world.t_s, vx, vy, vz, 0.0))
        world.step()
    td = world.vehicle.touchdown
    assert world.landed_on_platform and td is not None and td.surface == "platform"
    err = world.touchdown_error_m()
    assert err is not None and err < 0.1
    rel_td = world.touchdown_in_pattern
    assert rel_td is not None
    assert rel_td.z_m == pytest.approx(world.vehicle.config.gear_height_m, abs=1e-9)
    rel_now = world.uav_in_pattern()
    assert (rel_now.x_m, rel_now.y_m) == pytest.approx((rel_td.x_m, rel_td.y_m), abs=1e-3)
    assert world.vehicle.state.velocity_w[:2] == pytest.approx(
        world.robot.state.velocity_w, abs=1e-6)


def test_world_refuses_mismatched_time_steps() -> None:
    config = MultirotorConfig.default()
    rng = np.random.default_rng(0)
    robot = Robot(RobotConfig(), 0.01, ())
    wind = Wind(WindConfig(), config.dt_s, rng)
    with pytest.raises(ValueError, match="robot dt_s"):
        World(config, robot, wind, rng)


def test_takeoff_from_a_moving_platform_leaves_it_behind() -> None:
    world = make_world((Straight(speed_m_s=1.0, duration_s=30.0),))
    world.advance(2.0)
    start = world.vehicle.position_w
    assert world.vehicle.state.velocity_w[:2] == pytest.approx(world.robot.state.velocity_w)
    assert world.vehicle.takeoff(3.0)
    world.advance(8.0)
    v = world.vehicle
    assert v.mode is FlightMode.GUIDED and v.height_above_home_m == pytest.approx(3.0, abs=0.05)
    # Lifted off carrying the robot's speed, then braked and holds its position in w.
    assert math.hypot(*v.state.velocity_w[:2]) < 0.05
    assert math.hypot(v.position_w[0] - start[0], v.position_w[1] - start[1]) < 2.0
    assert world.uav_in_pattern().y_m < -5.0  # the robot drove on
