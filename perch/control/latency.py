"""Latency compensation: bring a pose estimate from its capture time up to now.

An estimate describes the instant its image was taken (``PoseEstimate.t_s``),
70 ms or more before the controller sees it. Between then and now the UAV
moved with the velocities it reported (or, lacking reports, the set-points it
was sent). :class:`VelocityHistory` stores those velocities in the stabilized
frame ``s`` (FLU; each sample holds until the next, zero-order hold) and
:meth:`VelocityHistory.motion` integrates them exactly (constant speed in a
frame turning at a constant rate) into the pose of ``s(t_to)`` in ``s(t_from)``.
:func:`propagate` composes it with the estimated ``T_p_s`` and, if known, the
motion the pattern carried the UAV through, if known (:func:`constant_motion`).
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from perch.geometry import (
    invert_transform,
    relative_pose_from_transform,
    transform_from_relative_pose,
    wrap_angle,
)
from perch.messages import RelativePose, VelocitySetpoint

__all__ = ["VelocityHistory", "constant_motion", "propagate"]


def _advance(yaw: float, v: VelocitySetpoint, h: float) -> tuple[float, float, float, float]:
    """Displacement (in the frame where the start heading is ``yaw``) and new heading
    after ``h`` s at velocity ``v`` held constant in the moving frame."""
    w = v.wz_rad_s
    if abs(w * h) < 1e-9:
        c, s = math.cos(yaw) * h, math.sin(yaw) * h
    else:  # integral of R(yaw + w tau) over [0, h]: [[c, -s], [s, c]]
        c = (math.sin(yaw + w * h) - math.sin(yaw)) / w
        s = -(math.cos(yaw + w * h) - math.cos(yaw)) / w
    return (c * v.vx_m_s - s * v.vy_m_s, s * v.vx_m_s + c * v.vy_m_s, v.vz_m_s * h,
            yaw + w * h)


def constant_motion(velocity: VelocitySetpoint, duration_s: float) -> RelativePose:
    """Pose after ``duration_s`` of a frame moving at ``velocity`` held in its own axes.

    x, y, z in m, yaw in rad, expressed in the frame's starting pose.
    """
    x, y, z, yaw = _advance(0.0, velocity, duration_s)
    return RelativePose(x, y, z, float(wrap_angle(yaw)))


class VelocityHistory:
    """Time-ordered velocities of ``s`` (FLU, m/s and rad/s), kept for ``horizon_s``.

    Before the first sample the vehicle is taken to be at rest; each sample holds
    until the next one; the last holds on.
    """

    def __init__(self, horizon_s: float) -> None:
        if not (math.isfinite(horizon_s) and horizon_s > 0):
            raise ValueError(f"horizon_s must be finite and > 0, got {horizon_s!r}")
        self._horizon_s = float(horizon_s)
        self._t: list[float] = []
        self._v: list[VelocitySetpoint] = []

    def __len__(self) -> int:
        return len(self._t)

    def clear(self) -> None:
        """Forget every sample."""
        self._t.clear()
        self._v.clear()

    def latest(self) -> VelocitySetpoint | None:
        """The newest sample, or None."""
        return self._v[-1] if self._v else None

    def add(self, velocity: VelocitySetpoint) -> None:
        """Append ``velocity`` (its ``t_s`` is when it started to apply).

        A sample older than the newest is refused (``ValueError``); one at the
        same time replaces it. Samples older than the horizon are dropped, but
        the one in force at the horizon's start is kept.
        """
        t = velocity.t_s
        if self._t and t < self._t[-1]:
            raise ValueError(f"velocity sample at t_s={t!r} is older than the newest "
                             f"({self._t[-1]!r})")
        if self._t and t == self._t[-1]:
            self._v[-1] = velocity
        else:
            self._t.append(t)
            self._v.append(velocity)
        keep_from = bisect.bisect_right(self._t, t - self._horizon_s) - 1
        if keep_from > 0:
            del self._t[:keep_from]
            del self._v[:keep_from]

    def motion(self, t_from_s: float, t_to_s: float) -> RelativePose:
        """Pose of ``s(t_to_s)`` in ``s(t_from_s)``: (x, y, z in m; yaw in rad).

        Exact for the zero-order-hold history. ``t_to_s < t_from_s`` raises.
        """
        if t_to_s < t_from_s:
            raise ValueError(f"t_to_s ({t_to_s!r}) is before t_from_s ({t_from_s!r})")
        x = y = z = yaw = 0.0
        n = len(self._t)
        for i in range(n):
            lo = max(self._t[i], t_from_s)
            hi = min(self._t[i + 1] if i + 1 < n else math.inf, t_to_s)
            if hi <= lo:
                continue
            dx, dy, dz, yaw = _advance(yaw, self._v[i], hi - lo)
            x, y, z = x + dx, y + dy, z + dz
        return RelativePose(x, y, z, float(wrap_angle(yaw)))


def propagate(uav_in_pattern: RelativePose, motion: RelativePose,
              carried_motion: RelativePose | None = None) -> RelativePose:
    """``T_p_s(now) = T_p_s(capture) * inv(M_c) * M_s`` as 4-DOF poses.

    ``uav_in_pattern``: estimated ``T_p_s`` at capture. ``motion`` ``M_s``: the
    UAV's own motion since then, pose of ``s(now)`` in ``s(capture)``
    (:meth:`VelocityHistory.motion`). ``carried_motion`` ``M_c``: how ``s`` would
    have moved over the same interval had it been fixed to the pattern, i.e. the
    pattern's motion seen from ``s`` (None: the pattern stood still). Exact:
    with ``M_p`` the pattern's own motion, ``M_c = T_s_p M_p T_p_s``, and
    ``inv(M_p) T_p_s M_s = T_p_s inv(M_c) M_s``. Returns ``T_p_s`` now.
    """
    T = transform_from_relative_pose(uav_in_pattern)
    if carried_motion is not None:
        T = T @ invert_transform(transform_from_relative_pose(carried_motion))
    T = T @ transform_from_relative_pose(motion)
    return relative_pose_from_transform(np.asarray(T))
