"""The simulator's autopilot adapter, scenarios, closed-loop runner and outputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perch.autopilot.base import Autopilot, AutopilotError
from perch.autopilot.sim import SimAutopilot, interpolate_attitude
from perch.messages import Attitude, VelocitySetpoint
from perch.sim.multirotor import FlightMode, MultirotorConfig
from perch.sim.robot import Robot, RobotConfig
from perch.sim.wind import Wind, WindConfig
from perch.sim.world import World


def _world(seed: int = 0, airborne: bool = False, **config: float) -> World:
    cfg = MultirotorConfig.default().replace(**config)
    robot = Robot(RobotConfig(), cfg.dt_s)
    wind = Wind(WindConfig(), cfg.dt_s, np.random.default_rng(seed))
    position = None
    if airborne:
        x, y, z = robot.pattern_origin_w()
        position = (x, y, z + 2.0)
    return World(cfg, robot, wind, np.random.default_rng(seed + 1),
                 vehicle_position_w=position, airborne=airborne)


def _advance(world: World, autopilot: SimAutopilot, duration_s: float) -> None:
    for _ in range(round(duration_s / world.dt_s)):
        world.step()
        autopilot.poll()


# --------------------------------------------------------------------------- autopilot


def test_interpolate_attitude_is_linear_between_samples_and_none_outside() -> None:
    history = [Attitude(0.0, 0.0, 0.1), Attitude(0.02, 0.2, -0.1), Attitude(0.04, 0.4, 0.3)]
    times = [a.t_s for a in history]
    mid = interpolate_attitude(times, history, 0.005)
    assert mid is not None
    assert mid.t_s == 0.005
    assert mid.roll_rad == pytest.approx(0.05)
    assert mid.pitch_rad == pytest.approx(0.05)
    exact = interpolate_attitude(times, history, 0.04)
    assert exact is not None and exact.roll_rad == pytest.approx(0.4)
    assert interpolate_attitude(times, history, -0.001) is None
    assert interpolate_attitude(times, history, 0.0401) is None
    assert interpolate_attitude(times, history, math.nan) is None
    assert interpolate_attitude([], [], 0.0) is None


def test_sim_autopilot_is_an_autopilot() -> None:
    assert isinstance(SimAutopilot(_world()), Autopilot)


def test_attitude_history_has_the_stream_rate_latency_and_bias() -> None:
    world = _world(airborne=True, attitude_noise_std_deg=0.0, attitude_bias_std_deg=1.0)
    ap = SimAutopilot(world)
    # Tilt the vehicle: accelerate forward, then keep flying.
    for _ in range(40):
        ap.send_velocity(VelocitySetpoint(world.t_s, 3.0, 0.0, 0.0, 0.0))
        _advance(world, ap, 0.05)
    cfg = world.vehicle.config
    latest = ap.latest_attitude()
    assert latest is not None
    now = world.t_s
    # The newest sample that arrived was taken at least the latency ago, at the stream rate.
    assert now - cfg.attitude_latency_s - 1.0 / cfg.attitude_rate_hz - world.dt_s \
        <= latest.t_s <= now - cfg.attitude_latency_s + 1e-9
    assert ap.attitude_at(now) is None  # not arrived yet
    assert ap.attitude_at(now - 10.0) is None  # older than the history kept
    # Inside the history: between the samples, with the vehicle's bias.
    t = latest.t_s - 0.5 + 0.5 / cfg.attitude_rate_hz
    got = ap.attitude_at(t)
    assert got is not None and got.t_s == t
    bias_roll, bias_pitch = world.vehicle.attitude_bias_rad
    assert abs(bias_roll) + abs(bias_pitch) > 0
    # Samples are exactly what the multirotor reported; interpolation between them.
    samples = ap._samples
    times = [a.t_s for a in samples]
    # Taken on the physics tick at or before each 50 Hz instant: 50 Hz on average.
    gaps = np.diff(times[-51:])
    assert np.mean(gaps) == pytest.approx(1.0 / cfg.attitude_rate_hz, rel=1e-6)
    assert np.all(np.abs(gaps - 1.0 / cfg.attitude_rate_hz) < world.dt_s)
    i = int(np.searchsorted(times, t))
    a, b = samples[i - 1], samples[i]
    u = (t - a.t_s) / (b.t_s - a.t_s)
    assert got.pitch_rad == pytest.approx(a.pitch_rad + u * (b.pitch_rad - a.pitch_rad))
    assert got.pitch_rad > math.radians(3.0)  # nose down while accelerating forward


def test_take_off_hover_and_refusals() -> None:
    world = _world()
    ap = SimAutopilot(world)
    with pytest.raises(AutopilotError, match="refused"):
        ap.send_velocity(VelocitySetpoint.zero(0.0))
    with pytest.raises(AutopilotError, match="height_m"):
        ap.arm_and_takeoff(math.nan)
    ap.arm_and_takeoff(2.0)
    with pytest.raises(AutopilotError, match="not landed"):
        ap.arm_and_takeoff(2.0)
    _advance(world, ap, 4.0)
    status = ap.status()
    assert status.in_air and status.armed and not status.landed and status.guided
    assert status.altitude_m == pytest.approx(2.0, abs=0.05)
    # Hover holds while zero set-points stream.
    for _ in range(40):
        ap.hold()
        _advance(world, ap, 0.05)
    status = ap.status()
    assert status.altitude_m == pytest.approx(2.0, abs=0.05)
    assert status.velocity_s is not None and np.linalg.norm(status.velocity_s) < 0.05
    assert ap.flight_mode is FlightMode.GUIDED
    # LAND: no longer guided; descends and lands on the platform it took off from.
    ap.land()
    assert not ap.status().guided
    _advance(world, ap, 8.0)
    assert ap.status().landed
    assert world.landed_on_platform
