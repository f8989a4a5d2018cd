"""SetpointGenerator: signs and frames in closed loop, integral action, loss, replan, latency."""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np
import pytest

from perch.control import (
    ControlConfig,
    ControlConfigError,
    GeneratorStatus,
    SetpointGenerator,
    load_control_config,
)
from perch.geometry import (
    invert_transform,
    relative_pose_from_transform,
    transform_from_relative_pose,
    wrap_angle,
)
from perch.messages import PoseEstimate, RelativePose, VelocitySetpoint

P_A = RelativePose(0.0, 0.0, 1.5, 0.0)
P_F = RelativePose(0.0, 0.5, 3.0, math.pi / 2)


def make_estimate(t_s: float, T_w_s: np.ndarray, T_w_p: np.ndarray) -> PoseEstimate:
    """A perfect estimate from world poses of the (level) UAV frame s and the pattern p."""
    T_p_s = invert_transform(T_w_p) @ T_w_s
    return PoseEstimate(
        t_s=t_s,
        pattern_in_stabilized=relative_pose_from_transform(invert_transform(T_p_s)),
        uav_in_pattern=relative_pose_from_transform(T_p_s),
        method="simulated", marker_ids=(946,), marker_areas_px=(1000.0,),
        reprojection_error_px=0.0,
    )


@dataclass
class World:
    """A level UAV driven by velocity set-points in s, and a pattern moving in the world w."""

    uav_w: np.ndarray        # (x, y, z, yaw) of s in w
    pattern_w: np.ndarray    # (x, y, z, yaw) of p in w
    pattern_v_p: np.ndarray  # pattern velocity in its own axes (x, y) m/s, and yaw rate rad/s
    t_s: float = 0.0

    def T_w_s(self) -> np.ndarray:
        return transform_from_relative_pose(RelativePose(*self.uav_w))

    def T_w_p(self) -> np.ndarray:
        return transform_from_relative_pose(RelativePose(*self.pattern_w))

    def uav_in_pattern(self) -> RelativePose:
        return relative_pose_from_transform(invert_transform(self.T_w_p()) @ self.T_w_s())

    def step(self, v_s: np.ndarray, dt: float, substeps: int = 5) -> None:
        h = dt / substeps
        vp = self.pattern_v_p
        for _ in range(substeps):
            c, s = math.cos(self.uav_w[3]), math.sin(self.uav_w[3])
            self.uav_w += h * np.array([c * v_s[0] - s * v_s[1], s * v_s[0] + c * v_s[1],
                                        v_s[2], v_s[3]])
            c, s = math.cos(self.pattern_w[3]), math.sin(self.pattern_w[3])
            self.pattern_w += h * np.array([c * vp[0] - s * vp[1], s * vp[0] + c * vp[1], 0.0,
                                            vp[2]])
        self.t_s += dt


def run(gen: SetpointGenerator, world: World, target: RelativePose, duration_s: float, *,
        latency_s: float = 0.0, detector_hz: float | None = None, plant_delay_steps: int = 0,
        report: bool = False, commands: dict[float, RelativePose] | None = None):
    """Closed loop at the generator's dt_s; returns outputs and true T_p_s per step.

    The detector captures an image every 1/detector_hz s (default: every step) and
    its estimate reaches the generator latency_s later; set-points reach the
    vehicle plant_delay_steps steps late; with ``report`` the vehicle's actual
    velocity is fed back to the generator.
    """
    dt = gen.config.dt_s
    gen.command(target)
    pending: deque[tuple[float, PoseEstimate]] = deque()
    pipe: deque[np.ndarray] = deque([np.zeros(4)] * plant_delay_steps)
    period = dt if detector_hz is None else 1.0 / detector_hz
    t0 = world.t_s
    next_capture, outputs, truth = t0, [], []
    commands = {t0 + tc: sp for tc, sp in (commands or {}).items()}
    for _ in range(round(duration_s / dt)):
        t = world.t_s
        for t_cmd in [tc for tc in commands if tc <= t + 1e-9]:
            gen.command(commands.pop(t_cmd))
        while next_capture <= t + 1e-9:
            pending.append((next_capture + latency_s,
                            make_estimate(next_capture, world.T_w_s(), world.T_w_p())))
            next_capture += period
        estimate = None
        while pending and pending[0][0] <= t + 1e-9:
            estimate = pending.popleft()[1]
        out = gen.update(t, estimate)
        outputs.append(out)
        truth.append(world.uav_in_pattern())
        sp = out.setpoint
        v = np.zeros(4) if sp is None else np.array([sp.vx_m_s, sp.vy_m_s, sp.vz_m_s,
                                                     sp.wz_rad_s])
        pipe.append(v)
        applied = pipe.popleft()
        if report:
            gen.report_velocity(VelocitySetpoint(t, *applied))
        world.step(applied, dt)
    return outputs, truth


def pose_error(a: RelativePose, b: RelativePose) -> np.ndarray:
    return np.array([a.x_m - b.x_m, a.y_m - b.y_m, a.z_m - b.z_m,
                     float(wrap_angle(a.yaw_rad - b.yaw_rad))])


def static_world(uav_in_pattern: RelativePose, pattern_yaw_w: float = 2.0) -> World:
    T_w_p = transform_from_relative_pose(RelativePose(1.0, -2.0, 0.3, pattern_yaw_w))
    T_w_s = T_w_p @ transform_from_relative_pose(uav_in_pattern)
    s = relative_pose_from_transform(T_w_s)
    return World(uav_w=np.array([s.x_m, s.y_m, s.z_m, s.yaw_rad]),
                 pattern_w=np.array([1.0, -2.0, 0.3, pattern_yaw_w]),
                 pattern_v_p=np.zeros(3))


# ---- signs ----------------------------------------------------------------------

def test_positive_error_along_s_axis_gives_positive_speed_along_it():
    gen = SetpointGenerator()
    # UAV at p_a, pattern rotated: s's yaw in p is +pi/2, so s-x = p-y and s-y = -p-x.
    here = RelativePose(0.0, 0.0, 1.5, math.pi / 2)
    world = static_world(here)
    est = make_estimate(0.0, world.T_w_s(), world.T_w_p())
    assert est.pattern_in_stabilized.z_m < 0  # flying above the pattern
    gen.command(RelativePose(1.0, 0.0, 1.0, math.pi / 2 + 0.3))  # +x in p, down, turn left
    gen.update(0.0, est)
    gen.report_velocity(VelocitySetpoint.zero(0.0))  # the UAV stays where it is
    out = gen.update(1.0, replace(est, t_s=1.0))  # 1 s into the trajectory
    assert out.status is GeneratorStatus.TRACKING
    assert out.setpoint is not None and out.error_s is not None
    sp, e = out.setpoint, out.error_s
    # +x in p is -y in s: move right; descend; turn CCW.
    assert sp.vy_m_s < 0 and abs(sp.vx_m_s) < 1e-9
    assert sp.vz_m_s < 0 and sp.wz_rad_s > 0
    # The UAV has not moved, so the error has the sign of the set-point on every axis.
    assert e.y_m < 0 and e.z_m < 0 and e.yaw_rad > 0
    assert abs(e.x_m) < 1e-9


@pytest.mark.parametrize("pattern_yaw_w", [0.0, 2.0, -2.8])
def test_closed_loop_reaches_commanded_relative_pose(pattern_yaw_w):
    gen = SetpointGenerator()
    world = static_world(RelativePose(0.4, -0.3, 3.5, -0.7), pattern_yaw_w)
    outputs, truth = run(gen, world, P_F, 25.0, latency_s=0.1, detector_hz=14.0,
                         plant_delay_steps=2)
    assert outputs[-1].status is GeneratorStatus.HOLDING
    assert np.abs(pose_error(truth[-1], P_F)) == pytest.approx(np.zeros(4), abs=0.01)
    # Then p_a, as in the paper's sequence.
    outputs, truth = run(gen, world, P_A, 1.0)  # same generator: replan mid-flight is fine
    gen.reset()
    outputs, truth = run(gen, world, P_A, 25.0, latency_s=0.1, detector_hz=14.0,
                         plant_delay_steps=2)
    assert np.abs(pose_error(truth[-1], P_A)) == pytest.approx(np.zeros(4), abs=0.01)


# ---- integral action against a moving target --------------------------------------

def _follow_error(ki_scale: float) -> np.ndarray:
    # The PI alone (no target-motion feed-forward, tests/test_target_feedforward.py).
    cfg = ControlConfig(target_feedforward=False)
    cfg = replace(cfg, **{a: replace(getattr(cfg, a), ki_per_s2=getattr(cfg, a).ki_per_s2
                                     * ki_scale) for a in ("x", "y", "z", "yaw")})
    gen = SetpointGenerator(cfg)
    world = static_world(P_F)
    world.pattern_v_p = np.array([0.0, 0.3, 0.0])  # the robot drives forward at 0.3 m/s
    _, truth = run(gen, world, P_F, 70.0, latency_s=0.1, detector_hz=14.0, plant_delay_steps=2)
    return np.array([pose_error(p, P_F) for p in truth])


def test_integral_action_follows_a_moving_target_and_p_alone_does_not():
    with_i = _follow_error(1.0)
    without_i = _follow_error(0.0)
    assert np.max(np.linalg.norm(with_i[-200:, :3], axis=1)) < 0.02
    # P alone lags by speed / kp = 0.3 / 0.4 = 0.75 m behind the robot (along p-y),
    # a little more as latency compensation (with no integral) misses the robot's motion.
    assert -0.85 < without_i[-1, 1] < -0.7
    assert np.ptp(without_i[-200:, 1]) < 0.01  # and it stays there


# ---- lifecycle: idle, loss, reset policy ----------------------------------------------

def test_idle_and_no_estimate_are_reported_not_extrapolated():
    gen = SetpointGenerator()
    world = static_world(P_A)
    est = make_estimate(0.0, world.T_w_s(), world.T_w_p())
    out = gen.update(0.0, est)
    assert out.status is GeneratorStatus.IDLE and out.setpoint is None
    gen.command(P_F)
    out = gen.update(0.05)
    assert out.status is GeneratorStatus.TRACKING and out.estimate_age_s == pytest.approx(0.05)
    # Markers lost: past the timeout the generator says so and sends nothing.
    gen.update(0.4)
    c_before = gen.integral_p
    out = gen.update(0.6)
    assert out.status is GeneratorStatus.NO_ESTIMATE and out.setpoint is None
    assert out.estimate_age_s == pytest.approx(0.6)
    gen.update(3.0)
    assert np.array_equal(gen.integral_p, c_before)  # frozen while lost
    # Markers back: the set-point is replanned from where the UAV is, now.
    out = gen.update(3.05, make_estimate(3.0, world.T_w_s(), world.T_w_p()))
    assert out.status is GeneratorStatus.TRACKING
    assert gen.trajectory is not None and gen.trajectory.t0_s == pytest.approx(3.05)
    fresh = SetpointGenerator()
    fresh.command(P_A)
    assert fresh.update(0.0).status is GeneratorStatus.NO_ESTIMATE


def test_integrators_kept_on_new_setpoint_and_zeroed_on_reset():
    gen = SetpointGenerator(ControlConfig(target_feedforward=False))  # the integral learns
    world = static_world(P_F)
    world.pattern_v_p = np.array([0.0, 0.3, 0.0])
    run(gen, world, P_F, 20.0)
    c = gen.integral_p
    assert np.linalg.norm(c) > 0.1  # it has learned the robot's motion
    gen.command(P_A)
    gen.update(20.0, make_estimate(20.0, world.T_w_s(), world.T_w_p()))
    assert gen.integral_p == pytest.approx(c, rel=0.05)
    gen.reset()
    assert np.array_equal(gen.integral_p, np.zeros(4))
    assert gen.target is None
    assert gen.update(20.05).status is GeneratorStatus.IDLE


def test_gain_override_is_used_kept_continuous_and_restored():
    cfg = ControlConfig(target_feedforward=False, latency_compensation=False)  # PI alone
    gen = SetpointGenerator(cfg)
    world = static_world(P_A)
    gen.command(P_A)
    gen.update(0.5, make_estimate(0.5, world.T_w_s(), world.T_w_p()))  # planned: no move
    world.uav_w[0] += 0.1  # then pushed 0.1 m off
    t = 1.0
    v_table2 = gen.update(t, make_estimate(t, world.T_w_s(), world.T_w_p())).setpoint
    kp = cfg.axis_array("kp_per_s")
    kp[:2] = 1.0
    gen.set_gains(kp, cfg.axis_array("ki_per_s2"))
    assert np.array_equal(gen.gains[0], kp)
    t += cfg.dt_s
    v_stiff = gen.update(t, make_estimate(t, world.T_w_s(), world.T_w_p())).setpoint
    # the set-point is ~kp times the error: 0.04 m/s with Table 2, 0.1 m/s stiffer
    assert math.hypot(v_table2.vx_m_s, v_table2.vy_m_s) == pytest.approx(0.04, abs=0.01)
    assert math.hypot(v_stiff.vx_m_s, v_stiff.vy_m_s) == pytest.approx(0.10, abs=0.01)
    gen.set_gains()
    assert np.array_equal(gen.gains[0], cfg.axis_array("kp_per_s"))
    gen.set_gains(kp)
    gen.reset()  # reset restores the config's gains too
    assert np.array_equal(gen.gains[0], cfg.axis_array("kp_per_s"))
    with pytest.raises(ValueError, match="kp"):
        gen.set_gains(-kp)


def _gust_on_a_lagged_vehicle(kp: float, ki: float, kd: float) -> np.ndarray:
    """|xy error| per step of a UAV held at p_a whose velocity follows the set-point with a
    0.5 s lag (ArduPilot's guided shaping) and that a gust pushes at 0.3 m/s for 2 s; the
    detector at 14 Hz, 70 ms late; the vehicle reports what it really does."""
    cfg = ControlConfig(target_feedforward=False)
    gen = SetpointGenerator(cfg)
    kp4, ki4 = cfg.axis_array("kp_per_s"), cfg.axis_array("ki_per_s2")
    kp4[:2], ki4[:2] = kp, ki
    gen.set_gains(kp4, ki4, [kd, kd, 0.0, 0.0])
    world = static_world(P_A, pattern_yaw_w=0.7)
    gen.command(P_A)
    dt, tau = cfg.dt_s, 0.5
    v = np.zeros(4)
    pending: deque[tuple[float, PoseEstimate]] = deque()
    next_capture, errors = 0.0, []
    for _ in range(round(8.0 / dt)):
        t = world.t_s
        while next_capture <= t + 1e-9:
            pending.append((next_capture + 0.07,
                            make_estimate(next_capture, world.T_w_s(), world.T_w_p())))
            next_capture += 1.0 / 14.0
        estimate = None
        while pending and pending[0][0] <= t + 1e-9:
            estimate = pending.popleft()[1]
        sp = gen.update(t, estimate).setpoint  # None until the first estimate arrives
        wanted = np.zeros(4) if sp is None else np.array([sp.vx_m_s, sp.vy_m_s, sp.vz_m_s,
                                                          sp.wz_rad_s])
        v += (wanted - v) * dt / tau
        moved = v + (np.array([0.3, 0.0, 0.0, 0.0]) if 1.0 <= t < 3.0 else 0.0)
        gen.report_velocity(VelocitySetpoint(t, *moved))
        world.step(moved, dt)
        u = world.uav_in_pattern()
        errors.append(math.hypot(u.x_m, u.y_m))
    return np.array(errors)


def test_damping_holds_a_lagged_vehicle_closer_in_a_gust():
    # the landing's stiffer gains: damping on the measured velocity takes a quarter off the
    # gust's peak and off the error's RMS (a wrong sign would make both worse)
    plain = _gust_on_a_lagged_vehicle(1.5, 0.8, 0.0)
    damped = _gust_on_a_lagged_vehicle(1.5, 0.8, 0.3)
    assert 0.20 < plain.max() < 0.25  # the physics of the model (0.23 m)
    assert damped.max() < 0.8 * plain.max()
    assert np.sqrt(np.mean(damped ** 2)) < 0.9 * np.sqrt(np.mean(plain ** 2))
    assert damped[-20:].max() < 0.1  # and it comes back


def test_damping_acts_on_the_velocity_relative_to_the_robot():
    # a UAV moving with the robot is not damped: the term is kd (v_d - (u - v_t))
    cfg = ControlConfig(latency_compensation=False)
    world = static_world(P_A)
    world.pattern_v_p = np.array([0.8, 0.0, 0.0])
    outs = {}
    for kd in (0.0, 0.5):
        gen = SetpointGenerator(cfg)
        gen.set_gains(damping=[kd, kd, 0.0, 0.0])
        assert np.array_equal(gen.damping, [kd, kd, 0.0, 0.0])
        w = World(world.uav_w.copy(), world.pattern_w.copy(), world.pattern_v_p.copy())
        out, _ = run(gen, w, P_A, 6.0, report=True)  # the vehicle reports what it does
        outs[kd] = out[-1]
    plain, damped = outs[0.0], outs[0.5]
    assert plain.feedforward_s is not None and math.hypot(
        plain.feedforward_s.vx_m_s, plain.feedforward_s.vy_m_s) == pytest.approx(0.8, abs=0.05)
    # riding along with the robot, both send the robot's velocity
    assert damped.setpoint.vx_m_s == pytest.approx(plain.setpoint.vx_m_s, abs=0.02)
    assert damped.setpoint.vy_m_s == pytest.approx(plain.setpoint.vy_m_s, abs=0.02)
    # and a vehicle drifting 0.2 m/s relative to it is pushed back by kd x 0.2
    gen = SetpointGenerator(ControlConfig(target_feedforward=False, latency_compensation=False))
    gen.set_gains(damping=[0.5, 0.5, 0.0, 0.0])
    still = static_world(P_A, pattern_yaw_w=0.0)
    gen.command(P_A)
    gen.update(0.0, make_estimate(0.0, still.T_w_s(), still.T_w_p()))
    gen.report_velocity(VelocitySetpoint(0.05, 0.2, 0.0, 0.0, 0.0))
    sp = gen.update(0.05).setpoint
    assert sp.vx_m_s == pytest.approx(-0.1, abs=1e-6) and sp.vy_m_s == pytest.approx(0.0, abs=1e-9)
    # a report older than estimate_timeout_s is not damped on (the link stopped them)
    gen.update(0.4, make_estimate(0.4, still.T_w_s(), still.T_w_p()))
    sp = gen.update(0.4 + gen.config.estimate_timeout_s).setpoint
    assert sp.vx_m_s == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="damping"):
        gen.set_gains(damping=[-0.1, 0.0, 0.0, 0.0])


def test_bad_times_refused():
    gen = SetpointGenerator()
    world = static_world(P_A)
    gen.command(P_F)
    gen.update(1.0, make_estimate(1.0, world.T_w_s(), world.T_w_p()))
    with pytest.raises(ValueError, match="increase"):
        gen.update(1.0)
    with pytest.raises(ValueError, match="clocks"):
        gen.update(1.05, make_estimate(2.0, world.T_w_s(), world.T_w_p()))
    with pytest.raises(ValueError, match="finite"):
        gen.update(math.nan)


# ---- replanning ----------------------------------------------------------------------

def test_replanning_mid_trajectory_keeps_speed_within_one_step_of_acceleration():
    cfg = ControlConfig()
    gen = SetpointGenerator(cfg)
    world = static_world(RelativePose(0.0, 0.0, 3.5, 0.3))
    commands = {3.0: RelativePose(-2.0, 1.0, 1.5, -0.5), 5.5: RelativePose(2.0, 2.0, 2.5, 1.0)}
    outputs, _ = run(gen, world, RelativePose(2.0, -1.0, 2.0, 0.3), 20.0, commands=commands)
    v_p = []
    for out in outputs:  # the set-point in pattern axes (s turns in p while yawing)
        sp, yaw = out.setpoint, out.estimated.yaw_rad
        c, s = math.cos(yaw), math.sin(yaw)
        v_p.append([c * sp.vx_m_s - s * sp.vy_m_s, s * sp.vx_m_s + c * sp.vy_m_s,
                    sp.vz_m_s, sp.wz_rad_s])
    jumps = np.max(np.abs(np.diff(np.array(v_p), axis=0)), axis=0)
    # Feed-forward changes by at most max_accel * dt_s; the 5 % is what feedback on
    # the ~1 cm tracking error adds. Restarting from rest would jump by ~0.16 m/s.
    assert np.all(jumps <= cfg.max_accel * cfg.dt_s * 1.05)
    assert outputs[-1].status is GeneratorStatus.HOLDING


# ---- latency compensation ----------------------------------------------------------

def test_latency_compensation_brings_estimate_up_to_date():
    world = static_world(P_F)
    v_s = np.array([0.5, -0.2, 0.1, 0.4])  # a helix, turning
    captured = make_estimate(0.0, world.T_w_s(), world.T_w_p())
    for compensate in (True, False):
        gen = SetpointGenerator(replace(ControlConfig(), latency_compensation=compensate))
        gen.command(P_F)
        w = static_world(P_F)
        for k in range(4):  # the vehicle reports its velocity every 50 ms
            gen.report_velocity(VelocitySetpoint(k * 0.05, *v_s))
            w.step(v_s, 0.05, substeps=500)
        out = gen.update(0.2, captured)  # an image 200 ms old
        err = pose_error(out.estimated, w.uav_in_pattern())
        if compensate:
            assert np.abs(err) == pytest.approx(np.zeros(4), abs=1e-5)
        else:
            assert out.estimated == captured.uav_in_pattern
            assert np.max(np.abs(err)) > 0.05


def _tracking_rms(compensate: bool) -> float:
    """RMS distance (m) between the true T_p_s and the trajectory's desired one, a 4 m move."""
    gen = SetpointGenerator(replace(ControlConfig(), latency_compensation=compensate))
    world = static_world(RelativePose(-2.0, 1.5, 3.5, 0.5))
    outputs, truth = run(gen, world, P_F, 20.0, latency_s=0.25, detector_hz=14.0,
                         plant_delay_steps=2, report=True)
    err = np.array([pose_error(p, o.desired) for o, p in zip(outputs, truth, strict=True)
                    if o.desired is not None])
    return float(np.sqrt(np.mean(np.sum(err[:, :3] ** 2, axis=1))))


def test_latency_compensation_reduces_tracking_error_during_a_move():
    # Measured: 0.037 m with compensation, 0.137 m without (250 ms latency, 14 Hz).
    assert _tracking_rms(True) < 0.5 * _tracking_rms(False)


# ---- configuration --------------------------------------------------------------

def test_table2_defaults_and_gain_conversion():
    cfg = ControlConfig()
    assert cfg.max_speed == pytest.approx([0.8, 0.8, 0.35, 0.5])
    assert cfg.max_accel == pytest.approx([0.4, 0.4, 0.17, 0.25])
    assert cfg.axis_array("kp_per_s") == pytest.approx([0.4, 0.4, 0.4, 0.5])
    assert cfg.axis_array("ki_per_s2") == pytest.approx([0.14, 0.14, 0.14, 0.28])


@pytest.mark.parametrize("data, field", [
    ({"x": {"max_speed": 0.0}}, "x.max_speed"),
    ({"yaw": {"max_accel": -1.0}}, "yaw.max_accel"),
    ({"z": {"max_accel": float("nan")}}, "z.max_accel"),
    ({"y": {"kp_per_s": -0.1}}, "y.kp_per_s"),
    ({"dt_s": 0.0}, "dt_s"),
    ({"x": {"max_setpoint": 0.5}}, "x.max_setpoint"),
    ({"latency_compensation": "yes"}, "latency_compensation"),
    ({"speed": 1.0}, "speed"),
    ({"x": {"vmax": 1.0}}, "x.vmax"),
])
def test_impossible_or_unknown_parameters_refused_with_field_named(data, field):
    with pytest.raises(ControlConfigError, match=field.replace(".", r"\.")):
        ControlConfig.from_dict(data)


def test_config_files_yaml_toml_json(tmp_path):
    (tmp_path / "c.yaml").write_text("dt_s: 0.02\nx: {max_speed: 1.2}\n")
    (tmp_path / "c.toml").write_text("dt_s = 0.02\n[x]\nmax_speed = 1.2\n")
    (tmp_path / "c.json").write_text(json.dumps({"dt_s": 0.02, "x": {"max_speed": 1.2}}))
    for name in ("c.yaml", "c.toml", "c.json"):
        cfg = load_control_config(tmp_path / name)
        assert cfg.dt_s == 0.02 and cfg.x.max_speed == 1.2 and cfg.y.max_speed == 0.8
    (tmp_path / "bad.yaml").write_text("z: {max_speed: .nan}\n")
    with pytest.raises(ControlConfigError, match=r"bad\.yaml.*z\.max_speed"):
        load_control_config(tmp_path / "bad.yaml")
    (tmp_path / "c.ini").write_text("")
    with pytest.raises(ControlConfigError, match="format"):
        load_control_config(tmp_path / "c.ini")
    assert ControlConfig.from_dict(ControlConfig().to_dict()) == ControlConfig()


def _integral_gain_over(spacing_s: float) -> float:
    """x integral gained in 1 s of holding a constant 0.1 m error, updates every spacing_s."""
    gen = SetpointGenerator(ControlConfig(target_feedforward=False))
    world = static_world(RelativePose(0.1, 0.0, 1.5, 0.0))  # the UAV stays here
    gen.command(RelativePose(0.0, 0.0, 1.5, 0.0))  # already at its height and yaw
    t = 0.0
    for _ in range(40):  # 2 s at 20 Hz: the 0.1 m trajectory is over, the error is constant
        gen.update(t, make_estimate(t, world.T_w_s(), world.T_w_p()))
        t = round(t + 0.05, 9)
    c0 = gen.integral_p[0]
    for k in range(1, round(1.0 / spacing_s) + 1):
        tk = t - 0.05 + k * spacing_s
        out = gen.update(tk, make_estimate(tk, world.T_w_s(), world.T_w_p()))
        assert out.status is GeneratorStatus.HOLDING
    return float(gen.integral_p[0] - c0)


def test_integral_uses_the_measured_update_spacing():
    # A loop that overruns (updates every 0.10 s with dt_s 0.05 s) integrates what elapsed.
    nominal = _integral_gain_over(0.05)
    assert nominal == pytest.approx(-0.1 * 1.0, rel=1e-6)  # error x = 0 - 0.1 m, for 1 s
    assert _integral_gain_over(0.10) == pytest.approx(nominal, rel=1e-6)
