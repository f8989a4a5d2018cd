"""Rendered camera views with ground truth, for the experiments and benchmarks.

A view puts the UAV at ``(x, y, height, yaw)`` in the pattern frame ``p``
(the commanded view, ``T_p_s``) with a body attitude (FLU roll and pitch) and
renders what the camera sees of the platform over the ground
(:class:`perch.sim.render.Renderer`). The truth that comes with it is
``T_s_p``, the pattern in the stabilized frame (the estimator's output).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from perch.camera import CameraModel
from perch.geometry import invert_transform, rotation_s_b, transform_from
from perch.messages import Attitude
from perch.pattern import PAPER_PATTERN, Pattern
from perch.sim.render import Renderer

__all__ = ["PLATFORM_HEIGHT_M", "View", "ViewRenderer", "pattern_in_view", "yaw_error_rad"]

#: Height of the platform top (the pattern frame's origin) above the ground, m.
PLATFORM_HEIGHT_M = 0.4


@dataclass(frozen=True)
class View:
    """One rendered frame and its truth.

    image : (H, W) uint8 gray image.
    attitude : the body's roll and pitch (FLU) given to the estimator.
    T_s_p : (4, 4) true pose of the pattern in the stabilized frame.
    height_m : height of the UAV above the pattern.
    """

    image: NDArray[np.uint8]
    attitude: Attitude
    T_s_p: NDArray[np.float64]
    height_m: float


def _T_w_p(yaw_rad: float = 0.3) -> NDArray[np.float64]:
    return transform_from(Rotation.from_euler("z", yaw_rad).as_matrix(),
                          [2.0, -1.0, PLATFORM_HEIGHT_M])


class ViewRenderer:
    """Renders views of the pattern (one renderer, textures built once).

    camera : the camera model (default: the paper's, looking down).
    pattern : the pattern on the platform (default: Table 1).
    """

    def __init__(self, camera: CameraModel | None = None,
                 pattern: Pattern = PAPER_PATTERN) -> None:
        self.camera = camera if camera is not None else CameraModel.paper_default()
        self.pattern = pattern
        self.renderer = Renderer(self.camera, pattern)
        self.T_w_p = _T_w_p()

    def T_p_s(self, height_m: float, x_m: float, y_m: float, yaw_rad: float
              ) -> NDArray[np.float64]:
        return transform_from(Rotation.from_euler("z", yaw_rad).as_matrix(),
                              [x_m, y_m, height_m])

    def render(self, height_m: float, *, x_m: float = 0.0, y_m: float = 0.0,
               yaw_rad: float = 0.0, roll_rad: float = 0.0, pitch_rad: float = 0.0,
               noise_sigma: float = 0.0, seed: int = 0, t_s: float = 0.0) -> View:
        """The UAV at ``(x_m, y_m, height_m, yaw_rad)`` in ``p`` with FLU roll and pitch
        (rad); sensor noise of ``noise_sigma`` gray levels drawn from ``seed``."""
        attitude = Attitude(t_s, roll_rad, pitch_rad)
        T_p_s = self.T_p_s(height_m, x_m, y_m, yaw_rad)
        T_s_b = transform_from(rotation_s_b(attitude), [0.0, 0.0, 0.0])
        T_w_b = self.T_w_p @ T_p_s @ T_s_b
        rng = np.random.default_rng(seed)
        image = self.renderer.render_from_body(T_w_b, self.T_w_p, rng=rng,
                                               noise_sigma=noise_sigma)
        return View(image, attitude, invert_transform(T_p_s), height_m)

    def pattern_in_view(self, height_m: float, x_m: float, y_m: float, yaw_rad: float,
                        roll_rad: float, pitch_rad: float, margin_px: float = 5.0) -> bool:
        """True when the whole pattern projects inside the image (``margin_px`` inside)."""
        return pattern_in_view(self.camera, self.pattern, height_m, x_m, y_m, yaw_rad,
                               roll_rad, pitch_rad, margin_px)


def pattern_in_view(camera: CameraModel, pattern: Pattern, height_m: float, x_m: float,
                    y_m: float, yaw_rad: float, roll_rad: float, pitch_rad: float,
                    margin_px: float = 5.0) -> bool:
    """True when the pattern's bounding box projects inside the image, ``margin_px``
    from its edges, for the UAV at ``(x_m, y_m, height_m, yaw_rad)`` in ``p`` with
    FLU roll and pitch (rad)."""
    att = Attitude(0.0, roll_rad, pitch_rad)
    T_p_s = transform_from(Rotation.from_euler("z", yaw_rad).as_matrix(), [x_m, y_m, height_m])
    T_p_c = T_p_s @ transform_from(rotation_s_b(att), [0, 0, 0]) @ camera.T_b_c
    T_c_p = invert_transform(T_p_c)
    x0, y0, x1, y1 = pattern.bounds_m()
    corners = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]])
    P = corners @ T_c_p[:3, :3].T + T_c_p[:3, 3]
    if np.any(P[:, 2] <= 0.05):
        return False
    px = camera.project(P)
    return bool(np.all((px >= margin_px) & (px <= [camera.width_px - 1 - margin_px,
                                                    camera.height_px - 1 - margin_px])))


def yaw_error_rad(a_rad: float, b_rad: float) -> float:
    """|a - b| wrapped to [0, pi]."""
    return abs(math.remainder(a_rad - b_rad, 2 * math.pi))
