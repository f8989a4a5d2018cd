"""Which UAV follows which robot: an optimal assignment over costs.

:func:`assign_robots` solves the linear assignment problem (SciPy's
``linear_sum_assignment``, the Hungarian method's modern form): each UAV gets one robot,
no robot two UAVs, and the sum of the costs is the smallest possible. The default cost
(:func:`distance_costs`) is the horizontal distance from each UAV to each robot, so the
fleet flies the least total distance to its robots; any other cost (time to reach,
battery) is a matrix of the same shape.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

__all__ = ["Assignment", "assign_robots", "distance_costs"]


@dataclass(frozen=True)
class Assignment:
    """robot_of : for UAV ``i``, the index of its robot. cost : the sum of the costs."""

    robot_of: tuple[int, ...]
    cost: float


def _positions(name: str, value: ArrayLike) -> NDArray[np.float64]:
    array = np.asarray(value, dtype=float)
    if array.ndim != 2 or array.shape[1] not in (2, 3) or not len(array):
        raise ValueError(f"{name} must be a list of (x, y) or (x, y, z) positions, "
                         f"got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array.tolist()!r}")
    return array[:, :2]


def distance_costs(uavs_xy_m: ArrayLike, robots_xy_m: ArrayLike) -> NDArray[np.float64]:
    """Horizontal distance (m) from each UAV (rows) to each robot (columns), shape
    (n_uavs, n_robots); positions ``(x, y)`` or ``(x, y, z)`` in one level frame."""
    uavs, robots = _positions("uavs_xy_m", uavs_xy_m), _positions("robots_xy_m", robots_xy_m)
    return np.asarray(np.linalg.norm(uavs[:, None, :] - robots[None, :, :], axis=2))


def assign_robots(costs: ArrayLike) -> Assignment:
    """The assignment of UAVs (rows) to robots (columns) of least total cost.

    costs : (n_uavs, n_robots), n_uavs <= n_robots (a robot may stay unfollowed); finite,
        or ``inf`` for a pair that must not be assigned. ValueError naming the problem
        for more UAVs than robots, NaN, a negative cost, or no assignment avoiding inf.
    """
    matrix = np.asarray(costs, dtype=float)
    if matrix.ndim != 2 or 0 in matrix.shape:
        raise ValueError(f"costs must be a (UAVs, robots) matrix, got shape {matrix.shape}")
    n_uavs, n_robots = matrix.shape
    if n_uavs > n_robots:
        raise ValueError(f"{n_uavs} UAVs and {n_robots} robots: each UAV needs its own robot")
    if np.any(np.isnan(matrix)) or np.any(matrix < 0):
        raise ValueError(f"costs must be >= 0 (inf: not allowed), got {matrix.tolist()!r}")
    try:
        rows, cols = linear_sum_assignment(matrix)
    except ValueError:  # SciPy: "cost matrix is infeasible"
        raise ValueError("no assignment avoids the pairs that are not allowed (inf)") from None
    order = np.argsort(rows)
    total = float(matrix[rows, cols].sum())
    if not math.isfinite(total):
        raise ValueError("no assignment avoids the pairs that are not allowed (inf)")
    return Assignment(tuple(int(c) for c in cols[order]), total)
