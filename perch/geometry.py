"""Rotations, rigid transforms and frame conversions.

Conventions (``docs/conventions.md``): right-handed frames, metres, radians.
A transform ``T_a_b`` is a 4x4 homogeneous matrix mapping coordinates in
frame ``b`` to frame ``a`` (the pose of ``b`` in ``a``). Quaternions are
``(x, y, z, w)``, scalar last, as in :mod:`scipy.spatial.transform`. Euler
angles are intrinsic z-y'-x'' (yaw, pitch, roll), as ROS ``getRPY``.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

import numpy as np
from numpy.typing import ArrayLike, NDArray

from perch.checks import finite_number, positive
from perch.messages import Attitude, RelativePose

__all__ = [
    "ATTITUDE_EDGE_TOLERANCE_S",
    "R_B_C_DOWNWARD",
    "AttitudeHistory",
    "average_quaternions",
    "check_rotation_matrix",
    "check_transform",
    "interpolate_attitude",
    "invert_transform",
    "pattern_yaw_from_robot_heading",
    "relative_pose_from_transform",
    "rotate_planar",
    "rotate_planar_inverse",
    "rotation_planar",
    "rotation_s_b",
    "transform_from",
    "transform_from_relative_pose",
    "wrap_angle",
    "yaw_from_rotation",
]

#: Rotation of a camera looking straight down, image top = body forward, in
#: the FLU body frame: columns are the camera axes (x right, y down, z optical)
#: in ``b``: x_c = -y_b, y_c = -x_b, z_c = -z_b.
R_B_C_DOWNWARD: NDArray[np.float64] = np.array(
    [[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]
)


def wrap_angle(angle_rad: ArrayLike) -> NDArray[np.float64] | float:
    """Wrap an angle (or array of angles) to (-pi, pi]."""
    if isinstance(angle_rad, float | int) and math.isfinite(angle_rad):  # scalar fast path
        r = math.remainder(float(angle_rad), 2.0 * math.pi)  # in [-pi, pi]
        return math.pi if r <= -math.pi else r
    a = np.asarray(angle_rad, dtype=float)
    wrapped = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    # np.mod rounds to 2 pi for a just above pi (e.g. nextafter(pi, 4)); keep (-pi, pi].
    wrapped = np.where(wrapped <= -np.pi, np.pi, wrapped)
    if wrapped.ndim == 0:
        return float(wrapped)
    return wrapped


def check_rotation_matrix(R: ArrayLike, tol: float = 1e-6) -> NDArray[np.float64]:
    """Return ``R`` as a float (3, 3) array; raise ``ValueError`` if it is not a rotation."""
    M = np.asarray(R, dtype=float)
    if M.shape != (3, 3):
        raise ValueError(f"expected a rotation matrix of shape (3, 3), got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"rotation matrix has non-finite entries: {M.tolist()}")
    if np.abs(M @ M.T - np.eye(3)).max() > tol or np.linalg.det(M) < 0:
        raise ValueError(f"not a proper rotation matrix: {M.tolist()}")
    return M


def check_transform(T: ArrayLike) -> NDArray[np.float64]:
    """Return ``T`` as a float (4, 4) rigid transform; raise ``ValueError`` otherwise."""
    M = np.asarray(T, dtype=float)
    if M.shape != (4, 4):
        raise ValueError(f"expected a transform of shape (4, 4), got shape {M.shape}")
    check_rotation_matrix(M[:3, :3])
    if not np.all(np.isfinite(M[:3, 3])) or not np.allclose(M[3], [0, 0, 0, 1]):
        raise ValueError(f"not a rigid transform: {M.tolist()}")
    return M


def transform_from(R: ArrayLike, t: ArrayLike) -> NDArray[np.float64]:
    """4x4 transform from rotation ``R`` (3, 3) and translation ``t`` (3,)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=float)
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def invert_transform(T: ArrayLike) -> NDArray[np.float64]:
    """Inverse of a rigid transform: ``T_b_a`` from ``T_a_b``."""
    M = np.asarray(T, dtype=float)
    R = M[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ M[:3, 3]
    return out


def rotation_s_b(attitude: Attitude) -> NDArray[np.float64]:
    """``R_s_b``: body (FLU) to stabilized frame from roll and pitch (see :class:`Attitude`).

    ``Ry(pitch) @ Rx(roll)``, the same as SciPy's
    ``Rotation.from_euler("ZYX", [0, pitch, roll])``, written out because it is
    computed for every camera frame and attitude sample.
    """
    cr, sr = math.cos(attitude.roll_rad), math.sin(attitude.roll_rad)
    cp, sp = math.cos(attitude.pitch_rad), math.sin(attitude.pitch_rad)
    return np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])


def yaw_from_rotation(R: ArrayLike) -> float:
    """Yaw (rad, (-pi, pi]) of the intrinsic z-y'-x'' decomposition, as ROS tf2 getRPY."""
    M = np.asarray(R, dtype=float)
    return float(wrap_angle(math.atan2(M[1, 0], M[0, 0])))


def relative_pose_from_transform(T: ArrayLike) -> RelativePose:
    """The 4-DOF view ``(x, y, z, yaw)`` of a transform (roll and pitch dropped)."""
    M = np.asarray(T, dtype=float)
    return RelativePose(
        x_m=float(M[0, 3]), y_m=float(M[1, 3]), z_m=float(M[2, 3]),
        yaw_rad=yaw_from_rotation(M[:3, :3]),
    )


def transform_from_relative_pose(pose: RelativePose) -> NDArray[np.float64]:
    """Level transform (rotation about z only) from a 4-DOF relative pose."""
    c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return transform_from(R, [pose.x_m, pose.y_m, pose.z_m])


def average_quaternions(
    quaternions_xyzw: ArrayLike, weights: ArrayLike | None = None
) -> NDArray[np.float64]:
    """Weighted mean of nearby unit quaternions, paper eq. 3.

    Element-wise weighted mean followed by normalisation (Gramkow 2001), with
    the double-cover fix: each quaternion whose dot product with the reference
    (the one of largest weight) is negative is negated first, since q and -q
    are the same rotation. Accurate for quaternions close to each other; for
    widely spread ones use the eigenvector method (Markley 2007,
    ``scipy.spatial.transform.Rotation.mean``).

    quaternions_xyzw : array-like, shape (n, 4), scalar last.
    weights : array-like, shape (n,), non-negative, not all zero (default: equal).
    Returns a unit quaternion, shape (4,), scalar last, with w >= 0.
    """
    q = np.asarray(quaternions_xyzw, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4 or q.shape[0] == 0:
        raise ValueError(f"expected quaternions of shape (n, 4) with n >= 1, got {q.shape}")
    w = np.ones(len(q)) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (len(q),) or np.any(w < 0) or not np.any(w > 0) or not np.all(np.isfinite(w)):
        raise ValueError(f"weights must be {len(q)} finite non-negative numbers, not all zero: "
                         f"got {w.tolist()}")
    norms = np.linalg.norm(q, axis=1, keepdims=True)
    if not np.all(np.isfinite(q)) or np.any(norms < 1e-9):
        raise ValueError(f"quaternions must be finite and non-zero, got {q.tolist()}")
    q = q / norms
    reference = q[int(np.argmax(w))]
    signs = np.where(q @ reference < 0.0, -1.0, 1.0)
    mean = (signs[:, None] * q * w[:, None]).sum(axis=0) / w.sum()
    norm = np.linalg.norm(mean)
    if norm < 1e-9:
        raise ValueError("quaternions cancel out; they are not close enough to average")
    mean /= norm
    return mean if mean[3] >= 0 else -mean


def rotation_planar(yaw_rad: float) -> NDArray[np.float64]:
    """The 2x2 rotation by ``yaw_rad`` about z (counter-clockwise seen from above):
    ``[[c, -s], [s, c]]``."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s], [s, c]])


def rotate_planar(x: float, y: float, yaw_rad: float) -> tuple[float, float]:
    """``(x, y)`` turned by ``yaw_rad`` about z (counter-clockwise seen from above):
    ``(c x - s y, s x + c y)``. With ``yaw_rad`` the yaw of frame ``b`` in ``a``, it maps
    b-coordinates of a vector to a-coordinates (e.g. a velocity in ``s`` to ``w``).

    Written out with plain floats and this evaluation order (not a matrix product, which
    may round differently in the last bit): simulator runs stay bit-identical.
    """
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * x - s * y, s * x + c * y


def rotate_planar_inverse(x: float, y: float, yaw_rad: float) -> tuple[float, float]:
    """``(x, y)`` turned by ``-yaw_rad`` about z: ``(c x + s y, -s x + c y)``, the inverse
    of :func:`rotate_planar` (a-coordinates to b-coordinates, e.g. a velocity in ``w`` to
    ``s``). Plain floats, fixed evaluation order, as :func:`rotate_planar`."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * x + s * y, -s * x + c * y


def pattern_yaw_from_robot_heading(heading_rad: float) -> float:
    """The yaw of the pattern frame ``p`` from the ground robot's heading (both CCW from
    the same x axis): ``heading_rad - pi/2``, since pattern +y is the robot's forward
    direction (``docs/conventions.md``). Not wrapped."""
    return heading_rad - 0.5 * math.pi


#: Two times closer than this (s) are the same sample time.
ATTITUDE_EDGE_TOLERANCE_S = 1e-9


def interpolate_attitude(times_s: list[float], history: list[Attitude] | deque[Attitude],
                         t_s: float) -> Attitude | None:
    """Roll and pitch at ``t_s``, linear between the two samples around it.

    times_s : increasing sample times (s), ``times_s[i] == history[i].t_s`` (any one
        clock: the simulator's, or an autopilot's boot clock).
    Returns None if ``t_s`` is not finite or lies outside
    ``[times_s[0], times_s[-1]]``. The result's ``t_s`` is ``t_s``.
    """
    if not times_s or not math.isfinite(t_s):
        return None
    tolerance = ATTITUDE_EDGE_TOLERANCE_S
    if t_s < times_s[0] - tolerance or t_s > times_s[-1] + tolerance:
        return None
    i = bisect.bisect_left(times_s, t_s)
    if i >= len(times_s):
        i = len(times_s) - 1
    if i == 0 or abs(times_s[i] - t_s) <= ATTITUDE_EDGE_TOLERANCE_S:
        a = history[i]
        return Attitude(t_s=t_s, roll_rad=a.roll_rad, pitch_rad=a.pitch_rad)
    a, b = history[i - 1], history[i]
    u = (t_s - a.t_s) / (b.t_s - a.t_s)
    return Attitude(t_s=t_s, roll_rad=a.roll_rad + u * (b.roll_rad - a.roll_rad),
                    pitch_rad=a.pitch_rad + u * (b.pitch_rad - a.pitch_rad))


class AttitudeHistory:
    """The recent roll and pitch samples of one clock, for the attitude at an image's time.

    Both autopilot adapters keep one (the simulated one on the simulator's clock, the
    MAVLink one on the autopilot's boot clock, which it converts to and from its own
    clock and clears on a reboot). Samples enter in increasing time; those older than
    ``horizon_s`` before the newest are dropped (in batches: once the oldest is more
    than ``trim_slack_s`` past the horizon, so the list is not shifted every sample).
    Not thread-safe: an adapter that appends from a reader thread holds its own lock.

    horizon_s : how much history is kept (s, > 0, finite).
    trim_slack_s : how far past the horizon the oldest sample may be before a trim (s, >= 0).
    """

    def __init__(self, horizon_s: float, trim_slack_s: float = 1.0) -> None:
        self.horizon_s = positive("AttitudeHistory.horizon_s", horizon_s)
        self.trim_slack_s = finite_number("AttitudeHistory.trim_slack_s", trim_slack_s,
                                          minimum=0.0)
        self._times_s: list[float] = []
        self._samples: list[Attitude] = []

    def append(self, attitude: Attitude) -> bool:
        """Take ``attitude`` at its time ``attitude.t_s`` (this history's clock) if it is
        newer than the newest sample by more than :data:`ATTITUDE_EDGE_TOLERANCE_S`;
        True if taken, False if not (a repeat, or an older sample: nothing changes)."""
        t_s = attitude.t_s
        times = self._times_s
        if times and not t_s > times[-1] + ATTITUDE_EDGE_TOLERANCE_S:
            return False
        times.append(t_s)
        self._samples.append(attitude)
        horizon = t_s - self.horizon_s
        if times[0] < horizon - self.trim_slack_s:
            k = bisect.bisect_left(times, horizon)
            del times[:k]
            del self._samples[:k]
        return True

    def at(self, t_s: float) -> Attitude | None:
        """Roll and pitch at ``t_s`` (this history's clock), linear between the samples
        around it, stamped ``t_s``; None outside the kept samples or for a non-finite
        ``t_s`` (:func:`interpolate_attitude`)."""
        return interpolate_attitude(self._times_s, self._samples, t_s)

    @property
    def latest(self) -> Attitude | None:
        """The newest sample (None if empty)."""
        return self._samples[-1] if self._samples else None

    @property
    def times_s(self) -> tuple[float, ...]:
        """The kept samples' times (s, increasing)."""
        return tuple(self._times_s)

    @property
    def samples(self) -> tuple[Attitude, ...]:
        """The kept samples, oldest first."""
        return tuple(self._samples)

    def clear(self) -> None:
        """Drop every sample (e.g. when the clock restarted)."""
        self._times_s.clear()
        self._samples.clear()

    def __len__(self) -> int:
        return len(self._samples)
