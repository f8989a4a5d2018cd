"""Synchronized symmetric trapezoidal trajectories in the pattern frame (paper 4.2, fig. 8).

A trajectory moves the UAV's stabilized frame ``s`` in the pattern frame ``p``
(the commanded view ``T_p_s``: x, y, height z, yaw) along a straight line in
(x, y, z, yaw) from a start pose to a goal pose. All four axes share one
normalised symmetric trapezoid ``sigma(t)`` in [0, 1] (ramp ``t_ramp_s``, cruise
``t_cruise_s``), so they start and end together and every intermediate pose is
``start + sigma(t) * delta``: a straight line. Axis i then peaks at
``v_i = d_i / (t_ramp + t_cruise)`` with ``a_i = v_i / t_ramp``, the corrected
eq. 7 (DESIGN.md erratum). Short moves give ``t_cruise_s = 0`` (a triangle); a
zero move is no move; yaw goes the shortest way round (``delta_yaw`` wrapped to
(-pi, pi]).

Synchronization picks the shortest duration for which one common
``(t_ramp, t_cruise)`` keeps every axis within its own speed and acceleration
limit. It is never longer than the paper's ``max(dt1) , max(dt2)`` rule, never
shorter than the slowest axis alone, and equal to the slowest axis alone when
the axes' ramp times agree (e.g. Table 2's limits for long moves).

A trajectory may begin with a braking segment (see :func:`plan`): starting
from a non-zero velocity it first decelerates along that velocity, all axes
stopping together within their limits, and then runs the straight line from
where it stopped. Arrays of shape (4,) are ordered :data:`~perch.control.AXES`
(x, y, z in m; yaw in rad, *unwrapped* inside a trajectory).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq

from perch.geometry import wrap_angle
from perch.messages import RelativePose

__all__ = [
    "Trajectory",
    "TrajectoryArrays",
    "TrajectorySample",
    "plan",
    "synchronize",
    "trapezoid_times",
]

#: Moves shorter than this (m or rad) on every axis are no move.
_ZERO_MOVE = 1e-9


def trapezoid_times(distance: float, max_speed: float, max_accel: float) -> tuple[float, float]:
    """Ramp and cruise times (s) of a rest-to-rest symmetric trapezoid on one axis.

    ``distance`` in m (rad), its sign ignored; limits > 0. Returns
    ``(t_ramp_s, t_cruise_s)``: the total time is ``2 t_ramp + t_cruise`` and the
    peak speed ``max_accel * t_ramp``. A move shorter than ``max_speed**2 /
    max_accel`` never reaches ``max_speed``: a triangle, ``t_cruise_s = 0``.
    """
    d = abs(float(distance))
    if not (max_speed > 0.0 and max_accel > 0.0):
        raise ValueError(f"limits must be > 0, got max_speed={max_speed!r}, "
                         f"max_accel={max_accel!r}")
    if d <= _ZERO_MOVE:
        return 0.0, 0.0
    t_ramp = max_speed / max_accel
    if d < max_speed * t_ramp:  # triangle
        return math.sqrt(d / max_accel), 0.0
    return t_ramp, d / max_speed - t_ramp


def _feasible_ramp(duration_s: float, d: NDArray[np.float64], v: NDArray[np.float64],
                   a: NDArray[np.float64]) -> tuple[float, float]:
    """Interval ``(lo, hi)`` of common ramp times that keep every axis within limits.

    For total time T and ramp t1 (cruise T - 2 t1 >= 0), axis i needs
    ``d_i <= v_i (T - t1)`` and ``d_i <= a_i t1 (T - t1)``. Empty when lo > hi.
    """
    T = duration_s
    q = d / a
    disc = np.maximum(T * T - 4.0 * q, 0.0)
    lo = float(np.max(2.0 * q / (T + np.sqrt(disc))))  # (T - sqrt(disc)) / 2, stable
    hi = float(min(T / 2.0, float(np.min(T - d / v))))
    return lo, hi


def synchronize(distances: ArrayLike, max_speed: ArrayLike,
                max_accel: ArrayLike) -> tuple[float, float]:
    """Common ``(t_ramp_s, t_cruise_s)`` of the shortest synchronized profile.

    ``distances``, ``max_speed``, ``max_accel``: shape (n,), the move of each
    axis (sign ignored) and its limits (> 0). Axes that do not move impose
    nothing. The result keeps every axis within both its limits (to rounding).
    Raises ``ValueError`` on bad shapes or limits, and when the profile is not
    finite in floating point (e.g. 1e300 m at 1e-300 m/s).
    """
    d = np.abs(np.asarray(distances, dtype=float))
    v = np.asarray(max_speed, dtype=float)
    a = np.asarray(max_accel, dtype=float)
    if not (d.shape == v.shape == a.shape) or d.ndim != 1:
        raise ValueError(f"shapes differ: distances {d.shape}, max_speed {v.shape}, "
                         f"max_accel {a.shape}")
    if not (np.all(np.isfinite(d)) and np.all(v > 0) and np.all(a > 0)
            and np.all(np.isfinite(v)) and np.all(np.isfinite(a))):
        raise ValueError(f"need finite distances and finite limits > 0, got d={d.tolist()}, "
                         f"v={v.tolist()}, a={a.tolist()}")
    moving = d > _ZERO_MOVE
    if not np.any(moving):
        return 0.0, 0.0
    d, v, a = d[moving], v[moving], a[moving]
    times = [trapezoid_times(di, vi, ai) for di, vi, ai in zip(d, v, a, strict=True)]
    t_slowest = max(2.0 * t1 + t2 for t1, t2 in times)
    # The paper's rule (longest ramp, longest cruise) is always feasible: an upper bound.
    t_paper = 2.0 * max(t1 for t1, _ in times) + max(t2 for _, t2 in times)

    def margin(T: float) -> float:
        lo, hi = _feasible_ramp(T, d, v, a)
        return hi - lo

    # sqrt() near a double root (a triangle axis) is only good to ~1e-8 relative,
    # hence the tolerance; the stretch below removes what rounding leaves over.
    tol = 1e-7 * t_paper
    if margin(t_slowest) >= -tol:
        T = t_slowest
    elif margin(t_paper) <= 0.0:
        T = t_paper
    else:
        T = brentq(margin, t_slowest, t_paper, xtol=1e-12 * t_paper)
    lo, hi = _feasible_ramp(T, d, v, a)
    t_ramp = min(max((lo + hi) / 2.0, lo), hi)
    # Stretch time by k >= 1 if rounding left any axis over a limit: speed ~ 1/k,
    # acceleration ~ 1/k^2.
    over_v = float(np.max(d / (T - t_ramp) / v))
    over_a = float(np.max(d / (t_ramp * (T - t_ramp)) / a))
    k = max(1.0, over_v, math.sqrt(over_a))
    T, t_ramp = k * T, k * t_ramp
    if not (math.isfinite(T) and math.isfinite(t_ramp) and t_ramp > 0.0):
        raise ValueError(f"no finite synchronized profile for d={d.tolist()}, v={v.tolist()}, "
                         f"a={a.tolist()}: distances or limits too extreme for floating point")
    return t_ramp, max(T - 2.0 * t_ramp, 0.0)


@dataclass(frozen=True)
class TrajectorySample:
    """The desired state of ``s`` in ``p`` at time ``t_s``.

    ``pose``: desired ``T_p_s`` (yaw wrapped to (-pi, pi]). ``vx_m_s``, ``vy_m_s``,
    ``vz_m_s``: desired velocity of the UAV relative to the pattern, in ``p``
    axes; ``wz_rad_s``: desired yaw rate of ``s`` relative to ``p`` (CCW +).
    """

    t_s: float
    pose: RelativePose
    vx_m_s: float
    vy_m_s: float
    vz_m_s: float
    wz_rad_s: float


@dataclass(frozen=True)
class TrajectoryArrays:
    """Vectorized samples: ``t_s`` shape (n,), the others shape (n, 4) in :data:`AXES` order.

    ``position`` has yaw unwrapped (continuous); ``velocity`` and ``acceleration``
    are its time derivatives (acceleration is one-sided at the profile's corners).
    """

    t_s: NDArray[np.float64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    acceleration: NDArray[np.float64]


@dataclass(frozen=True)
class _Brake:
    """Constant deceleration from ``v0`` (4,) to rest in ``duration_s``, along ``v0``."""

    start: NDArray[np.float64]
    v0: NDArray[np.float64]
    duration_s: float

    def evaluate(self, tau: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        if self.duration_s <= 0.0:  # no motion: rest at start
            rest = np.zeros((len(tau), 4))
            return self.start + rest, rest.copy(), rest.copy()
        tau = np.clip(tau, 0.0, self.duration_s)[:, None]
        decel = self.v0 / self.duration_s
        pos = self.start + self.v0 * tau - 0.5 * decel * tau**2
        vel = self.v0 - decel * tau
        acc = np.broadcast_to(-decel, vel.shape).copy()
        return pos, vel, acc

    @property
    def end(self) -> NDArray[np.float64]:
        return self.start + 0.5 * self.v0 * self.duration_s


@dataclass(frozen=True)
class _Line:
    """Rest-to-rest straight line ``start + sigma(tau) delta`` (sigma: unit trapezoid)."""

    start: NDArray[np.float64]
    delta: NDArray[np.float64]
    t_ramp_s: float
    t_cruise_s: float

    @property
    def duration_s(self) -> float:
        return 2.0 * self.t_ramp_s + self.t_cruise_s

    @property
    def end(self) -> NDArray[np.float64]:
        return self.start + self.delta

    def evaluate(self, tau: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        t1, t2, T = self.t_ramp_s, self.t_cruise_s, self.duration_s
        tau = np.clip(tau, 0.0, T)
        peak = 1.0 / (t1 + t2)  # d sigma / dt at cruise
        acc1 = peak / t1
        up = tau < t1
        down = tau > t1 + t2
        sigma = np.where(up, 0.5 * acc1 * tau**2,
                         np.where(down, 1.0 - 0.5 * acc1 * (T - tau) ** 2,
                                  0.5 * peak * t1 + peak * (tau - t1)))
        dsigma = np.where(up, acc1 * tau, np.where(down, acc1 * (T - tau), peak))
        ddsigma = np.where(up, acc1, np.where(down, -acc1, 0.0))
        ddsigma = np.where(tau >= T, 0.0, ddsigma)
        return (self.start + sigma[:, None] * self.delta, dsigma[:, None] * self.delta,
                ddsigma[:, None] * self.delta)


class Trajectory:
    """A planned motion of ``s`` in ``p``: optional braking segment, then a straight line.

    Built by :func:`plan`; immutable. Time is absolute (seconds on the caller's
    clock): before ``t0_s`` it is at its start, after ``t_end_s`` it rests at
    ``goal``. Sample with :meth:`sample` (one time) or :meth:`evaluate` (many).
    """

    def __init__(self, t0_s: float, segments: Sequence[_Brake | _Line], goal: RelativePose,
                 t_ramp_s: float, t_cruise_s: float) -> None:
        self._t0_s = float(t0_s)
        self._segments = tuple(segments)
        self._goal = goal
        self._t_ramp_s = t_ramp_s
        self._t_cruise_s = t_cruise_s
        starts = [self._t0_s]
        for seg in self._segments:
            starts.append(starts[-1] + seg.duration_s)
        self._starts = starts

    @property
    def t0_s(self) -> float:
        """Start time, s."""
        return self._t0_s

    @property
    def duration_s(self) -> float:
        """Total duration (braking + line), s; 0 for no move from rest."""
        return self._starts[-1] - self._t0_s

    @property
    def t_end_s(self) -> float:
        """End time, s: ``t0_s + duration_s``."""
        return self._starts[-1]

    @property
    def braking_s(self) -> float:
        """Duration of the initial braking segment, s (0 when starting from rest)."""
        return sum(s.duration_s for s in self._segments if isinstance(s, _Brake))

    @property
    def t_ramp_s(self) -> float:
        """Common ramp time of the straight line, s (eq. 7's ``dt1``)."""
        return self._t_ramp_s

    @property
    def t_cruise_s(self) -> float:
        """Common cruise time of the straight line, s (eq. 7's ``dt2``; 0: triangle)."""
        return self._t_cruise_s

    @property
    def goal(self) -> RelativePose:
        """The commanded ``T_p_s`` (yaw wrapped)."""
        return self._goal

    def evaluate(self, t_s: ArrayLike) -> TrajectoryArrays:
        """Position, velocity, acceleration at times ``t_s`` (s, shape (n,) or scalar)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if not np.all(np.isfinite(t)):
            raise ValueError(f"times must be finite, got {t.tolist()}")
        first = self._segments[0]
        pos, vel, acc = first.evaluate(t - self._t0_s)
        for seg, start in zip(self._segments[1:], self._starts[1:-1], strict=True):
            later = t >= start
            if np.any(later):
                p, v, a = seg.evaluate(t[later] - start)
                pos[later], vel[later], acc[later] = p, v, a
        after = t >= self.t_end_s
        vel[after] = 0.0
        acc[after] = 0.0
        return TrajectoryArrays(t_s=t, position=pos, velocity=vel, acceleration=acc)

    def sample(self, t_s: float) -> TrajectorySample:
        """The desired state at one time ``t_s`` (s)."""
        arrays = self.evaluate([t_s])
        p, v = arrays.position[0], arrays.velocity[0]
        return TrajectorySample(
            t_s=float(t_s),
            pose=RelativePose(float(p[0]), float(p[1]), float(p[2]), float(wrap_angle(p[3]))),
            vx_m_s=float(v[0]), vy_m_s=float(v[1]), vz_m_s=float(v[2]), wz_rad_s=float(v[3]),
        )

    def sample_times(self, dt_s: float) -> NDArray[np.float64]:
        """``t0_s, t0_s + dt_s, ...`` up to and including ``t_end_s`` (shape (n,), s)."""
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
        n = math.floor(self.duration_s / dt_s + 1e-9)
        times = self._t0_s + dt_s * np.arange(n + 1, dtype=float)
        if self.t_end_s - times[-1] > 1e-9:
            times = np.append(times, self.t_end_s).astype(float)
        return times


def _pose_array(pose: RelativePose) -> NDArray[np.float64]:
    return np.array([pose.x_m, pose.y_m, pose.z_m, pose.yaw_rad], dtype=float)


def plan(start: RelativePose, goal: RelativePose, max_speed: ArrayLike, max_accel: ArrayLike,
         t0_s: float = 0.0, initial_velocity: ArrayLike | None = None) -> Trajectory:
    """Plan the synchronized straight-line trajectory of ``s`` in ``p`` from ``start`` to ``goal``.

    ``start``, ``goal``: ``T_p_s`` (x, y, height z in m; yaw in rad). ``max_speed``,
    ``max_accel``: shape (4,), :data:`AXES` order, > 0. ``t0_s``: start time, s.
    ``initial_velocity``: shape (4,), the velocity of ``s`` relative to ``p`` in
    ``p`` axes (m/s, yaw rate rad/s) at ``t0_s``; if non-zero the trajectory first
    brakes along it (all axes stopping together, each within its ``max_accel``;
    the speed only decreases, so it exceeds ``max_speed`` only if it started
    above it), then runs the straight line to ``goal``. The velocity is
    continuous throughout. Yaw goes the shortest way round.
    """
    v_max = np.asarray(max_speed, dtype=float).reshape(4)
    a_max = np.asarray(max_accel, dtype=float).reshape(4)
    if not (np.all(np.isfinite(v_max)) and np.all(np.isfinite(a_max))
            and np.all(v_max > 0) and np.all(a_max > 0)):
        raise ValueError(f"limits must be finite and > 0, got max_speed={v_max.tolist()}, "
                         f"max_accel={a_max.tolist()}")
    p0 = _pose_array(start)
    segments: list[_Brake | _Line] = []
    if initial_velocity is not None:
        v0 = np.asarray(initial_velocity, dtype=float).reshape(4)
        if not np.all(np.isfinite(v0)):
            raise ValueError(f"initial_velocity must be finite, got {v0.tolist()}")
        t_brake = float(np.max(np.abs(v0) / a_max))
        if t_brake > 1e-12:
            brake = _Brake(start=p0, v0=v0, duration_s=t_brake)
            segments.append(brake)
            p0 = brake.end
    delta = _pose_array(goal) - p0
    delta[3] = float(wrap_angle(delta[3]))
    delta[np.abs(delta) <= _ZERO_MOVE] = 0.0
    t_ramp, t_cruise = synchronize(delta, v_max, a_max)
    if t_ramp > 0.0:
        segments.append(_Line(start=p0, delta=delta, t_ramp_s=t_ramp, t_cruise_s=t_cruise))
    if not segments:  # no move from rest: a zero-length line holding at start
        segments.append(_Brake(start=p0, v0=np.zeros(4), duration_s=0.0))
    wrapped_goal = RelativePose(goal.x_m, goal.y_m, goal.z_m, float(wrap_angle(goal.yaw_rad)))
    return Trajectory(t0_s, segments, wrapped_goal, t_ramp, t_cruise)
