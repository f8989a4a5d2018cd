"""Fusion of the markers into one pattern pose ``T_s_p``.

- :func:`fuse_paper`: the paper's eq. 2 to 4 over per-marker estimates: mean
  x and y (erratum: the paper prints sums), area-weighted z, area-weighted
  quaternion mean with the double-cover fix, yaw of the mean.
- :func:`fit_level_pattern`: one joint fit over all corners of all used
  markers with gravity known from the attitude: the pattern is level in
  ``s``, so only its position and yaw are unknown (4 DOF). A closed-form
  2D similarity on the ground-plane ray slopes gives the start, and a few
  Gauss-Newton steps minimise the reprojection error (in undistorted
  pixels). No IPPE ambiguity can enter: roll and pitch are not estimated.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from perch.camera import CameraModel
from perch.geometry import average_quaternions, transform_from

__all__ = ["fit_level_pattern", "fuse_paper", "level_transform", "reprojection_rms_px"]


def level_transform(yaw_rad: float, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
    """The level transform (4, 4): rotation ``yaw_rad`` about z, translation ``t_s`` (3,)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    x, y, z = np.asarray(t_s, dtype=np.float64).reshape(3).tolist()
    return np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z], [0.0, 0.0, 0.0, 1.0]])


def fuse_paper(T_s_p_list: list[NDArray[np.float64]], areas_px: list[float]
               ) -> NDArray[np.float64]:
    """Paper eq. 2-4: per-marker pattern poses (4, 4) and their image areas -> T_s_p."""
    positions = np.array([T[:3, 3] for T in T_s_p_list])
    weights = np.asarray(areas_px, dtype=float)
    xy = positions[:, :2].mean(axis=0)
    z = float((positions[:, 2] * weights).sum() / weights.sum())
    quats = Rotation.from_matrix(np.array([T[:3, :3] for T in T_s_p_list])).as_quat()
    q = average_quaternions(quats, weights)
    return transform_from(Rotation.from_quat(q).as_matrix(), [xy[0], xy[1], z])


def _normalized(camera: CameraModel, pixels: NDArray[np.float64]) -> NDArray[np.float64]:
    """Undistorted normalized image coordinates (n, 2) of pixels (n, 2)."""
    pts = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
    return np.asarray(cv2.undistortPoints(pts, camera.camera_matrix, camera.distortion)
                      .reshape(-1, 2))


def fit_level_pattern(points_p: NDArray[np.float64], pixels: NDArray[np.float64],
                      camera: CameraModel, T_s_c: NDArray[np.float64],
                      iterations: int = 3) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Level pattern pose from corner correspondences and the camera's attitude.

    points_p : (n, 3) corner positions in ``p`` (z = 0), n >= 2.
    pixels : (n, 2) their image positions, pixels.
    T_s_c : (4, 4) camera pose in ``s``.
    Returns ``(T_s_p, residuals_px)``: the pattern pose (rotation about s z
    only) and per-point reprojection residuals (n,), undistorted pixels.
    """
    X = np.asarray(points_p, dtype=float)[:, :2]
    n = len(X)
    rays_c = np.ones((n, 3))
    rays_c[:, :2] = _normalized(camera, pixels)
    R_s_c = T_s_c[:3, :3]
    c_s = T_s_c[:3, 3]
    rays_s = rays_c @ R_s_c.T
    if not rays_s[:, 2].max() < -1e-6:  # also for NaN
        if not np.isfinite(rays_s).all():
            raise ValueError("corner pixels must be finite numbers")
        raise ValueError("a corner's ray does not point below the horizon")
    # A corner P = R X + t (level pattern, so P_z = t_z) seen from the camera
    # centre c along a ray of slope u = (P - c)_xy / (P - c)_z. With
    # d = t_z - c_z < 0 (pattern below the camera):
    #   u = (1/d) R2(yaw) X + (t_xy - c_xy) / d,
    # a 2D similarity u = [[a, -b], [b, a]] X + tau, linear in (a, b, tau).
    u = rays_s[:, :2] / rays_s[:, 2:3]
    A_pinv, Xh = _similarity_design(X)
    a, b, tau_x, tau_y = (A_pinv @ u.reshape(-1)).tolist()
    scale = math.hypot(a, b)
    if not scale > 0:
        raise ValueError("degenerate corner configuration")
    d = -1.0 / scale
    yaw = math.atan2(b * d, a * d)
    t = np.array([c_s[0] + tau_x * d, c_s[1] + tau_y * d, c_s[2] + d])
    # Gauss-Newton on the reprojection error in normalized coordinates. The
    # closed form is already close, so few iterations are needed.
    f = math.sqrt(camera.camera_matrix[0, 0] * camera.camera_matrix[1, 1])
    measured = rays_c[:, :2]
    R_c_s = R_s_c.T
    D = np.empty((n, 4, 3))  # d P_c / d (yaw, tx, ty, tz) per point
    D[:, 1:, :] = R_c_s.T  # d P_c / d t_j = column j of R_c_s
    J = np.empty((2 * n, 4))
    r = np.empty(2 * n)
    Rz = np.zeros((3, 3))
    Rz[2, 2] = 1.0
    dRz = np.zeros((3, 3))
    for _ in range(iterations):
        cy, sy = math.cos(yaw), math.sin(yaw)
        Rz[0, 0], Rz[0, 1], Rz[1, 0], Rz[1, 1] = cy, -sy, sy, cy
        dRz[0, 0], dRz[0, 1], dRz[1, 0], dRz[1, 1] = -sy, -cy, cy, -sy
        P_c = (Xh @ Rz.T + (t - c_s)) @ R_c_s.T
        inv_z = 1.0 / P_c[:, 2]
        proj = P_c[:, :2] * inv_z[:, None]
        np.subtract(proj[:, 0], measured[:, 0], out=r[:n])
        np.subtract(proj[:, 1], measured[:, 1], out=r[n:])
        D[:, 0, :] = Xh @ (R_c_s @ dRz).T
        J[:n] = (D[:, :, 0] - proj[:, 0:1] * D[:, :, 2]) * inv_z[:, None]
        J[n:] = (D[:, :, 1] - proj[:, 1:2] * D[:, :, 2]) * inv_z[:, None]
        # The normal equations (4 x 4, symmetric positive definite for n >= 2 points
        # not on one ray): OpenCV's Cholesky, a tenth of np.linalg.solve's overhead.
        # the right-hand side as a column: OpenCV 5 takes a 1-D array as one row
        ok, step_col = cv2.solve(J.T @ J, -(J.T @ r).reshape(-1, 1), flags=cv2.DECOMP_CHOLESKY)
        if not ok:
            raise ValueError("degenerate corner configuration")
        step = step_col.ravel()
        yaw += float(step[0])
        t = t + step[1:]
        # The closed form is within about 1e-4 (m, rad) and each step squares the
        # error: the second step is under 1e-7 (measured on the benchmark's
        # sequences), after which a third changes nothing above 1e-12.
        if max(map(abs, step.tolist())) < 1e-7:
            break
    cy, sy = math.cos(yaw), math.sin(yaw)
    Rz[0, 0], Rz[0, 1], Rz[1, 0], Rz[1, 1] = cy, -sy, sy, cy
    P_c = (Xh @ Rz.T + (t - c_s)) @ R_c_s.T
    e = P_c[:, :2] / P_c[:, 2:3] - measured
    residuals = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1]) * f  # np.linalg.norm(axis=1)
    return level_transform(yaw, t), residuals


#: The design matrices of the closed-form start, by pattern points (a few layouts per run).
_DESIGN_CACHE: dict[bytes, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}


def _similarity_design(X: NDArray[np.float64]
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The least-squares solution operator (4, 2 n) of the 2D similarity
    ``u = [[a, -b], [b, a]] X + tau`` in ``(a, b, tau_x, tau_y)`` (the pseudo-inverse
    of its design matrix, rows interleaved: u_x, u_y per point), and the points with
    z = 0 (n, 3); cached by the points (read-only arrays)."""
    key = X.tobytes()
    cached = _DESIGN_CACHE.get(key)
    if cached is not None and len(cached[1]) == len(X):
        return cached
    n = len(X)
    A = np.zeros((2 * n, 4))
    A[0::2] = np.column_stack([X[:, 0], -X[:, 1], np.ones(n), np.zeros(n)])
    A[1::2] = np.column_stack([X[:, 1], X[:, 0], np.zeros(n), np.ones(n)])
    A_pinv: NDArray[np.float64] = np.asarray(np.linalg.pinv(A), dtype=np.float64)
    Xh = np.column_stack([X, np.zeros(n)])
    A_pinv.setflags(write=False)
    Xh.setflags(write=False)
    if len(_DESIGN_CACHE) < 4096:
        _DESIGN_CACHE[key] = (A_pinv, Xh)
    return A_pinv, Xh


def reprojection_rms_px(T_c_p: NDArray[np.float64], points_p: NDArray[np.float64],
                        pixels: NDArray[np.float64], camera: CameraModel) -> float:
    """RMS reprojection error (pixels, with distortion) of points under ``T_c_p``."""
    rvec = cv2.Rodrigues(T_c_p[:3, :3])[0]
    projected, _ = cv2.projectPoints(np.asarray(points_p, dtype=np.float64).reshape(-1, 1, 3),
                                     rvec, T_c_p[:3, 3], camera.camera_matrix, camera.distortion)
    diff = projected.reshape(-1, 2) - np.asarray(pixels).reshape(-1, 2)
    return float(np.sqrt((diff**2).sum(axis=1).mean()))
