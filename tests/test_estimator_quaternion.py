"""The per-marker quaternions (``MarkerPose.quaternion_xyzw``) without SciPy's call
overhead: :func:`perch.vision.marker_pose.quaternion_xyzw_from_matrix` must give
SciPy's quaternion to the bit, on every branch of Markley's method (the trace or
one of the three diagonal entries largest)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from perch.vision.marker_pose import quaternion_xyzw_from_matrix


def _scipy(R: np.ndarray) -> tuple[float, ...]:
    return tuple(Rotation.from_matrix(R, assume_valid=True).as_quat().tolist())


def test_random_rotations_match_scipy_to_the_bit():
    matrices = Rotation.random(3000, random_state=np.random.default_rng(0)).as_matrix()
    branches = set()
    for R in matrices:
        assert quaternion_xyzw_from_matrix(R) == _scipy(R)
        branches.add(int(np.argmax([R[0, 0], R[1, 1], R[2, 2], np.trace(R)])))
    assert branches == {0, 1, 2, 3}


@pytest.mark.parametrize("axis", ["x", "y", "z"])
@pytest.mark.parametrize("angle_rad", [0.0, 1e-9, math.pi / 2, math.pi - 1e-9, math.pi])
def test_special_rotations_match_scipy(axis, angle_rad):
    R = Rotation.from_euler(axis, angle_rad).as_matrix()
    q = quaternion_xyzw_from_matrix(R)
    assert q == _scipy(R)
    assert math.isclose(sum(c * c for c in q), 1.0, rel_tol=1e-15)
