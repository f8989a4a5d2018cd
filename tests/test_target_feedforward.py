"""Target-motion feed-forward: the estimator of the pattern's motion, and closed loop with it."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from perch.control import (
    ControlConfig,
    ControlConfigError,
    DiscretePI,
    GeneratorStatus,
    SetpointGenerator,
    TargetConfig,
    TargetEstimator,
    TargetMotion,
    carried_velocity_s,
    load_control_config,
)
from perch.geometry import (
    invert_transform,
    relative_pose_from_transform,
    transform_from_relative_pose,
    wrap_angle,
)
from perch.messages import PoseEstimate, RelativePose, VelocitySetpoint
from perch.mission.config import MissionConfig

P_F = RelativePose(0.0, 0.5, 3.0, math.pi / 2)  # the paper's follow set-point


def _T(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    return transform_from_relative_pose(RelativePose(x, y, z, float(wrap_angle(yaw))))


@dataclass
class Robot:
    """The pattern on a ground robot: forward = pattern +y; speed ramps up at ``accel``."""

    speed_m_s: float
    radius_m: float = math.inf  # inf: straight; > 0: CCW circle
    start_s: float = 2.0
    accel_m_s2: float = 0.5
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.3  # heading of the pattern's x axis in w

    def speed(self, t: float) -> float:
        return min(max(t - self.start_s, 0.0) * self.accel_m_s2, self.speed_m_s)

    def rate(self, t: float) -> float:
        return 0.0 if math.isinf(self.radius_m) else self.speed(t) / self.radius_m

    def step(self, t: float, h: float) -> None:
        v, w = self.speed(t), self.rate(t)
        fwd = self.yaw + math.pi / 2  # pattern +y in w
        self.x += h * v * math.cos(fwd)
        self.y += h * v * math.sin(fwd)
        self.yaw += h * w

    def T_w_p(self) -> np.ndarray:
        return _T(self.x, self.y, self.yaw)


@dataclass
class Uav:
    """A level UAV: its velocity (in w) and yaw rate follow the set-point with a first-order lag."""

    x: float
    y: float
    z: float
    yaw: float
    tau_s: float = 0.5  # ArduPilot guided velocity shaping, as target.lead_s
    v_w: np.ndarray = field(default_factory=lambda: np.zeros(3))
    wz: float = 0.0

    def step(self, cmd_s: np.ndarray, h: float) -> None:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        cmd_w = np.array([c * cmd_s[0] - s * cmd_s[1], s * cmd_s[0] + c * cmd_s[1], cmd_s[2]])
        k = 1.0 - math.exp(-h / self.tau_s)
        self.v_w += k * (cmd_w - self.v_w)
        self.wz += k * (cmd_s[3] - self.wz)
        self.x, self.y, self.z = self.x + h * self.v_w[0], self.y + h * self.v_w[1], \
            self.z + h * self.v_w[2]
        self.yaw += h * self.wz

    def T_w_s(self) -> np.ndarray:
        return _T(self.x, self.y, self.yaw, self.z)

    def velocity_s(self, t: float) -> VelocitySetpoint:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        v = self.v_w
        return VelocitySetpoint(t, c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2], self.wz)


def noisy_estimate(t: float, T_w_s: np.ndarray, T_w_p: np.ndarray, rng: np.random.Generator,
                   sigma_m: float, sigma_rad: float) -> PoseEstimate:
    """The estimator's output for an image captured at ``t``: T_s_p with noise."""
    T_s_p = invert_transform(T_w_s) @ T_w_p
    n = rng.normal(0.0, [sigma_m, sigma_m, sigma_m, sigma_rad])
    T_s_p = T_s_p @ _T(n[0], n[1], n[3], n[2])
    return PoseEstimate(
        t_s=t, pattern_in_stabilized=relative_pose_from_transform(T_s_p),
        uav_in_pattern=relative_pose_from_transform(invert_transform(T_s_p)),
        method="simulated", marker_ids=(946,), marker_areas_px=(1000.0,),
        reprojection_error_px=0.3)


@dataclass
class Run:
    err_xy_m: np.ndarray        # horizontal distance of the true T_p_s to the set-point, per step
    t_s: np.ndarray
    outputs: list
    robot_v_p: np.ndarray       # true (vx, vy, wz) of the pattern in p, per step
    generator: SetpointGenerator
    i_term_p: np.ndarray        # the integral term ki * c in pattern axes, per step, (n, 4)


def fly(robot: Robot, *, feedforward: bool, duration_s: float = 40.0, seed: int = 0,
        latency_s: float = 0.08, detector_hz: float = 14.0, sigma_m: float = 0.02,
        sigma_rad: float = 0.01, blackout: tuple[float, float] | None = None,
        config: ControlConfig | None = None) -> Run:
    """The UAV starts on p_f over the robot and follows it; Table 2 gains."""
    rng = np.random.default_rng(seed)
    cfg = replace(config or ControlConfig(), target_feedforward=feedforward)
    gen = SetpointGenerator(cfg)
    gen.command(P_F)
    s0 = relative_pose_from_transform(robot.T_w_p() @ transform_from_relative_pose(P_F))
    uav = Uav(s0.x_m, s0.y_m, s0.z_m, s0.yaw_rad)
    dt, sub = cfg.dt_s, 10
    pending: deque[tuple[float, PoseEstimate]] = deque()
    next_capture = 0.0
    errs, times, outputs, v_true, i_terms = [], [], [], [], []
    ki = cfg.axis_array("ki_per_s2")
    t = 0.0
    for _ in range(round(duration_s / dt)):
        while next_capture <= t + 1e-9:
            dark = blackout is not None and blackout[0] <= next_capture < blackout[1]
            if not dark:
                pending.append((next_capture + latency_s, noisy_estimate(
                    next_capture, uav.T_w_s(), robot.T_w_p(), rng, sigma_m, sigma_rad)))
            next_capture += 1.0 / detector_hz
        estimate = None
        while pending and pending[0][0] <= t + 1e-9:
            estimate = pending.popleft()[1]
        gen.report_velocity(uav.velocity_s(t))
        out = gen.update(t, estimate)
        outputs.append(out)
        i_terms.append(ki * gen.integral_p)
        truth = relative_pose_from_transform(invert_transform(robot.T_w_p()) @ uav.T_w_s())
        errs.append(math.hypot(truth.x_m - P_F.x_m, truth.y_m - P_F.y_m))
        times.append(t)
        v_true.append((0.0, robot.speed(t), robot.rate(t)))
        sp = out.setpoint
        cmd = np.zeros(4) if sp is None else np.array([sp.vx_m_s, sp.vy_m_s, sp.vz_m_s,
                                                       sp.wz_rad_s])
        for _ in range(sub):
            uav.step(cmd, dt / sub)
            robot.step(t, dt / sub)
            t += dt / sub
        t = round(t, 9)
    return Run(np.array(errs), np.array(times), outputs, np.array(v_true), gen,
               np.array(i_terms))


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x ** 2)))


# ---- closed loop ------------------------------------------------------------------------------

ROBOTS = {
    "straight 1 m/s": lambda: Robot(1.0),
    "circle 4 m, 0.5 m/s": lambda: Robot(0.5, radius_m=4.0),
    "circle 4 m, 1 m/s": lambda: Robot(1.0, radius_m=4.0),
}


@pytest.mark.parametrize("name", list(ROBOTS))
def test_feedforward_follows_a_moving_robot_far_better_than_the_pi_alone(name):
    with_ff = fly(ROBOTS[name](), feedforward=True)
    without = fly(ROBOTS[name](), feedforward=False)
    follow = with_ff.t_s >= 2.0  # from the robot's start
    rms_ff, rms_pi = rms(with_ff.err_xy_m[follow]), rms(without.err_xy_m[follow])
    assert all(o.status is not GeneratorStatus.NO_ESTIMATE
               for o in with_ff.outputs if o.t_s > 0.2)  # the first estimate is 80 ms late
    # Measured: 0.144 vs 0.561 m (straight), 0.080 vs 0.292 (0.5 m/s circle), 0.149 vs
    # 0.602 (1 m/s circle), most of it while the robot accelerates at 0.5 m/s^2.
    assert rms_ff < 0.2, (rms_ff, rms_pi)
    assert rms_ff < 0.35 * rms_pi, (rms_ff, rms_pi)
    # Once the robot cruises the UAV stays within a few centimetres.
    steady = with_ff.t_s >= 15.0
    assert rms(with_ff.err_xy_m[steady]) < 0.05
    assert np.max(with_ff.err_xy_m) < 0.5 * np.max(without.err_xy_m)  # 0.57 vs 1.70 m


def test_feedforward_is_switched_off_by_the_config():
    off = fly(Robot(1.0), feedforward=False, duration_s=10.0)
    assert all(o.feedforward_s is None or
               (o.feedforward_s.vx_m_s, o.feedforward_s.vy_m_s, o.feedforward_s.wz_rad_s)
               == (0.0, 0.0, 0.0) for o in off.outputs)
    assert off.outputs[-1].target_motion is not None  # still estimated, for the record
    on = fly(Robot(1.0), feedforward=True, duration_s=10.0)
    assert on.outputs[-1].feedforward_s is not None
    assert math.hypot(on.outputs[-1].feedforward_s.vx_m_s,
                      on.outputs[-1].feedforward_s.vy_m_s) == pytest.approx(1.0, abs=0.1)


def test_integral_does_not_fight_the_feedforward():
    ki = ControlConfig().axis_array("ki_per_s2")
    with_ff = fly(Robot(1.0, radius_m=4.0), feedforward=True)
    without = fly(Robot(1.0, radius_m=4.0), feedforward=False)
    # Without feed-forward the integral has to learn the robot's motion (~1 m/s)...
    i_pi = ki * without.generator.integral_p
    assert np.hypot(i_pi[0], i_pi[1]) > 0.5
    # ... with it, the motion is in the feed-forward and the integral holds next to nothing.
    i_ff = ki * with_ff.generator.integral_p
    assert np.hypot(i_ff[0], i_ff[1]) < 0.05 and abs(i_ff[3]) < 0.02
    last = with_ff.outputs[-1]
    assert math.hypot(last.feedforward_s.vx_m_s, last.feedforward_s.vy_m_s) \
        == pytest.approx(math.hypot(1.0, 0.25 * 0.5), abs=0.05)


# ---- the estimator ------------------------------------------------------------------------------

def _feed(est: TargetEstimator, robot: Robot, uav_v_s: np.ndarray, duration_s: float,
          rng: np.random.Generator, t0: float = 0.0, period_s: float = 1 / 14,
          sigma_m: float = 0.02, sigma_rad: float = 0.01,
          uav: Uav | None = None) -> tuple[list[TargetMotion], Uav]:
    """Feed estimates of a UAV flying its own constant velocity ``uav_v_s`` (s) above the robot."""
    uav = uav if uav is not None else Uav(robot.x + 0.5, robot.y - 1.0, 3.0, 1.0, tau_s=1e-3)
    motions: list[TargetMotion] = []
    t, h = t0, period_s / 20
    last_t: float | None = est.last_t_s
    uav_prev = uav.T_w_s()
    for _ in range(round(duration_s / period_s)):
        T_s_p = noisy_estimate(t, uav.T_w_s(), robot.T_w_p(), rng, sigma_m, sigma_rad)
        own = None
        if last_t is not None:  # the UAV's own motion since the last capture: constant here
            own = relative_pose_from_transform(invert_transform(uav_prev) @ uav.T_w_s())
        est.update(t, T_s_p.pattern_in_stabilized, own)
        last_t, uav_prev = t, uav.T_w_s()
        m = est.motion()
        assert m is not None
        motions.append(m)
        for _ in range(20):
            uav.step(uav_v_s, h)
            robot.step(t, h)
            t += h
    return motions, uav


@pytest.mark.parametrize("robot", [Robot(1.0, start_s=0.0, accel_m_s2=1e9),
                                   Robot(0.5, radius_m=4.0, start_s=0.0, accel_m_s2=1e9),
                                   Robot(1.0, radius_m=4.0, start_s=0.0, accel_m_s2=1e9)])
def test_estimator_converges_to_the_robot_velocity_and_yaw_rate(robot):
    est = TargetEstimator()
    # The UAV moves and turns on its own: its motion must be taken out.
    motions, _ = _feed(est, robot, np.array([0.4, -0.3, 0.0, 0.2]), 15.0,
                       np.random.default_rng(1))
    last = motions[-50:]
    v_err = np.array([(m.vx_m_s - 0.0, m.vy_m_s - robot.speed_m_s) for m in last])
    w_err = np.array([m.wz_rad_s - robot.rate(100.0) for m in last])
    assert np.linalg.norm(np.mean(v_err, axis=0)) < 0.03  # unbiased: the UAV's motion is out
    assert np.max(np.linalg.norm(v_err, axis=1)) < 0.2    # noise of 2 cm estimates at 14 Hz
    assert abs(np.mean(w_err)) < 0.01 and np.max(np.abs(w_err)) < 0.05
    assert all(m.ready for m in last)


def test_velocity_time_constant_is_as_documented():
    """A step from rest to 1 m/s: the estimate reaches 63 % in about 0.3 s."""
    est = TargetEstimator()
    robot = Robot(1.0, start_s=3.0, accel_m_s2=1e9)
    motions, _ = _feed(est, robot, np.zeros(4), 8.0, np.random.default_rng(2),
                       sigma_m=1e-4, sigma_rad=1e-5)
    t = np.array([m.t_s for m in motions])
    vy = np.array([m.vy_m_s for m in motions])
    rise = t[np.argmax(vy >= 0.63)] - 3.0
    assert 0.15 < rise < 0.45, rise


def test_loss_restarts_the_estimate():
    est = TargetEstimator()
    robot = Robot(1.0, start_s=0.0, accel_m_s2=1e9)
    rng = np.random.default_rng(3)
    motions, uav = _feed(est, robot, np.zeros(4), 5.0, rng)
    assert motions[-1].ready
    assert np.mean([m.vy_m_s for m in motions[-20:]]) == pytest.approx(1.0, abs=0.05)
    t_gap = est.last_t_s + est.config.max_gap_s + 0.2
    # The markers come back after a gap longer than max_gap_s: velocity unknown again.
    e = noisy_estimate(t_gap, uav.T_w_s(), robot.T_w_p(), rng, 0.02, 0.01)
    upd = est.update(t_gap, e.pattern_in_stabilized, RelativePose(0.0, 0.0, 0.0, 0.0))
    m = est.motion()
    assert upd.restarted and m is not None
    assert (m.vx_m_s, m.vy_m_s, m.wz_rad_s) == (0.0, 0.0, 0.0)
    assert not m.ready and m.updates == 1
    est.reset()
    assert est.motion() is None and est.last_t_s is None


def test_outliers_are_gated_and_a_run_of_them_restarts():
    est = TargetEstimator()
    robot = Robot(0.5, start_s=0.0, accel_m_s2=1e9)
    rng = np.random.default_rng(4)
    _, uav = _feed(est, robot, np.zeros(4), 5.0, rng)
    before = est.motion()
    t = est.last_t_s
    zero = RelativePose(0.0, 0.0, 0.0, 0.0)
    for k in range(est.config.max_rejections):
        t += 1 / 14
        robot.step(t, 1 / 14)
        e = noisy_estimate(t, uav.T_w_s() @ _T(1.0, 0.0, 0.0), robot.T_w_p(), rng, 0.0, 0.0)
        upd = est.update(t, e.pattern_in_stabilized, zero)  # the pattern jumped 1 m
        if k < est.config.max_rejections - 1:
            assert not upd.accepted and not upd.restarted
            assert upd.mahalanobis2 > est.config.gate_chi2
            m = est.motion()
            assert m.vy_m_s == pytest.approx(before.vy_m_s, abs=0.05)
        else:
            assert upd.restarted
    assert est.update(t, e.pattern_in_stabilized, zero).accepted is False  # not newer


def test_generator_resets_the_estimate_after_a_loss_and_keeps_following():
    run = fly(Robot(1.0), feedforward=True, duration_s=35.0, blackout=(14.0, 15.0))
    lost = [o for o in run.outputs if o.status is GeneratorStatus.NO_ESTIMATE]
    assert lost  # the markers were lost for longer than the timeout
    back = next(i for i, o in enumerate(run.outputs)
                if o.t_s > 15.0 and o.status is not GeneratorStatus.NO_ESTIMATE)
    m = run.outputs[back].target_motion
    assert m is not None and not m.ready and m.updates <= 2  # restarted on return
    # While the filter re-converges the integral carries the last feed-forward on:
    # the UAV keeps up (here it coasts at 0 while lost: the plant gets no set-point).
    assert run.outputs[back + 40].target_motion.ready
    assert np.max(run.err_xy_m[run.t_s >= 28.0]) < 0.05


def test_feedforward_and_integral_hand_over_continuously_when_the_feedforward_stops_and_starts():
    """The generator's docstring: when the feed-forward stops (the filter restarted after a
    loss) the integral takes it over; when it starts again the integral gives up what it
    explains; ``v_t + ki c`` stays continuous through both and nothing is counted twice."""
    run = fly(Robot(1.0), feedforward=True, duration_s=22.0, blackout=(14.0, 15.0))

    def ff_p(i: int) -> np.ndarray:  # the feed-forward of step i in pattern axes (x, y)
        o = run.outputs[i]
        if o.feedforward_s is None or o.estimated is None:
            return np.zeros(2)
        c, s = math.cos(o.estimated.yaw_rad), math.sin(o.estimated.yaw_rad)
        f = o.feedforward_s
        return np.array([c * f.vx_m_s - s * f.vy_m_s, s * f.vx_m_s + c * f.vy_m_s])

    def total_p(i: int) -> np.ndarray:
        return ff_p(i) + run.i_term_p[i, :2]

    sent = [i for i, o in enumerate(run.outputs) if o.setpoint is not None]
    before = max(i for i in sent if run.t_s[i] < 14.5)  # the last set-point before the loss
    back = min(i for i in sent if run.t_s[i] > 15.0)    # the first one after it
    assert np.linalg.norm(ff_p(before)) == pytest.approx(1.0, abs=0.1)  # the robot's speed
    # Stop: the filter restarted, no feed-forward; the integral carries its velocity on.
    assert np.linalg.norm(ff_p(back)) == 0.0
    assert np.linalg.norm(run.i_term_p[back, :2]) == pytest.approx(1.0, abs=0.1)
    assert np.linalg.norm(total_p(back) - total_p(before)) < 0.02
    # Start: once the filter is ready again the integral gives it back.
    start = next(i for i in range(back, len(run.outputs)) if np.linalg.norm(ff_p(i)) > 0.0)
    assert np.linalg.norm(ff_p(start)) > 0.5
    assert np.linalg.norm(run.i_term_p[start - 1, :2]) > 0.5  # it had carried the motion
    assert np.linalg.norm(run.i_term_p[start, :2]) < 0.05     # and gave it up: not twice
    assert np.linalg.norm(total_p(start) - total_p(start - 1)) < 0.2  # twice: ~0.9 m/s jump


# ---- the carried velocity ----------------------------------------------------------------------

def test_carried_velocity_includes_the_offset_on_a_turning_robot():
    m = TargetMotion(0.0, 0.0, 1.0, 0.25, 0.01, 0.01, True, 50)
    # UAV at (0, 0.5) in p, facing along p's +y (yaw pi/2): forward in s = p +y.
    v = carried_velocity_s(m, RelativePose(0.0, 0.5, 3.0, math.pi / 2))
    # In p: u + w x r = (0, 1) + 0.25 * (-0.5, 0) = (-0.125, 1); in s: forward 1, left 0.125.
    assert v == pytest.approx([1.0, 0.125, 0.0, 0.25])
    # Numerically: the world velocity of the point r fixed in a frame moving as m says.
    h = 1e-6
    T_w_p = _T(0.0, 0.0, 0.3)
    T_w_p2 = T_w_p @ _T(0.0, 1.0 * h, 0.25 * h)
    r = np.array([0.0, 0.5, 0.0, 1.0])
    v_w = ((T_w_p2 @ r) - (T_w_p @ r))[:2] / h
    R_w_s = (T_w_p @ _T(0.0, 0.5, math.pi / 2))[:2, :2]
    assert R_w_s.T @ v_w == pytest.approx(v[:2], abs=1e-5)
    clipped = carried_velocity_s(m, RelativePose(0.0, 0.5, 3.0, math.pi / 2), 0.5, 0.1)
    assert math.hypot(clipped[0], clipped[1]) == pytest.approx(0.5)
    assert clipped[1] / clipped[0] == pytest.approx(0.125)
    assert clipped[3] == pytest.approx(0.1)


def test_pi_integrates_the_given_integrand_and_outputs_on_the_error():
    pi = DiscretePI(kp=[0.4, 0.4], ki=[0.14, 0.14], dt_s=0.05, output_limit=2.0)
    e = np.array([0.5, -0.05])
    step = pi.step(e, integrand=np.clip(e, -0.1, 0.1))
    assert pi.integral == pytest.approx([0.1 * 0.05, -0.05 * 0.05])
    assert step.p_term == pytest.approx(0.4 * e)
    with pytest.raises(ValueError, match="integrand"):
        pi.step(e, integrand=[math.nan, 0.0])


# ---- configuration ---------------------------------------------------------------------------

@pytest.mark.parametrize("data, field_name", [
    ({"target_feedforward": "yes"}, "target_feedforward"),
    ({"target": {"max_speed_m_s": 0.0}}, "target.max_speed_m_s"),
    ({"target": {"accel_noise_m_s2": float("nan")}}, "target.accel_noise_m_s2"),
    ({"target": {"max_rejections": 0}}, "target.max_rejections"),
    ({"target": {"gain": 1.0}}, "target.gain"),
    ({"target": 3}, "target"),
])
def test_bad_target_parameters_refused_with_field_named(data, field_name):
    with pytest.raises(ControlConfigError, match=field_name.replace(".", r"\.")):
        ControlConfig.from_dict(data)


def test_target_config_from_a_file(tmp_path):
    (tmp_path / "c.yaml").write_text("target_feedforward: false\n"
                                     "target: {max_speed_m_s: 1.5}\n")
    cfg = load_control_config(tmp_path / "c.yaml")
    assert cfg.target_feedforward is False
    assert cfg.target == replace(TargetConfig(), max_speed_m_s=1.5)
    assert ControlConfig().target_feedforward is True
    assert ControlConfig.from_dict(cfg.to_dict()) == cfg


def test_acceleration_fit_is_the_robots_acceleration_and_none_at_a_steady_speed():
    """The constant-acceleration fit (TargetMotion.ax/ay_m_s2, fit_vx/vy_m_s, p axes)
    while the robot speeds up at 1 m/s^2 is about 1 m/s^2 along its forward axis (+y)
    with the robot's true speed, where the filter's velocity lags; at a steady speed
    and on a circle (the turn taken out) the acceleration along the track is small:
    only the estimates' noise, under search_robot_accel_min_m_s2."""
    est = TargetEstimator()
    accelerating = Robot(2.0, start_s=1.0, accel_m_s2=1.0)
    motions, _ = _feed(est, accelerating, np.zeros(4), 2.6, np.random.default_rng(3))
    m = motions[-1]  # 1.6 s into the ramp, before its 2 m/s top; true speed 1.6 - one step
    true_speed = accelerating.speed(2.6 - 1 / 14)
    assert 0.7 < m.ay_m_s2 < 1.3 and 0.7 < m.along_track_accel_m_s2 < 1.3, m
    assert abs(m.fit_vy_m_s - true_speed) < 0.15 < true_speed - m.vy_m_s, m  # the filter lags
    for robot in (Robot(1.5, start_s=0.0, accel_m_s2=1e9),
                  Robot(1.5, radius_m=6.0, start_s=0.0, accel_m_s2=1e9)):
        est = TargetEstimator()
        motions, _ = _feed(est, robot, np.zeros(4), 12.0, np.random.default_rng(4))
        along = np.abs([m.along_track_accel_m_s2 for m in motions[-100:]])
        fit_speed = np.array([math.hypot(m.fit_vx_m_s, m.fit_vy_m_s) for m in motions[-100:]])
        assert np.median(along) < 0.15 and along.max() < MissionConfig().search_robot_accel_min_m_s2
        assert np.abs(fit_speed - 1.5).max() < 0.3
    # a fresh filter has no fit until its window is filled
    est = TargetEstimator()
    motions, _ = _feed(est, accelerating, np.zeros(4), 0.6, np.random.default_rng(5))
    assert motions[-1].ax_m_s2 == 0.0 and motions[-1].fit_vy_m_s == 0.0
