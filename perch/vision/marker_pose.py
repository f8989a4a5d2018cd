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
from functools import lru_cache
from typing import Any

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
        _square_corners_i(marker.side_m), corners_px.reshape(4, 1, 2), camera.camera_matrix,
        camera.distortion, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok or len(rvecs) == 0:
        return None
    # The tilt of each solution from the bottom row of R_s_c and the marker's normal
    # in c; the 4 x 4 transform only for the one kept (the same product as before).
    up_c = T_s_c[2, :3]
    best: tuple[float, int, NDArray[Any], NDArray[Any]] | None = None
    for k, (rvec, tvec) in enumerate(zip(rvecs, tvecs, strict=True)):
        values = rvec.ravel().tolist() + tvec.ravel().tolist()
        # tvec[2] <= 0: behind the camera (also False for NaN, dropped below).
        if not values[5] > 0 or not all(map(math.isfinite, values)):
            continue
        R_c_i = cv2.Rodrigues(rvec)[0]
        cos_tilt = float(up_c @ R_c_i[:, 2])
        if best is None or cos_tilt > best[0]:
            best = (cos_tilt, k, R_c_i, tvec)
    if best is None:
        return None
    _, k, R_c_i, tvec = best
    T_c_i = _EYE4.copy()
    T_c_i[:3, :3] = R_c_i
    T_c_i[:3, 3] = tvec.ravel()
    T_s_i = T_s_c @ T_c_i
    cos_tilt = min(max(float(T_s_i[2, 2]), -1.0), 1.0)
    error = float(np.asarray(errors).ravel()[k]) if errors is not None else math.nan
    return MarkerSolution(
        T_s_i=T_s_i,
        T_s_p=T_s_i @ _translation_i_p(marker.x_m, marker.y_m),
        tilt_rad=math.acos(cos_tilt),
        reprojection_error_px=error,
        flipped=k != 0,
    )


_EYE4 = np.eye(4)


@lru_cache(maxsize=256)
def _square_corners_i(side_m: float) -> NDArray[np.float64]:
    """:meth:`Marker.corners_i` of a marker of this side, computed once (read-only)."""
    h = side_m / 2.0
    corners = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    corners.setflags(write=False)
    return corners


@lru_cache(maxsize=256)
def _translation_i_p(x_m: float, y_m: float) -> NDArray[np.float64]:
    """``T_i_p`` of a marker centred at (x_m, y_m, 0) in ``p``, computed once (read-only)."""
    T_i_p = np.eye(4)
    T_i_p[:3, 3] = [-x_m, -y_m, 0.0]
    T_i_p.setflags(write=False)
    return T_i_p
