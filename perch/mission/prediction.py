"""Where the robot is believed to be while the pattern is not seen (stabilized frame)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Prediction", "norm_capped"]


@dataclass
class Prediction:
    """Where the robot is believed to be while it is not seen (stabilized frame, now).

    ``r_s``: a point of the pattern (its origin while searching, the landing point
    while descending blind) relative to the UAV, (x, y) m. ``v_s``: the robot's
    velocity over ground, (x, y) m/s, in the current ``s`` axes. ``height_m``:
    the UAV's height above the pattern. ``w_rad_s``: the robot's yaw rate (rad/s,
    CCW +; 0: straight on): its velocity turns with it, so the prediction follows
    the robot's estimated track (an arc on a circle), not the tangent it was last
    seen on.
    """

    r_s: np.ndarray
    v_s: np.ndarray
    height_m: float
    w_rad_s: float = 0.0

    def advance(self, dt_s: float, u_s: np.ndarray, wz_rad_s: float) -> None:
        """Move on by ``dt_s`` with the UAV's own velocity ``u_s`` (x, y, z) and yaw rate."""
        self.r_s = self.r_s + (self.v_s - u_s[:2]) * dt_s
        self.height_m += float(u_s[2]) * dt_s
        rot = _rotation(-wz_rad_s * dt_s)
        self.r_s = rot @ self.r_s
        self.v_s = rot @ self.v_s
        if self.w_rad_s != 0.0:  # the robot turns its velocity over ground
            self.v_s = _rotation(self.w_rad_s * dt_s) @ self.v_s


def _rotation(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


def norm_capped(v: np.ndarray, limit: float) -> np.ndarray:
    """``v`` (x, y, ...) scaled down so that its horizontal norm is at most ``limit``."""
    n = float(np.hypot(v[0], v[1]))
    return v if n <= limit else v * (limit / n)
