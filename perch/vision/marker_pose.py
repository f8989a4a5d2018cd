"""Per-marker pose with IPPE and the gravity check against the flip.

A square marker seen nearly head-on has two IPPE solutions of almost equal
reprojection error, mirror images of each other about the line of sight; a
detector that keeps the "best" one flips between them (the 180 degree flips
of the ROS fiducials package, the roll/pitch outliers of figures 10-11 of the
paper). Both solutions come from ``cv2.solvePnPGeneric`` and the one whose
marker normal is closer to the stabilized frame's up axis (the platform is
level) is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from perch.camera import CameraModel
from perch.pattern import Marker

__all__ = ["MarkerSolution", "solve_marker"]


@dataclass(frozen=True)
class MarkerSolution:
    """The kept IPPE solution of one marker.

    T_s_i : (4, 4) marker pose in the stabilized frame.
    T_s_p : (4, 4) the pattern pose it implies (``T_s_i @ T_i_p``).
    tilt_rad : angle between the marker normal and the s up axis.
    reprojection_error_px : RMS over the 4 corners.
    flipped : True when the kept solution was IPPE's second-best by
        reprojection error (the gravity check overruled it).
    """

    T_s_i: NDArray[np.float64]
    T_s_p: NDArray[np.float64]
    tilt_rad: float
    reprojection_error_px: float
    flipped: bool


def solve_marker(marker: Marker, corners_px: NDArray[np.float64], camera: CameraModel,
                 T_s_c: NDArray[np.float64]) -> MarkerSolution | None:
    """Both IPPE solutions for one marker; keep the one that agrees with gravity.

    corners_px : (4, 2) image corners, ArUco order. T_s_c : camera pose in ``s``.
    Returns None when OpenCV finds no usable solution: none, none in front of
    the camera, or none finite (IPPE_SQUARE returns NaN with success for some
    exactly square, axis-aligned views; such a solution is dropped, not kept).
    """
    ok, rvecs, tvecs, errors = cv2.solvePnPGeneric(
        marker.corners_i(), corners_px.reshape(4, 1, 2), camera.camera_matrix, camera.distortion,
        flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok or len(rvecs) == 0:
        return None
    best: tuple[float, int, NDArray[np.float64]] | None = None
    for k, (rvec, tvec) in enumerate(zip(rvecs, tvecs, strict=True)):
        if not (np.isfinite(rvec).all() and np.isfinite(tvec).all()):
            continue
        T_c_i = np.eye(4)
        T_c_i[:3, :3] = cv2.Rodrigues(rvec)[0]
        T_c_i[:3, 3] = tvec.ravel()
        if T_c_i[2, 3] <= 0:
            continue  # behind the camera
        T_s_i = T_s_c @ T_c_i
        cos_tilt = float(np.clip(T_s_i[2, 2], -1.0, 1.0))
        if best is None or cos_tilt > best[0]:
            best = (cos_tilt, k, T_s_i)
    if best is None:
        return None
    cos_tilt, k, T_s_i = best
    T_i_p = np.eye(4)
    T_i_p[:3, 3] = [-marker.x_m, -marker.y_m, 0.0]
    error = float(np.asarray(errors).ravel()[k]) if errors is not None else math.nan
    return MarkerSolution(
        T_s_i=T_s_i,
        T_s_p=T_s_i @ T_i_p,
        tilt_rad=math.acos(cos_tilt),
        reprojection_error_px=error,
        flipped=k != 0,
    )
