"""The speed set-point generator of paper section 4.2 (figure 7): trajectory + 4 PI.

Lifecycle::

    gen = SetpointGenerator(ControlConfig())        # configure (Table 2 defaults)
    gen.command(RelativePose(0.0, 0.0, 1.5, 0.0))   # a set-point T_p_s, pattern frame
    while flying:                                   # every config.dt_s
        gen.report_velocity(v_s)                    # optional: autopilot's velocity in s
        out = gen.update(t_s, estimate)             # estimate: PoseEstimate or None
        if out.setpoint is not None:
            send(out.setpoint)                      # VelocitySetpoint in s (FLU)
        else:
            ...                                     # out.status says why; the caller decides

Frames and signs (``docs/control.md``): the set-point and the trajectory are
``T_p_s``, the UAV's stabilized frame in the pattern frame (x, y, height z,
yaw). With ``p_hat`` the estimated ``T_p_s`` and ``p_d`` the trajectory's
desired one, the error is ``e_p = p_d - p_hat`` (yaw: ``wrap(yaw_d - yaw_hat)``),
rotated into ``s`` by the estimated yaw: ``e_s = R_z(-yaw_hat) e_p``. A positive
error along an ``s`` axis thus gives a positive speed set-point along it (the
DESIGN.md erratum on eq. 6: the paper's ``p_d - T_s_p`` has the opposite sign).
The set-point is ``v_s = v_t + clip(R_z(-yaw_hat) v_d + kp e_s + ki c_s, +-max_setpoint)``
(per axis: the limit bounds the correction on top of the robot's motion, so the
UAV can fly faster than the robot to catch up with it), its horizontal norm then
capped to ``max_speed_xy_m_s`` (the vehicle's limit). ``v_t`` is the target-motion
feed-forward (``target_feedforward``, :mod:`perch.control.target`): the
velocity in ``s`` of the point of the moving pattern under the UAV (the robot's
velocity plus its yaw rate times the offset) and the robot's yaw rate, once its
estimate is ready; zero otherwise.
It applies during trajectories too: they are planned relative to the pattern,
so ``v_d`` is a velocity relative to it and ``v_t`` carries the UAV along. The
accumulated error ``c`` is kept in pattern axes (rotated into ``s`` with the
yaw of each update), so a disturbance fixed to the pattern (the ground robot
driving forward, when there is no feed-forward) stays compensated while the
UAV turns relative to it.

Integrator policy: ``c`` is kept across new set-points (the disturbance it
learned, e.g. the robot's speed, outlives a set-point, and zeroing it would
make the set-point jump); it is frozen while no estimate is fresh (nothing to
integrate); it accumulates over the time measured between updates, not
the nominal ``dt_s`` (a loop that overruns still integrates what elapsed; at
most ``MAX_STEP_FACTOR * dt_s`` per update, and exactly ``dt_s`` when the
spacing is ``dt_s`` up to 1e-9 s, :class:`perch.control.pi.DiscretePI`); it is
zeroed only by :meth:`SetpointGenerator.reset`, which the
high-level controller calls on a mode change. With feed-forward the integral
learns only what the feed-forward misses; when the feed-forward starts, the
integral gives up (per axis, towards zero) what it now explains, and when it
stops (the target estimate restarted after a loss or a run of outliers) the
integral takes it over, so ``v_t + ki c`` stays continuous and neither counts
the robot's motion twice.

Markers lost: if the newest estimate is older than ``estimate_timeout_s`` (or
there is none), :meth:`SetpointGenerator.update` returns ``status ==
NO_ESTIMATE`` and ``setpoint is None``: it never extrapolates beyond the
timeout. When estimates come back, the current set-point is replanned from
where the UAV then is. Between estimates (the control loop runs faster than
the detector) the newest estimate is used, brought up to date by latency
compensation if enabled; ``estimate_age_s`` says how old it is.

Replanning: a set-point commanded while a trajectory runs is planned from the
estimated pose, starting at the velocity last commanded minus its integral
part, braking along it before the straight line to the new goal (see
:func:`perch.control.trajectory.plan`), so the speed set-point changes by at
most ``max_accel * dt_s`` per axis and step, plus what feedback adds.

The generator never reads a clock: every time is passed in (seconds, the
clock of ``PoseEstimate.t_s``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from perch.control.config import ControlConfig
from perch.control.latency import VelocityHistory, constant_motion, propagate
from perch.control.pi import DiscretePI
from perch.control.target import TargetEstimator, TargetMotion, carried_velocity_s
from perch.control.trajectory import Trajectory, plan
from perch.geometry import rotate_planar, wrap_angle
from perch.messages import PoseEstimate, RelativePose, VelocitySetpoint

__all__ = ["GeneratorOutput", "GeneratorStatus", "SetpointGenerator"]

#: An estimate may carry a capture time up to this far (s) after the update time
#: (clock rounding between processes); later than that is refused.
_CLOCK_TOLERANCE_S = 1e-3


class GeneratorStatus(Enum):
    """What :meth:`SetpointGenerator.update` did."""

    IDLE = "idle"                # no set-point commanded: nothing to do
    NO_ESTIMATE = "no_estimate"  # no estimate, or the newest is older than the timeout
    TRACKING = "tracking"        # following the planned trajectory
    HOLDING = "holding"          # trajectory finished; the PI holds the set-point


@dataclass(frozen=True)
class GeneratorOutput:
    """Result of one update at ``t_s``.

    - ``setpoint``: speed set-point in ``s`` (FLU) to send, or None when
      ``status`` is IDLE or NO_ESTIMATE.
    - ``desired``: the trajectory's desired ``T_p_s`` now (None without a plan).
    - ``estimated``: ``T_p_s`` used (latency-compensated if enabled), or None.
    - ``error_s``: the error in ``s`` (x, y, z in m, yaw in rad; positive = the
      UAV must move/turn positively along that ``s`` axis), or None.
    - ``estimate_age_s``: ``t_s`` minus the capture time of the estimate used
      (``math.inf`` if none).
    - ``saturated``: per axis (x, y, z, yaw), whether the set-point was clipped.
    - ``target_motion``: the pattern's own motion as estimated now (None before
      any estimate); see :mod:`perch.control.target`.
    - ``feedforward_s``: the target-motion feed-forward included in
      ``setpoint`` (same frame and fields; zero while not applied), or None
      when no set-point was produced.
    - ``carried_s``: the velocity (s, FLU) the moving pattern carries the UAV's
      point of it at: the feed-forward without its lead (``target.lead_s``), i.e.
      the robot's motion under the UAV; zero while the feed-forward is not
      applied, None when no set-point was produced.
    """

    t_s: float
    status: GeneratorStatus
    setpoint: VelocitySetpoint | None
    desired: RelativePose | None
    estimated: RelativePose | None
    error_s: RelativePose | None
    estimate_age_s: float
    saturated: tuple[bool, bool, bool, bool] = (False, False, False, False)
    target_motion: TargetMotion | None = None
    feedforward_s: VelocitySetpoint | None = None
    carried_s: VelocitySetpoint | None = None


def _rot2(yaw_rad: float, xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotate the 2-vector ``xy`` by ``yaw_rad`` about z."""
    return np.array(rotate_planar(xy[0], xy[1], yaw_rad))


def _p_to_s(yaw_hat: float, v4: NDArray[np.float64]) -> NDArray[np.float64]:
    """(x, y, z, yaw) quantity from pattern axes to ``s`` axes: x, y rotated by -yaw."""
    out = v4.copy()
    out[:2] = _rot2(-yaw_hat, v4[:2])
    return out


def _s_to_p(yaw_hat: float, v4: NDArray[np.float64]) -> NDArray[np.float64]:
    out = v4.copy()
    out[:2] = _rot2(yaw_hat, v4[:2])
    return out


def _cap_speed_xy(v: NDArray[np.float64], limit_m_s: float) -> tuple[NDArray[np.float64], bool]:
    """``v`` (x, y, z, yaw) with its horizontal norm capped to ``limit_m_s`` (direction
    kept), and whether it was; unchanged (the same array) when under the limit."""
    speed = math.hypot(float(v[0]), float(v[1]))
    if speed <= limit_m_s:
        return v, False
    out = v.copy()
    out[:2] *= limit_m_s / speed
    return out, True


class SetpointGenerator:
    """Turns a ``T_p_s`` set-point and a stream of pose estimates into speed set-points.

    See the module docstring for the lifecycle, the sign conventions, the
    integrator policy and the behaviour when the markers are lost. One instance
    per vehicle; not thread-safe; ``update`` times must strictly increase.
    """

    def __init__(self, config: ControlConfig | None = None) -> None:
        self._config = config if config is not None else ControlConfig()
        cfg = self._config
        self._pi = DiscretePI(kp=cfg.axis_array("kp_per_s"), ki=cfg.axis_array("ki_per_s2"),
                              dt_s=cfg.dt_s, output_limit=cfg.axis_array("max_setpoint"),
                              integral_limit=cfg.axis_array("max_integral"))
        horizon = max(cfg.estimate_timeout_s, cfg.target.max_gap_s) + 2.0 * cfg.dt_s
        self._reported = VelocityHistory(horizon)
        self._sent = VelocityHistory(horizon)
        self._target_estimator = TargetEstimator(cfg.target)
        self.reset()

    # -- configuration and state -------------------------------------------------
    @property
    def config(self) -> ControlConfig:
        """The configuration (immutable)."""
        return self._config

    @property
    def target(self) -> RelativePose | None:
        """The commanded ``T_p_s`` set-point, or None."""
        return self._target

    @property
    def trajectory(self) -> Trajectory | None:
        """The trajectory being followed (None before the first plan)."""
        return self._trajectory

    @property
    def integral_p(self) -> NDArray[np.float64]:
        """Accumulated error ``c`` in pattern axes (x, y, z m*s; yaw rad*s), shape (4,)."""
        return self._pi_integral_p()

    @property
    def target_motion(self) -> TargetMotion | None:
        """The pattern's own motion as estimated so far (None before any estimate)."""
        return self._target_estimator.motion()

    def robot_motion(self, t_s: float) -> TargetMotion | None:
        """The robot's motion for use at ``t_s`` (s): the target filter's estimate if it is
        ready and fresh (its newest estimate within ``target.max_gap_s`` of ``t_s``), else
        None (unknown). Read-only; the one estimate of the robot's motion perch has: the
        feed-forward, the landing's look-ahead and blind prediction and the target-loss
        search all take it (``docs/mission.md``, "The robot's motion")."""
        motion = self._target_estimator.motion()
        if motion is None or not motion.ready or t_s - motion.t_s > self._config.target.max_gap_s:
            return None
        return motion

    @property
    def last_ready_motion(self) -> TargetMotion | None:
        """The newest motion estimate the target filter gave while ready (None since the
        last :meth:`reset`): what was known of the robot's motion before the filter
        restarted (a gap, outliers). Read-only; the target-loss search's fallback."""
        return self._last_ready_motion

    def robot_velocity_s(self, t_s: float, uav_in_pattern: RelativePose,
                         motion: TargetMotion | None = None) -> NDArray[np.float64]:
        """Velocity (x, y) m/s in ``s`` of the pattern's point under the UAV at
        ``uav_in_pattern`` (``T_p_s``): the robot's velocity plus its yaw rate times the
        offset, clipped as the feed-forward is (``target.max_speed_m_s``); zero when
        :meth:`robot_motion` is None. With ``T_p_s`` at the pattern's origin (x = y = 0):
        the robot's own velocity. Exactly ``GeneratorOutput.carried_s`` for the pose the
        generator used. ``motion``: that motion instead of :meth:`robot_motion`'s."""
        motion = self.robot_motion(t_s) if motion is None else motion
        if motion is None:
            return np.zeros(2)
        return self._feedforward_s(motion, uav_in_pattern, lead=False)[:2]

    def reset(self) -> None:
        """Forget the set-point, the trajectory, the integrators, the velocity history
        and the target-motion estimate, and restore the config's gains.

        Call on a mode change (e.g. teleoperated -> autonomous). The config stays.
        """
        self._target: RelativePose | None = None
        self._trajectory: Trajectory | None = None
        self._needs_plan = False
        self._estimate: PoseEstimate | None = None
        self._last_t_s: float | None = None
        self._last_yaw: float | None = None
        self._last_sent: VelocitySetpoint | None = None  # None unless sent at the last update
        self._pi.reset()
        self._pi.set_gains(self._config.axis_array("kp_per_s"),
                           self._config.axis_array("ki_per_s2"))
        self._kd = np.zeros(4)  # damping gains (set_gains); Table 2 has none
        self._reported.clear()
        self._sent.clear()
        self._target_estimator.reset()
        self._last_ready_motion: TargetMotion | None = None
        self._ff_p: NDArray[np.float64] | None = None  # feed-forward applied last, p axes

    @property
    def gains(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The PI gains in use, ``(kp_per_s, ki_per_s2)``, each shape (4,), order
        :data:`~perch.control.config.AXES`: the config's unless :meth:`set_gains` changed them."""
        return self._pi.kp, self._pi.ki

    @property
    def damping(self) -> NDArray[np.float64]:
        """The damping gains in use (shape (4,), order x, y, z, yaw; zero unless
        :meth:`set_gains` gave some): see :meth:`set_gains`."""
        return self._kd.copy()

    def set_gains(self, kp_per_s: ArrayLike | None = None,
                  ki_per_s2: ArrayLike | None = None,
                  damping: ArrayLike | None = None) -> None:
        """Override the PI gains (shape (4,), order x, y, z, yaw; >= 0); None: the config's.

        A gain schedule for phases that need a stiffer loop than the set-point's
        defaults (the high-level controller's landing, ``docs/mission.md``). The
        integral *term* is kept across the change (:meth:`DiscretePI.set_gains`),
        so what it learned does not jump. ``set_gains()`` restores the config's
        gains; so does :meth:`reset`. Raises ``ValueError`` on a negative or
        non-finite gain.

        ``damping`` (shape (4,), dimensionless, >= 0; None: none, as Table 2): a
        derivative term on the error's rate, ``kd (v_d - (u - v_t))``, from the
        vehicle's *measured* velocity ``u`` (:meth:`report_velocity`, the newest
        report; no term before any, nor on one older than ``estimate_timeout_s``)
        against the robot's carried velocity ``v_t`` and
        the trajectory's ``v_d``. It damps the loop around the autopilot's velocity
        lag, so a larger ``kp`` holds the UAV closer in gusts without ringing
        (``docs/control.md``, "Damping").
        """
        cfg = self._config
        kp = cfg.axis_array("kp_per_s") if kp_per_s is None else kp_per_s
        ki = cfg.axis_array("ki_per_s2") if ki_per_s2 is None else ki_per_s2
        kd = np.zeros(4) if damping is None else np.asarray(damping, dtype=float).reshape(4)
        if not (np.all(np.isfinite(kd)) and np.all(kd >= 0.0)):
            raise ValueError(f"damping must be finite and >= 0, got {kd.tolist()}")
        self._pi.set_gains(np.asarray(kp, dtype=float).reshape(4),
                           np.asarray(ki, dtype=float).reshape(4))
        self._kd = kd

    def _pi_integral_p(self) -> NDArray[np.float64]:
        c_s = self._pi.integral
        return c_s if self._last_yaw is None else _s_to_p(self._last_yaw, c_s)

    # -- inputs ------------------------------------------------------------------
    def command(self, target: RelativePose) -> None:
        """Command a set-point ``T_p_s`` (x, y, height z in m, yaw in rad; pattern frame).

        It is planned at the next :meth:`update` with a fresh estimate, from the
        pose the UAV is then estimated at. Integrators are kept (module docstring).
        """
        if not isinstance(target, RelativePose):
            raise TypeError(f"target must be a RelativePose, got {type(target).__name__}")
        self._target = target
        self._needs_plan = True

    def report_velocity(self, velocity: VelocitySetpoint) -> None:
        """Feed the vehicle's measured velocity in ``s`` (FLU), stamped with its time.

        Used for latency compensation (and as the initial speed of a plan after
        a loss). Once any report is fed, reports replace the set-points sent as
        the motion history. ``VelocitySetpoint`` is reused as the carrier: same
        frame, fields and signs, but it is a measurement here.
        """
        self._reported.add(velocity)

    # -- the step ------------------------------------------------------------------
    def update(self, t_s: float, estimate: PoseEstimate | None = None) -> GeneratorOutput:
        """Advance to time ``t_s`` (s) with the newest ``estimate`` if one arrived.

        Passing the same or an older estimate again is harmless (the newest by
        capture time is kept). Raises ``ValueError`` if ``t_s`` is not finite or
        does not increase, or if the estimate was captured after ``t_s``.
        """
        if not math.isfinite(t_s):
            raise ValueError(f"t_s must be finite, got {t_s!r}")
        if self._last_t_s is not None and t_s <= self._last_t_s:
            raise ValueError(f"update times must increase: t_s={t_s!r} after "
                             f"{self._last_t_s!r}")
        elapsed_s = None if self._last_t_s is None else t_s - self._last_t_s
        self._last_t_s = t_s
        if estimate is not None:
            if estimate.t_s > t_s + _CLOCK_TOLERANCE_S:
                raise ValueError(f"estimate captured at t_s={estimate.t_s!r}, after the update "
                                 f"time {t_s!r}: clocks disagree")
            if self._estimate is None or estimate.t_s > self._estimate.t_s:
                self._estimate = estimate
                self._observe_target(estimate)

        age = math.inf if self._estimate is None else max(t_s - self._estimate.t_s, 0.0)
        motion = self._target_estimator.motion()
        if self._target is None:
            self._last_sent = None
            return GeneratorOutput(t_s, GeneratorStatus.IDLE, None, None, None, None, age,
                                   target_motion=motion)
        if self._estimate is None or age > self._config.estimate_timeout_s:
            self._last_sent = None
            self._needs_plan = True  # replan from wherever the UAV is when markers return
            return GeneratorOutput(t_s, GeneratorStatus.NO_ESTIMATE, None, None, None, None, age,
                                   target_motion=motion)

        usable = self._usable_motion(t_s, motion)
        p_hat = self._current_pose(t_s, self._estimate, usable)
        yaw_hat = p_hat.yaw_rad
        # Keep the accumulated error fixed in pattern axes while s turns in p.
        if self._last_yaw is not None:
            self._pi.integral = _p_to_s(yaw_hat, _s_to_p(self._last_yaw, self._pi.integral))
        self._last_yaw = yaw_hat
        ff_s = np.zeros(4) if usable is None else self._feedforward_s(usable, p_hat)
        carried_s = (np.zeros(4) if usable is None
                     else self._feedforward_s(usable, p_hat, lead=False))
        self._hand_over(yaw_hat, ff_s if usable is not None else None)

        if self._needs_plan:
            self._plan(t_s, p_hat, ff_s)
        assert self._trajectory is not None
        desired = self._trajectory.sample(t_s)
        d = desired.pose
        e_p = np.array([d.x_m - p_hat.x_m, d.y_m - p_hat.y_m, d.z_m - p_hat.z_m,
                        float(wrap_angle(d.yaw_rad - yaw_hat))])
        v_d_p = np.array([desired.vx_m_s, desired.vy_m_s, desired.vz_m_s, desired.wz_rad_s])
        e_s = _p_to_s(yaw_hat, e_p)
        integrand = None
        if usable is not None:  # the integral is left with small biases: bound its input
            band = self._config.target
            limit = np.array([band.integral_band_m, band.integral_band_m, math.inf,
                              band.integral_band_rad])
            integrand = np.clip(e_s, -limit, limit)
        v_d_s = _p_to_s(yaw_hat, v_d_p)
        feedforward = v_d_s + ff_s
        measured = self._reported.latest() if np.any(self._kd) else None
        if measured is not None and t_s - measured.t_s <= self._config.estimate_timeout_s:
            # damping: kd times the error's rate, measured (a report older than the
            # estimates' timeout says nothing of now: no damping on it)
            u_s = np.array([measured.vx_m_s, measured.vy_m_s, measured.vz_m_s,
                            measured.wz_rad_s])
            feedforward = feedforward + self._kd * (v_d_s - (u_s - carried_s))
        step = self._pi.step(e_s, feedforward=feedforward, integrand=integrand,
                             elapsed_s=elapsed_s, center=ff_s)
        v, capped = _cap_speed_xy(step.output, self._config.max_speed_xy_m_s)
        setpoint = VelocitySetpoint(t_s, float(v[0]), float(v[1]), float(v[2]), float(v[3]))
        self._sent.add(setpoint)
        self._last_sent = setpoint
        status = (GeneratorStatus.TRACKING if t_s < self._trajectory.t_end_s
                  else GeneratorStatus.HOLDING)
        sat = tuple(bool(b) for b in step.saturated | np.array([capped, capped, False, False]))
        return GeneratorOutput(
            t_s, status, setpoint, d, p_hat,
            RelativePose(float(e_s[0]), float(e_s[1]), float(e_s[2]), float(e_s[3])),
            age, (sat[0], sat[1], sat[2], sat[3]), motion,
            VelocitySetpoint(t_s, float(ff_s[0]), float(ff_s[1]), float(ff_s[2]),
                             float(ff_s[3])),
            VelocitySetpoint(t_s, *map(float, carried_s)),
        )

    # -- internals -----------------------------------------------------------------
    def _history(self) -> VelocityHistory:
        """The UAV's own motion: reported velocities if any were fed, else the set-points."""
        return self._reported if len(self._reported) else self._sent

    def _observe_target(self, estimate: PoseEstimate) -> None:
        """Feed a new estimate, with the UAV's motion since the previous one, to the filter."""
        t_prev = self._target_estimator.last_t_s
        own = None
        if t_prev is not None and t_prev < estimate.t_s:
            own = self._history().motion(t_prev, estimate.t_s)
        self._target_estimator.update(estimate.t_s, estimate.pattern_in_stabilized, own)
        motion = self._target_estimator.motion()
        if motion is not None and motion.ready:
            self._last_ready_motion = motion

    def _usable_motion(self, t_s: float, motion: TargetMotion | None) -> TargetMotion | None:
        """``motion`` if feed-forward is on and :meth:`robot_motion` gives it, else None."""
        if not self._config.target_feedforward or motion is None:
            return None
        return self.robot_motion(t_s)

    def _feedforward_s(self, motion: TargetMotion, uav_in_pattern: RelativePose,
                       lead: bool = True) -> NDArray[np.float64]:
        """Velocity (s, shape (4,)) that keeps the UAV fixed to the pattern, within limits;
        with ``lead`` the set-point's lead for the vehicle's lag (``target.lead_s``)."""
        t = self._config.target
        return carried_velocity_s(motion, uav_in_pattern, t.max_speed_m_s, t.max_yaw_rate_rad_s,
                                  t.lead_s if lead else 0.0)

    def _hand_over(self, yaw_hat: float, ff_s: NDArray[np.float64] | None) -> None:
        """Keep feed-forward plus integral continuous when the feed-forward starts or stops.

        Starting (``ff_s`` given, none applied at the last set-point): per axis,
        the integral term gives up what the feed-forward now explains, i.e. moves
        towards zero by at most ``|ff|`` if it has ff's sign, so the two do not
        count the robot's motion twice. Stopping (``ff_s`` None after one was
        applied: the filter restarted or went stale): the integral term takes
        over the last feed-forward (clamped by ``max_integral``), so the UAV keeps
        moving with the robot until the filter is ready again.
        """
        ki = self._pi.ki
        i_term = self._pi.i_term
        if ff_s is not None and self._ff_p is None:
            take = np.sign(i_term) * np.minimum(np.abs(i_term), np.abs(ff_s))
            take = np.where(np.sign(i_term) == np.sign(ff_s), take, 0.0)
            target = i_term - take
        elif ff_s is None and self._ff_p is not None:
            target = i_term + _p_to_s(yaw_hat, self._ff_p)
        else:
            target = None
        if target is not None:
            c = self._pi.integral
            self._pi.integral = np.where(ki > 0, target / np.where(ki > 0, ki, 1.0), c)
        self._ff_p = None if ff_s is None else _s_to_p(yaw_hat, ff_s)

    def _current_pose(self, t_s: float, estimate: PoseEstimate,
                      motion: TargetMotion | None = None) -> RelativePose:
        """Estimated ``T_p_s`` at ``t_s``: compensated for latency if enabled.

        Relative motion since capture = the UAV's own motion (reported velocities,
        else the set-points sent) less the motion the pattern would have carried
        it through: the target-motion estimate ``motion`` if usable (the carried
        velocity of the UAV's point of ``p`` at capture), else the PI's integral
        term held as a velocity in ``s`` (in steady following without
        feed-forward the integral is exactly the velocity that keeps the UAV
        fixed to the pattern; on a still pattern it is ~0). Without either a
        moving pattern would bias the estimate by its speed times the latency.
        """
        if not self._config.latency_compensation:
            return estimate.uav_in_pattern
        t_from = min(estimate.t_s, t_s)
        v = (self._pi.i_term if motion is None
             else self._feedforward_s(motion, estimate.uav_in_pattern, lead=False))
        carried = constant_motion(VelocitySetpoint(t_from, *map(float, v)), t_s - t_from)
        return propagate(estimate.uav_in_pattern, self._history().motion(t_from, t_s), carried)

    def _initial_velocity_s(self, t_s: float, ff_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Feed-forward to start a plan with, in ``s``: keeps the set-point continuous.

        The set-point sent at the previous update, if any, else the newest fresh
        reported velocity, else rest; minus the integral term and the
        target-motion feed-forward ``ff_s``, which carry on: what is left is the
        UAV's velocity relative to the pattern.
        """
        source = self._last_sent
        if source is None:
            latest = self._reported.latest()
            if latest is not None and t_s - latest.t_s <= self._config.estimate_timeout_s:
                source = latest
        if source is None:  # at rest: relative to the pattern, against its motion
            return -ff_s
        v = np.array([source.vx_m_s, source.vy_m_s, source.vz_m_s, source.wz_rad_s])
        return v - self._pi.i_term - ff_s

    def _plan(self, t_s: float, p_hat: RelativePose, ff_s: NDArray[np.float64]) -> None:
        assert self._target is not None
        v0_p = _s_to_p(p_hat.yaw_rad, self._initial_velocity_s(t_s, ff_s))
        self._trajectory = plan(p_hat, self._target, self._config.max_speed,
                                self._config.max_accel, t0_s=t_s, initial_velocity=v0_p)
        self._needs_plan = False

