"""Target-motion estimation: the pattern's (ground robot's) own velocity and yaw rate.

The camera measures only the *relative* pose of the pattern; its own motion is
the relative motion plus the UAV's. :class:`TargetEstimator` chains the UAV's
motion between capture times (the velocity history the generator keeps for
latency compensation) into an odometry frame ``o`` (level, z up, origin and
heading wherever the UAV was at the filter's start; it drifts with the
odometry's errors, which only the *velocity* error of the odometry turns into
an error of the estimate). Each estimate gives the pattern's pose in ``o``::

    T_o_p(t_k) = T_o_s(t_k) T_s_p(t_k),    T_o_s(t_k) = T_o_s(t_k-1) M_s(t_k-1 -> t_k)

and an extended Kalman filter tracks it with a constant *body* velocity and
yaw rate model (the robot keeps its speed in its own axes and its turn rate:
exact for a straight line and a circle), state (all in ``o`` except ``u``)::

    px, py [m]    the pattern's origin in o
    yaw [rad]     the pattern's heading in o (unwrapped)
    ux, uy [m/s]  the pattern's velocity in its own axes p (+y: the robot's forward)
    w [rad/s]     the pattern's yaw rate (CCW +)

Prediction integrates the model exactly over each interval (as
:func:`perch.control.latency.constant_motion`); process noise is white
acceleration of ``u`` (spectral density ``accel_noise_m_s2**2``) and of ``w``
(``yaw_accel_noise_rad_s2**2``). Measurements are (px, py, yaw) with noise
``position_noise_m``, ``yaw_noise_rad``. Time constants (the steady-state
filter is a second-order loop per axis with natural frequency
``(q / r)**0.25``, ``q`` the process and ``r = sigma**2 * T`` the measurement
noise density, ``T`` the estimate period, damping 0.71): with the defaults at
14 Hz, ``(0.09 / (0.0009 / 14))**0.25 = 6.1 rad/s`` for position/velocity
(velocity 63 % rise ~0.3 s) and ``(0.0025 / (0.0009 / 14))**0.25 = 2.5 rad/s``
for yaw/yaw rate; ``tests/test_target_feedforward.py`` measures them.

Robustness: an estimate whose innovation's squared Mahalanobis distance
exceeds ``gate_chi2`` is an outlier and skipped; ``max_rejections`` in a row
restart the filter (the target did what the model cannot); estimates further
apart than ``max_gap_s`` (a loss) restart it too, and so does :meth:`reset`.
After a restart the velocity is unknown (rest, ``initial_speed_std_m_s``) and
:attr:`TargetMotion.ready` stays False until its 1-sigma falls below
``ready_speed_std_m_s`` and ``ready_yaw_rate_std_rad_s``.

:func:`carried_velocity_s` turns the estimate into what the UAV needs to stay
fixed to the pattern: the velocity, in ``s``, of the point of ``p`` under the
UAV (the robot's velocity plus ``w x r`` for the set-point's offset ``r``: a
set-point at (0, 0.5) over a turning robot moves on a circle), and ``w``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from perch.control.config import TargetConfig
from perch.control.latency import constant_motion
from perch.geometry import rotation_planar, wrap_angle
from perch.messages import RelativePose, VelocitySetpoint

__all__ = ["TargetEstimator", "TargetMotion", "TargetUpdate", "carried_velocity_s"]

@dataclass(frozen=True)
class TargetMotion:
    """The pattern's own motion at ``t_s`` (the newest capture time the filter used).

    - ``vx_m_s``, ``vy_m_s``: the pattern's velocity over the ground in its own
      axes ``p`` (m/s; +y is the robot's forward direction).
    - ``wz_rad_s``: its yaw rate, rad/s, CCW seen from above +.
    - ``speed_std_m_s``: 1-sigma of the velocity (the larger of its two axes), m/s.
    - ``position_std_m``: 1-sigma of the pattern's position (the larger of its two
      axes), m, at ``t_s``.
    - ``yaw_rate_std_rad_s``: 1-sigma of the yaw rate, rad/s.
    - ``ready``: whether both 1-sigma are below the configured ``ready_*``
      thresholds (feed-forward may be applied).
    - ``updates``: estimates used since the filter (re)started.
    - ``ax_m_s2``, ``ay_m_s2``: the robot's acceleration in its own axes ``p`` (its
      turn taken out: on a circle at a steady speed it is 0), and ``fit_vx_m_s``,
      ``fit_vy_m_s`` its velocity at ``t_s``, both from a constant-acceleration fit
      (least squares, ``x(t) = x0 + v t + a t^2 / 2``) of the measured positions of
      the last ``accel_window_s`` (0 until the window is 80 % filled). Not part of
      the filter's model (constant velocity), whose velocity lags a robot that speeds
      up (by ``2 zeta a / omega_n``: 0.23 s times the acceleration with the defaults)
      where the fit's does not: the target-loss search uses them to predict a robot
      that was still speeding up or slowing down when it was lost
      (:attr:`along_track_accel_m_s2`).
    """

    t_s: float
    vx_m_s: float
    vy_m_s: float
    wz_rad_s: float
    speed_std_m_s: float
    yaw_rate_std_rad_s: float
    ready: bool
    updates: int
    position_std_m: float = 0.0
    ax_m_s2: float = 0.0
    ay_m_s2: float = 0.0
    fit_vx_m_s: float = 0.0
    fit_vy_m_s: float = 0.0

    @property
    def along_track_accel_m_s2(self) -> float:
        """The fit's acceleration along its velocity (m/s^2; + speeding up, - slowing
        down; 0 below 0.1 m/s, where the track has no direction): the part that a
        straight-driving robot's noise-free acceleration has, the cross-track part of
        the fit being mostly its noise."""
        speed = math.hypot(self.fit_vx_m_s, self.fit_vy_m_s)
        if speed < 0.1:
            return 0.0
        return (self.ax_m_s2 * self.fit_vx_m_s + self.ay_m_s2 * self.fit_vy_m_s) / speed


@dataclass(frozen=True)
class TargetUpdate:
    """What :meth:`TargetEstimator.update` did with one estimate.

    ``accepted``: used by the filter (False: an outlier, or not newer than the
    last one); ``restarted``: the filter (re)started from this estimate (the
    first, after a gap, after ``max_rejections`` outliers); ``mahalanobis2``:
    squared Mahalanobis distance of the innovation (nan on a restart).
    """

    accepted: bool
    restarted: bool
    mahalanobis2: float


def _rot(yaw_rad: float) -> NDArray[np.float64]:
    return rotation_planar(yaw_rad)


_J = np.array([[0.0, -1.0], [1.0, 0.0]])  # d R(yaw) / d yaw = J R(yaw)


def _compose(a: NDArray[np.float64], b: RelativePose) -> NDArray[np.float64]:
    """Planar pose ``a (x, y, yaw)`` composed with ``b``: ``a * b`` (z ignored)."""
    xy = a[:2] + _rot(float(a[2])) @ np.array([b.x_m, b.y_m])
    return np.array([xy[0], xy[1], a[2] + b.yaw_rad])


class TargetEstimator:
    """Kalman filter of the pattern's own motion from relative poses and own motion.

    Feed every new estimate with :meth:`update` (capture time, ``T_s_p``, and
    the UAV's motion since the previous call's capture time); read
    :meth:`motion`. See the module docstring for the model, the noise and the
    restarts. Times must increase; an estimate not newer than the last is ignored.
    """

    def __init__(self, config: TargetConfig | None = None) -> None:
        self._cfg = config if config is not None else TargetConfig()
        c = self._cfg
        self._R = np.diag([c.position_noise_m ** 2, c.position_noise_m ** 2,
                           c.yaw_noise_rad ** 2])
        self.reset()

    @property
    def config(self) -> TargetConfig:
        """The configuration (immutable)."""
        return self._cfg

    @property
    def last_t_s(self) -> float | None:
        """Capture time (s) of the newest estimate the filter took in (None after a reset)."""
        return self._t_s

    @property
    def state(self) -> NDArray[np.float64] | None:
        """(px, py, yaw, ux, uy, w) as in the module docstring, shape (6,); a copy, or None."""
        return None if self._x is None else self._x.copy()

    @property
    def covariance(self) -> NDArray[np.float64] | None:
        """Covariance of :attr:`state`, shape (6, 6); a copy, or None."""
        return None if self._P is None else self._P.copy()

    def reset(self) -> None:
        """Forget everything: the next estimate starts the filter."""
        self._t_s: float | None = None
        self._o_s = np.zeros(3)  # T_o_s at the last capture: (x, y, yaw)
        self._x: NDArray[np.float64] | None = None
        self._P: NDArray[np.float64] | None = None
        self._updates = 0
        self._rejections = 0
        self._positions: deque[tuple[float, float, float]] = deque()  # (t, x, y) in o

    def _remember_position(self, z: NDArray[np.float64]) -> None:
        """Keep the measured position ``z`` (in ``o``) of the newest accepted estimate."""
        assert self._t_s is not None
        self._positions.append((self._t_s, float(z[0]), float(z[1])))
        while self._positions[0][0] < self._t_s - self._cfg.accel_window_s - 1e-9:
            self._positions.popleft()

    def _acceleration_fit(self) -> tuple[float, float, float, float]:
        """The constant-acceleration fit of the positions of the last ``accel_window_s``:
        ``(vx, vy, ax, ay)`` at the newest one, in ``p`` axes (m/s, m/s^2), the
        acceleration of the turn (``w J v``, the filter's yaw rate) taken out; zeros
        until 6 positions span at least 80 % of the window."""
        pts = self._positions
        if len(pts) < 6 or pts[-1][0] - pts[0][0] < 0.8 * self._cfg.accel_window_s:
            return 0.0, 0.0, 0.0, 0.0
        assert self._x is not None
        a = np.array(pts)
        t = a[:, 0] - a[-1, 0]
        design = np.stack([np.ones_like(t), t, 0.5 * t * t], axis=1)
        coef = np.linalg.lstsq(design, a[:, 1:], rcond=None)[0]
        to_p = _rot(-float(self._x[2]))
        v_p = to_p @ coef[1]
        a_p = to_p @ coef[2] - float(self._x[5]) * (_J @ v_p)
        return float(v_p[0]), float(v_p[1]), float(a_p[0]), float(a_p[1])

    # -- filter ---------------------------------------------------------------------------
    def _start(self, t_s: float, z: NDArray[np.float64]) -> TargetUpdate:
        c = self._cfg
        self._x = np.array([z[0], z[1], z[2], 0.0, 0.0, 0.0])
        self._P = np.diag([c.position_noise_m ** 2, c.position_noise_m ** 2,
                           c.yaw_noise_rad ** 2, c.initial_speed_std_m_s ** 2,
                           c.initial_speed_std_m_s ** 2, c.initial_yaw_rate_std_rad_s ** 2])
        self._t_s = t_s
        self._updates = 1
        self._rejections = 0
        self._positions.clear()
        self._remember_position(z)
        return TargetUpdate(accepted=True, restarted=True, mahalanobis2=math.nan)

    def _predict(self, h: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """State and covariance ``h`` s after the last update (no side effect)."""
        assert self._x is not None and self._P is not None
        x, P = self._x, self._P
        yaw, u, w = float(x[2]), x[3:5], float(x[5])
        d = constant_motion(VelocitySetpoint(0.0, float(u[0]), float(u[1]), 0.0, w), h)
        dxy = _rot(yaw) @ np.array([d.x_m, d.y_m])
        xp = x.copy()
        xp[:2] += dxy
        xp[2] += w * h
        F = np.eye(6)
        F[0:2, 2] = _J @ dxy
        F[0:2, 3:5] = _rot(yaw + 0.5 * w * h) * h
        F[0:2, 5] = _J @ _rot(yaw) @ u * (0.5 * h * h)
        F[2, 5] = h
        qa = self._cfg.accel_noise_m_s2 ** 2
        qw = self._cfg.yaw_accel_noise_rad_s2 ** 2
        Q = np.zeros((6, 6))
        Q[0:2, 0:2] = np.eye(2) * qa * h ** 3 / 3.0
        Q[0:2, 3:5] = _rot(yaw) * qa * h ** 2 / 2.0
        Q[3:5, 0:2] = Q[0:2, 3:5].T
        Q[3:5, 3:5] = np.eye(2) * qa * h
        Q[2, 2] = qw * h ** 3 / 3.0
        Q[2, 5] = Q[5, 2] = qw * h ** 2 / 2.0
        Q[5, 5] = qw * h
        return xp, F @ P @ F.T + Q

    def update(self, t_s: float, pattern_in_stabilized: RelativePose,
               own_motion: RelativePose | None) -> TargetUpdate:
        """Take in one estimate captured at ``t_s`` (s).

        ``pattern_in_stabilized``: ``T_s_p`` at ``t_s`` (x, y in m, yaw in rad; z
        ignored). ``own_motion``: pose of ``s(t_s)`` in ``s(last_t_s)``, the UAV's
        own motion since the previous estimate's capture
        (:meth:`perch.control.latency.VelocityHistory.motion`); ignored when the
        filter (re)starts, None only then.
        """
        if not math.isfinite(t_s):
            raise ValueError(f"t_s must be finite, got {t_s!r}")
        if self._t_s is not None and t_s <= self._t_s:
            return TargetUpdate(accepted=False, restarted=False, mahalanobis2=math.nan)
        gap = math.inf if self._t_s is None else t_s - self._t_s
        if gap > self._cfg.max_gap_s or own_motion is None or self._x is None:
            self._o_s = np.zeros(3)
            return self._start(t_s, _compose(self._o_s, pattern_in_stabilized))
        self._o_s = _compose(self._o_s, own_motion)
        z = _compose(self._o_s, pattern_in_stabilized)
        xp, Pp = self._predict(gap)
        innovation = z - xp[:3]
        innovation[2] = float(wrap_angle(innovation[2]))
        S = Pp[:3, :3] + self._R
        d2 = float(innovation @ np.linalg.solve(S, innovation))
        if d2 > self._cfg.gate_chi2:
            self._rejections += 1
            if self._rejections >= self._cfg.max_rejections:
                self._o_s = np.zeros(3)
                return self._start(t_s, _compose(self._o_s, pattern_in_stabilized))
            # Keep the prediction (time moves on) but not the outlier.
            self._x, self._P, self._t_s = xp, Pp, t_s
            return TargetUpdate(accepted=False, restarted=False, mahalanobis2=d2)
        K = np.linalg.solve(S, Pp[:, :3].T).T  # P H^T S^-1 with H = [I3 0]
        x = xp + K @ innovation
        IKH = np.eye(6)
        IKH[:, :3] -= K
        P = IKH @ Pp @ IKH.T + K @ self._R @ K.T  # Joseph form: stays symmetric, PSD
        self._x, self._P, self._t_s = x, 0.5 * (P + P.T), t_s
        self._updates += 1
        self._rejections = 0
        self._remember_position(z)
        return TargetUpdate(accepted=True, restarted=False, mahalanobis2=d2)

    def motion(self) -> TargetMotion | None:
        """The pattern's motion at :attr:`last_t_s`, or None before the first estimate."""
        if self._x is None or self._P is None or self._t_s is None:
            return None
        c = self._cfg
        speed_std = math.sqrt(max(float(self._P[3, 3]), float(self._P[4, 4])))
        w_std = math.sqrt(float(self._P[5, 5]))
        ready = speed_std <= c.ready_speed_std_m_s and w_std <= c.ready_yaw_rate_std_rad_s
        fvx, fvy, ax, ay = self._acceleration_fit()
        return TargetMotion(t_s=self._t_s, vx_m_s=float(self._x[3]), vy_m_s=float(self._x[4]),
                            wz_rad_s=float(self._x[5]), speed_std_m_s=speed_std,
                            yaw_rate_std_rad_s=w_std, ready=ready, updates=self._updates,
                            position_std_m=math.sqrt(max(float(self._P[0, 0]),
                                                         float(self._P[1, 1]))),
                            ax_m_s2=ax, ay_m_s2=ay, fit_vx_m_s=fvx, fit_vy_m_s=fvy)


def carried_velocity_s(motion: TargetMotion, uav_in_pattern: RelativePose,
                       max_speed_m_s: float = math.inf, max_yaw_rate_rad_s: float = math.inf,
                       lead_s: float = 0.0) -> NDArray[np.float64]:
    """Velocity of ``s`` held fixed to the moving pattern, in ``s``, shape (4,).

    ``uav_in_pattern``: ``T_p_s`` (the UAV's offset ``r`` in ``p`` and its yaw
    relative to ``p``). Returns ``(vx, vy, vz, wz)``: ``v = Rz(-yaw) (u + w J r)``
    in m/s (``J r = (-r_y, r_x)``: the point ``r`` of a frame turning at ``w``
    moves at ``w x r``), ``vz = 0`` (the robot stays on the ground) and ``wz = w``
    in rad/s. ``lead_s`` (>= 0) adds ``lead_s dv/dt = lead_s w J v`` (the
    carried velocity turns with the pattern): what a vehicle whose velocity
    follows its set-point with a first-order lag of that time constant needs to
    fly the turn without falling to its inside. The horizontal part is then
    clipped to ``max_speed_m_s`` (norm, keeping its direction), ``wz`` to
    ``+-max_yaw_rate_rad_s``.
    """
    w = motion.wz_rad_s
    v_p = np.array([motion.vx_m_s - w * uav_in_pattern.y_m,
                    motion.vy_m_s + w * uav_in_pattern.x_m])
    v_s = _rot(-uav_in_pattern.yaw_rad) @ v_p
    v_s = v_s + (lead_s * w) * (_J @ v_s)
    speed = float(np.hypot(v_s[0], v_s[1]))
    if speed > max_speed_m_s:
        v_s = v_s * (max_speed_m_s / speed)
    wz = min(max(w, -max_yaw_rate_rad_s), max_yaw_rate_rad_s)
    return np.array([v_s[0], v_s[1], 0.0, wz])
