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

__all__ = ["MarkerSolution", "quaternion_xyzw_from_matrix", "solve_marker"]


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


def quaternion_xyzw_from_matrix(R: NDArray[np.float64]) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w), scalar last, of a rotation matrix (3, 3).

    The same arithmetic as SciPy's ``Rotation.from_matrix(R, assume_valid=True)
    .as_quat()`` (Markley 2008: the largest of the diagonal and the trace chooses the
    formula; equal to the bit on 20 000 random rotations), in plain Python: SciPy's
    call costs about 20 times more for the few markers of a frame. ``R`` must be a
    rotation (no orthogonalisation), e.g. a product of Rodrigues matrices.
    """
    M = R.tolist()
    trace = M[0][0] + M[1][1] + M[2][2]
    decision = (M[0][0], M[1][1], M[2][2], trace)
    choice = max(range(4), key=decision.__getitem__)  # the first largest, as np.argmax
    q = [0.0, 0.0, 0.0, 0.0]
    if choice != 3:
        i = choice
        j = (i + 1) % 3
        k = (j + 1) % 3
        q[i] = 1 - trace + 2 * M[i][i]
        q[j] = M[j][i] + M[i][j]
        q[k] = M[k][i] + M[i][k]
        q[3] = M[k][j] - M[j][k]
    else:
        q[0] = M[2][1] - M[1][2]
        q[1] = M[0][2] - M[2][0]
        q[2] = M[1][0] - M[0][1]
        q[3] = 1 + trace
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)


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
