"""Where the robot is believed to be while the pattern is not seen (stabilized frame),
and how far from there it may be (:class:`PredictionUncertainty`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perch.camera import CameraModel

__all__ = ["Prediction", "PredictionUncertainty", "norm_capped", "view_half_angle_rad"]

#: Multiple of the estimate's 1-sigma in :meth:`PredictionUncertainty.radius_m`.
UNCERTAINTY_SIGMAS = 1.0


@dataclass
class Prediction:
    """Where the robot is believed to be while it is not seen (stabilized frame, now).

    ``r_s``: a point of the pattern (its origin while searching, the landing point
    while descending blind) relative to the UAV, (x, y) m. ``v_s``: the robot's
    velocity over ground, (x, y) m/s, in the current ``s`` axes. ``height_m``:
    the UAV's height above the pattern. ``w_rad_s``: the robot's yaw rate (rad/s,
    CCW +; 0: straight on): its velocity turns with it, so the prediction follows
    the robot's estimated track (an arc on a circle), not the tangent it was last
    seen on. ``a_s``: the robot's acceleration (x, y) m/s^2 in ``s`` when it was
    lost (None: none), followed as :meth:`_accelerate` says.
    """

    r_s: np.ndarray
    v_s: np.ndarray
    height_m: float
    w_rad_s: float = 0.0
    a_s: np.ndarray | None = None
    accel_tau_s: float = 1.0
    max_speed_m_s: float = math.inf

    def advance(self, dt_s: float, u_s: np.ndarray, wz_rad_s: float) -> None:
        """Move on by ``dt_s`` with the UAV's own velocity ``u_s`` (x, y, z) and yaw rate."""
        self.r_s = self.r_s + (self.v_s - u_s[:2]) * dt_s
        self.height_m += float(u_s[2]) * dt_s
        rot = _rotation(-wz_rad_s * dt_s)
        self.r_s = rot @ self.r_s
        self.v_s = rot @ self.v_s
        if self.a_s is not None:
            self._accelerate(dt_s, rot)
        if self.w_rad_s != 0.0:  # the robot turns its velocity over ground
            turn = _rotation(self.w_rad_s * dt_s)
            self.v_s = turn @ self.v_s
            if self.a_s is not None:
                self.a_s = turn @ self.a_s

    def _accelerate(self, dt_s: float, rot: np.ndarray) -> None:
        """A robot lost while speeding up or slowing down (``a_s``, m/s^2 in ``s``) goes
        on doing so, less and less (``exp(-t / accel_tau_s)``: its acceleration is
        forgotten as the loss goes on), up to ``max_speed_m_s``, and stops rather
        than reverse."""
        assert self.a_s is not None
        self.a_s = rot @ self.a_s
        v = self.v_s + self.a_s * dt_s
        if float(v @ self.v_s) < 0.0:  # slowed down to a stop, not into reverse
            v, self.a_s = np.zeros(2), None
        speed = float(np.hypot(v[0], v[1]))
        self.v_s = v if speed <= self.max_speed_m_s else v * (self.max_speed_m_s / speed)
        if self.a_s is not None:
            self.a_s = self.a_s * math.exp(-dt_s / self.accel_tau_s)


def _rotation(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


def norm_capped(v: np.ndarray, limit: float) -> np.ndarray:
    """``v`` (x, y, ...) scaled down so that its horizontal norm is at most ``limit``."""
    n = float(np.hypot(v[0], v[1]))
    return v if n <= limit else v * (limit / n)


@dataclass(frozen=True)
class PredictionUncertainty:
    """How far (m) the robot may be from its predicted position, ``age_s`` after the
    estimate the prediction started from (docs/mission.md, "Target loss").

    ``position_std_m``, ``speed_std_m_s``, ``yaw_rate_std_rad_s``: 1-sigma of the
    generator's target filter at that estimate (position, velocity, yaw rate);
    ``speed_m_s``: the predicted speed over ground; ``accel_m_s2``: the acceleration
    the robot is assumed to keep up, in any direction, while unseen;
    ``max_speed_m_s``: its top speed. :meth:`radius_m` is::

        r(t) = sqrt(s_p^2 + (s_v t)^2 + (v s_w t^2 / 2)^2) + d(t)
        d(t) = a t^2 / 2                      while a t <= v_max + v
               (v_max + v) (t - t1 / 2)        after t1 = (v_max + v) / a

    the filter's own 1-sigma carried forward (its velocity's, and its yaw rate's
    across the track), plus the farthest the robot gets from a
    constant-motion prediction by accelerating at ``a`` (its velocity can change by
    at most ``v_max + v``: reversing at top speed). It grows with the time since
    the robot was seen, with its speed and with its acceleration.
    """

    position_std_m: float
    speed_std_m_s: float
    yaw_rate_std_rad_s: float
    speed_m_s: float
    accel_m_s2: float
    max_speed_m_s: float

    def radius_m(self, age_s: float) -> float:
        """The radius (m) at ``age_s`` (s, >= 0; negative is taken as 0)."""
        t = max(age_s, 0.0)
        turn = self.speed_m_s * self.yaw_rate_std_rad_s * t * t / 2.0
        sigma = math.sqrt(self.position_std_m ** 2 + (self.speed_std_m_s * t) ** 2 + turn ** 2)
        dv = self.max_speed_m_s + self.speed_m_s
        a = self.accel_m_s2
        t1 = dv / a
        drift = a * t * t / 2.0 if t <= t1 else dv * (t - t1 / 2.0)
        return UNCERTAINTY_SIGMAS * sigma + drift


def view_half_angle_rad(camera: CameraModel) -> float:
    """The smallest angle (rad) from the optical axis to an edge of the image (a pinhole,
    from ``camera_matrix``; distortion neglected): a downward camera at height ``h`` sees
    at least the disc of radius ``h tan(angle)`` around the point under it."""
    K = camera.camera_matrix
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    # pixel centres at integers: the image spans -0.5 .. size - 0.5
    edges = (math.atan((cx + 0.5) / fx), math.atan((camera.width_px - 0.5 - cx) / fx),
             math.atan((cy + 0.5) / fy), math.atan((camera.height_px - 0.5 - cy) / fy))
    return min(edges)
