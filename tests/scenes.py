"""Rendered test scenes with ground truth, shared by the estimator tests."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from perch.camera import CameraModel
from perch.geometry import invert_transform, rotation_s_b, transform_from
from perch.messages import Attitude
from perch.sim.render import Renderer

PLATFORM_HEIGHT_M = 0.4


@lru_cache(maxsize=4)
def renderer(camera: CameraModel | None = None) -> Renderer:
    return Renderer(camera or CameraModel.paper_default())


@dataclass(frozen=True)
class View:
    image: NDArray[np.uint8]
    attitude: Attitude
    T_s_p: NDArray[np.float64]  # truth
    height_m: float


def T_w_p_default(yaw_rad: float = 0.3) -> NDArray[np.float64]:
    return transform_from(Rotation.from_euler("z", yaw_rad).as_matrix(),
                          [2.0, -1.0, PLATFORM_HEIGHT_M])


def render_view(height_m: float, *, x_m: float = 0.0, y_m: float = 0.0, yaw_rad: float = 0.0,
                roll_rad: float = 0.0, pitch_rad: float = 0.0, noise_sigma: float = 0.0,
                seed: int = 0, camera: CameraModel | None = None,
                T_w_p: NDArray[np.float64] | None = None, t_s: float = 0.0) -> View:
    """The UAV at ``(x, y, height, yaw)`` in the pattern frame with a given FLU attitude."""
    r = renderer(camera)
    T_w_p = T_w_p_default() if T_w_p is None else T_w_p
    attitude = Attitude(t_s, roll_rad, pitch_rad)
    T_p_s = transform_from(Rotation.from_euler("z", yaw_rad).as_matrix(), [x_m, y_m, height_m])
    T_s_b = transform_from(rotation_s_b(attitude), [0.0, 0.0, 0.0])
    T_w_b = T_w_p @ T_p_s @ T_s_b
    rng = np.random.default_rng(seed)
    image = r.render_from_body(T_w_b, T_w_p, rng=rng, noise_sigma=noise_sigma)
    return View(image, attitude, invert_transform(T_p_s), height_m)


def yaw_error_rad(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2 * math.pi))
