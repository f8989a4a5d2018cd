"""The simulator's autopilot adapter, scenarios, closed-loop runner and outputs."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from perch.autopilot.base import Autopilot, AutopilotError
from perch.cli import main as cli_main
from perch.geometry import interpolate_attitude
from perch.messages import Attitude, RelativePose, VelocitySetpoint
from perch.mission.commands import GoTo
from perch.sim.autopilot import SimAutopilot
from perch.sim.multirotor import FlightMode, MultirotorConfig
from perch.sim.outputs import CameraVideo, annotate_frame, write_outputs
from perch.sim.robot import Robot, RobotConfig, segments_from_dicts
from perch.sim.runner import LOG_COLUMNS, FrameRecord, SimResult, run_scenario
from perch.sim.scenario import ScenarioError, list_scenarios, load_scenario, scenario_from_dict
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
    samples = ap._history.samples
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


# --------------------------------------------------------------------------- scenarios

SHIPPED = ("paper", "follow-line", "follow-circle", "land-static", "gusty", "smoke")

_MINIMAL = {"name": "t", "timeline": [{"at_s": 0.5, "command": "land"}]}


def test_shipped_scenarios_load_and_are_listed() -> None:
    names = [name for name, _ in list_scenarios()]
    for name in SHIPPED:
        assert name in names
        scenario = load_scenario(name)
        assert scenario.name == name
        assert scenario.description
    paper = load_scenario("paper")
    gotos = [e.command.setpoint for e in paper.timeline if isinstance(e.command, GoTo)]
    assert gotos[0] == RelativePose(0.0, 0.0, 1.5, 0.0)  # p_a
    assert gotos[1] == RelativePose(0.0, 0.5, 3.0, math.pi / 2)  # p_f
    assert paper.robot.segments[0].radius_m == 4.0 and paper.robot.segments[0].speed_m_s == 0.5
    assert load_scenario("gusty").wind.speed_m_s == 5.0


@pytest.mark.parametrize(("change", "message"), [
    ({"nmae": "x"}, r"unknown key\(s\) \['nmae'\]"),
    ({"timeline": []}, "timeline: expected a non-empty list"),
    ({"timeline": [{"command": {"type": "lnd"}}]}, r"timeline\[0\]\.command\.type: unknown "
                                                   r"command 'lnd'"),
    ({"timeline": [{"at_s": 1}, {"command": {"type": "goto", "x_m": 0, "y_m": 0}}]},
     r"timeline\[1\]\.command \(goto\): missing \['z_m'\]"),
    ({"timeline": [{"command": {"type": "takeoff", "height_m": -1}}]},
     r"timeline\[0\]\.command \(takeoff\)\.height_m must be > 0"),
    ({"timeline": [{"when": "soon"}]}, r"timeline\[0\]\.when: unknown condition 'soon'"),
    ({"timeline": [{"at_s": 1, "when": "landed"}]}, "give at_s or when, not both"),
    ({"timeline": [{"action": "dance"}]}, r"timeline\[0\]\.action: unknown action 'dance'"),
    ({"timeline": [{"command": {"type": "set_mode", "mode": "auto"}}]},
     r"mode: unknown mode 'auto'"),
    ({"robot": {"segments": [{"type": "circle", "speed_m_s": 0.5}]}},
     r"robot\.segments: robot segment 0 \(circle\)"),
    ({"robot": {"config": {"top_speed": 3}}}, r"robot\.config: unknown key"),
    ({"wind": {"speed_m_s": -1}}, r"wind: WindConfig\.speed_m_s must be >= 0"),
    ({"vehicle": {"config": {"angle_max_deg": 95}}}, r"vehicle\.config: .*angle_max_deg"),
    ({"camera": {"rate_hz": 0}}, r"camera\.rate_hz must be > 0"),
    ({"camera": {"exposure_gain": 0}}, r"camera\.exposure_gain must be > 0"),
    ({"estimator": {"method": "magic"}}, r"estimator\.method: unknown method 'magic'"),
    ({"control": {"x": {"kp_per_s": -1}}}, r"control: .*kp_per_s"),
    ({"mission": {"land_dwell_s": 0}}, r"mission: land_dwell_s must be > 0"),
    ({"duration_s": math.nan}, "duration_s must be a finite number"),
    ({"seed": -3}, "seed must be an integer >= 0, got -3"),
])
def test_scenario_errors_name_the_entry(change: dict[str, object], message: str) -> None:
    with pytest.raises(ScenarioError, match=message) as info:
        scenario_from_dict({**_MINIMAL, **change}, "bad.yaml")
    assert str(info.value).startswith("bad.yaml: ")


def test_scenario_files_yaml_and_toml(tmp_path: Path) -> None:
    toml = tmp_path / "s.toml"
    toml.write_text('name = "t"\nduration_s = 5\n[[timeline]]\nat_s = 0.5\n'
                    'command = {type = "goto", x_m = 0, y_m = 0.5, z_m = 2, yaw_deg = 90}\n')
    scenario = load_scenario(toml)
    assert scenario.timeline[0].command == GoTo(RelativePose(0.0, 0.5, 2.0, math.pi / 2))
    assert scenario.duration_s == 5.0
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ScenarioError, match=r"bad\.yaml: cannot parse"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "missing.yaml")
    with pytest.raises(ScenarioError, match=r"unknown scenario 'nope'.*paper"):
        load_scenario("nope")


# --------------------------------------------------------------------------- closed loop


@pytest.fixture(scope="module")
def smoke() -> SimResult:
    return run_scenario(load_scenario("smoke"))


def test_smoke_scenario_lands_on_the_platform(smoke: SimResult) -> None:
    m = smoke.metrics
    assert m["landed_on_platform"] is True
    assert m["touchdown_error_m"] < 0.05
    assert m["touchdown_yaw_error_rad"] < math.radians(3.0)
    assert m["detection_fraction"] > 0.9
    assert m["follow_rms_error_m"] is None  # the robot never moved
    assert m["time_to_land_s"] > 0
    states = set(smoke.log["state"])
    assert {"hold", "goto", "land_align", "land_descend", "land_final"} <= states
    assert smoke.log["state"][-1] == "landed"
    assert [p.label for p in smoke.phases] == ["auto", "p", "land", "landed"]


def test_estimates_arrive_at_the_modelled_rate_late_with_their_capture_time(
        smoke: SimResult) -> None:
    frames = smoke.frames
    est = smoke.scenario.estimator
    cam = smoke.scenario.camera
    capture = frames["t_capture_s"]
    latency = frames["t_delivered_s"] - capture
    # Busy 1/14 s per frame (processing starts are that far apart), then it takes
    # the newest 30 fps frame (which waited less than a frame period).
    start = frames["t_delivered_s"] - est.delay_s
    assert np.all(np.diff(start) >= 1.0 / est.rate_hz - 1.0 / 240 - 1e-9)
    assert np.all(np.diff(capture) <= 1.0 / est.rate_hz + 1.0 / cam.rate_hz + 1e-9)
    rate = (len(start) - 1) / (start[-1] - start[0])
    assert 13.0 < rate <= est.rate_hz + 1e-9
    assert np.all(latency >= est.delay_s - 1e-9)
    assert np.all(latency <= est.delay_s + 1.0 / cam.rate_hz + 1.0 / 240 + 1e-9)
    # Frames are captured on the camera's clock.
    assert np.allclose(np.round(capture * cam.rate_hz), capture * cam.rate_hz, atol=1e-6)
    # The log's estimate is the newest delivered, never one captured in the future.
    log = smoke.log
    ok = ~np.isnan(log["est_t_s"])
    assert np.all(log["est_t_s"][ok] <= log["t_s"][ok] - est.delay_s + 1e-9)


def test_same_seed_same_log_other_seed_other_log() -> None:
    short = dataclasses.replace(load_scenario("smoke"), duration_s=2.0)
    a, b = run_scenario(short, seed=3), run_scenario(short, seed=3)
    assert len(a.log) == 2.0 * 20 + 1
    assert a.log.equals(b.log) and a.frames.equals(b.frames)
    c = run_scenario(short, seed=4)
    assert not a.log.equals(c.log)


# --------------------------------------------------------------------------- outputs and CLI

METRIC_KEYS = ("scenario", "seed", "landed_on_platform", "touchdown_error_m",
               "touchdown_yaw_error_rad", "follow_rms_error_m", "follow_max_error_m",
               "detection_fraction", "longest_loss_s", "time_to_land_s", "sim_time_s",
               "wall_time_s", "realtime_factor")


def test_outputs_hold_the_metrics_the_log_and_the_figure(smoke: SimResult,
                                                         tmp_path: Path) -> None:
    files = write_outputs(smoke, tmp_path)
    for name in ("metrics.json", "log.csv", "frames.csv", "events.jsonl", "figure.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert set(files) == {"metrics", "log", "frames", "events", "figure"}
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    for key in METRIC_KEYS:
        assert key in metrics
    assert metrics["scenario"] == "smoke" and metrics["landed_on_platform"] is True
    assert metrics["follow_rms_error_m"] is None
    with (tmp_path / "log.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == LOG_COLUMNS
    assert len(rows) == len(smoke.log)
    assert rows[-1]["state"] == "landed"
    assert float(rows[10]["true_z_m"]) == pytest.approx(smoke.log["true_z_m"][10], abs=1e-8)
    assert rows[0]["est_x_m"] == ""  # no estimate yet: an empty cell
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert any(e["source"] == "timeline" and "land" in e["text"] for e in events)


def test_camera_video_draws_the_detections(tmp_path: Path) -> None:
    frames: list[FrameRecord] = []
    short = dataclasses.replace(load_scenario("smoke"), duration_s=1.0)
    run_scenario(short, on_frame=frames.append)
    assert len(frames) >= 12
    record = frames[-1]
    assert record.result is not None and record.result.estimate is not None
    image = annotate_frame(record, scale=1.0)
    assert image.shape == (*record.image.shape, 3)
    # Green marker outlines are drawn where the markers were found.
    corners = record.result.detections.markers[0].corners_px
    x, y = (round(v) for v in corners[0])
    patch = image[y - 1:y + 2, x - 1:x + 2].reshape(-1, 3)
    assert np.any((patch[:, 1] > 200) & (patch[:, 0] < 80) & (patch[:, 2] < 80))
    video = CameraVideo(tmp_path / "camera.mp4", every=2)
    for r in frames:
        video(r)
    path = video.close()
    assert path is not None and path.stat().st_size > 1000
    assert video.frames_written == math.ceil(len(frames) / 2)


def test_perch_sim_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["sim", "--list"]) == 0
    listed = capsys.readouterr().out
    for name in SHIPPED:
        assert name in listed
    assert cli_main(["sim", "--scenario", "nope"]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().err
    out = tmp_path / "run"
    assert cli_main(["sim", "--scenario", "smoke", "--seed", "1", "--out", str(out),
                     "--no-video", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "outcome            : landed on the platform (" in printed
    assert "goal               : land: met" in printed and "touchdown error" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["seed"] == 1 and metrics["landed_on_platform"] is True
    assert not (out / "camera.mp4").exists()


def test_the_plain_float_poses_match_scipy_and_the_transform_chain() -> None:
    """Multirotor.T_w_b, Robot.T_w_p and World.uav_in_pattern (plain floats, computed for
    every frame and log row) against SciPy and ``inv(T_w_p) @ T_w_s``."""
    from scipy.spatial.transform import Rotation

    from perch.geometry import (
        invert_transform,
        pattern_yaw_from_robot_heading,
        relative_pose_from_transform,
        transform_from,
    )
    from perch.sim.multirotor import T_w_b_from_attitude

    cfg = MultirotorConfig.default()
    robot = Robot(RobotConfig(), cfg.dt_s, segments_from_dicts(
        [{"type": "circle", "speed_m_s": 1.0, "radius_m": 3.0, "laps": 1}]), heading_rad=2.0)
    world = World(cfg, robot, Wind(WindConfig(), cfg.dt_s, np.random.default_rng(0)),
                  np.random.default_rng(1))
    world.vehicle.takeoff(2.0)
    for n in range(1200):
        if n % 24 == 0:
            world.vehicle.command_velocity(VelocitySetpoint(world.t_s, 1.5, -0.5, 0.2, 0.4))
        world.step()
        if n % 100 == 0:
            s = world.vehicle.state
            R_w_b = Rotation.from_euler("ZYX", [s.yaw_rad, s.pitch_rad, s.roll_rad]).as_matrix()
            assert np.allclose(world.vehicle.T_w_b(), transform_from(R_w_b, s.position_w),
                               rtol=0.0, atol=1e-12)
            assert np.array_equal(world.vehicle.T_w_b(), T_w_b_from_attitude(
                s.yaw_rad, s.pitch_rad, s.roll_rad, s.position_w))
            R_w_p = Rotation.from_euler(
                "z", pattern_yaw_from_robot_heading(world.robot.heading_rad)).as_matrix()
            T_w_p = transform_from(R_w_p, world.robot.pattern_origin_w())
            assert np.allclose(world.robot.T_w_p(), T_w_p, rtol=0.0, atol=1e-12)
            a = world.uav_in_pattern()
            b = relative_pose_from_transform(invert_transform(T_w_p) @ world.T_w_s())
            assert (a.x_m, a.y_m, a.z_m) == pytest.approx((b.x_m, b.y_m, b.z_m), abs=1e-12)
            assert math.remainder(a.yaw_rad - b.yaw_rad, 2 * math.pi) == pytest.approx(0.0,
                                                                                      abs=1e-12)


def test_lighting_darkens_the_frames_and_the_uav_still_lands() -> None:
    """camera.exposure_gain/offset reach the renderer (lighting, for campaigns)."""
    base = load_scenario("smoke")
    means: dict[str, list[float]] = {"normal": [], "dim": []}
    dim = dataclasses.replace(base, camera=dataclasses.replace(
        base.camera, exposure_gain=0.55, exposure_offset=-10.0))
    for name, scenario in (("normal", base), ("dim", dim)):
        result = run_scenario(scenario, on_frame=lambda f, n=name: means[n].append(
            float(f.image.mean())))
        assert result.metrics["landed_on_platform"] is True
    assert np.mean(means["dim"]) < 0.7 * np.mean(means["normal"])
