"""How the UAVs of a fleet keep apart, and who lands first: the rule and its checks.

The rule (``docs/fleet.md``): **altitude layers with priorities.**

- UAV ``k`` (priority ``k``, 0 the highest) cruises — takes off to, follows and
  waits at — its own layer, ``base_m + k * spacing_m`` above its robot's platform;
  ``spacing_m`` is at least the minimum separation (2 m), so two UAVs over the same
  point are still that far apart, whatever their robots do (crossing paths, one
  passing under another: fleet-follow, fleet-swap).
- A UAV leaves its layer only downwards, to land, and only when no UAV with a lower
  layer (a higher priority) is still to land within ``conflict_radius_m`` of its landing
  point (:func:`landing_order`): the lower layer lands first, so a descending UAV never
  passes through a layer that is busy below it.
- When a UAV fails (it lost its robot, its link, or landed elsewhere), the others keep
  their layers and its layer stays reserved; the landing order skips it.

:class:`SeparationMonitor` measures what the rule achieved in a run: the closest
approach of any two UAVs and every time two came closer than the minimum.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["AltitudeLayers", "SeparationMonitor", "SeparationViolation", "landing_order"]


@dataclass(frozen=True)
class AltitudeLayers:
    """Cruise heights above the own platform (m): ``base_m + k * spacing_m`` for priority
    ``k``; ``spacing_m`` >= ``min_separation_m`` (ValueError otherwise), and no layer above
    ``max_height_m`` (the markers' range: :meth:`height_m` raises past it)."""

    base_m: float = 2.5
    spacing_m: float = 2.0
    min_separation_m: float = 2.0
    max_height_m: float = 8.0

    def __post_init__(self) -> None:
        for name in ("base_m", "spacing_m", "min_separation_m", "max_height_m"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"AltitudeLayers.{name} must be a positive number, "
                                 f"got {value!r}")
        if self.spacing_m < self.min_separation_m:
            raise ValueError(f"AltitudeLayers.spacing_m {self.spacing_m:g} m is under the "
                             f"{self.min_separation_m:g} m minimum separation")

    def height_m(self, priority: int) -> float:
        """The layer of priority ``priority`` (0: the lowest layer)."""
        if not isinstance(priority, int) or isinstance(priority, bool) or priority < 0:
            raise ValueError(f"priority must be a whole number >= 0, got {priority!r}")
        height = self.base_m + priority * self.spacing_m
        if height > self.max_height_m + 1e-9:
            raise ValueError(f"priority {priority}: its layer {height:g} m is above the "
                             f"{self.max_height_m:g} m the markers are seen from; use a "
                             f"smaller spacing_m or fewer UAVs")
        return height

    def heights_m(self, count: int) -> tuple[float, ...]:
        """The layers of ``count`` UAVs, priority 0 first."""
        return tuple(self.height_m(k) for k in range(count))


def landing_order(landing_xy_m: ArrayLike, conflict_radius_m: float = 2.0
                  ) -> tuple[tuple[int, ...], ...]:
    """Who waits for whom to land: for UAV ``i`` (priority ``i``, in that order), the
    UAVs of higher priority (lower index) whose landing points lie within
    ``conflict_radius_m`` of its own; it descends only once all of them have landed (or
    failed). Landing points ``(x, y)`` in one level frame, m."""
    points = np.asarray(landing_xy_m, dtype=float)
    if points.ndim != 2 or points.shape[1] < 2 or not np.all(np.isfinite(points)):
        raise ValueError(f"landing_xy_m must be finite (x, y) points, got {points.tolist()!r}")
    if not (math.isfinite(conflict_radius_m) and conflict_radius_m >= 0):
        raise ValueError(f"conflict_radius_m must be >= 0, got {conflict_radius_m!r}")
    waits = []
    for i in range(len(points)):
        waits.append(tuple(j for j in range(i) if float(np.linalg.norm(
            points[i, :2] - points[j, :2])) < conflict_radius_m))
    return tuple(waits)


@dataclass(frozen=True)
class SeparationViolation:
    """Two UAVs (indices ``a`` < ``b``) closer than the minimum from ``t_start_s`` to
    ``t_end_s`` (None: still), the closest ``min_m`` apart."""

    a: int
    b: int
    t_start_s: float
    t_end_s: float | None
    min_m: float


@dataclass
class SeparationMonitor:
    """The closest approach of any two UAVs over a run, and the spans closer than
    ``min_separation_m``; :meth:`update` with every UAV's position at each sample."""

    min_separation_m: float = 2.0
    closest_m: float = math.inf
    closest_t_s: float | None = None
    violations: list[SeparationViolation] = field(default_factory=list)
    _open: dict[tuple[int, int], SeparationViolation] = field(default_factory=dict)

    def update(self, t_s: float, positions_m: Sequence[ArrayLike]) -> float:
        """Record the positions (m, one frame) of every UAV at ``t_s``; returns the
        smallest distance between two now (inf for fewer than two)."""
        points = [np.asarray(p, dtype=float) for p in positions_m]
        now = math.inf
        for (a, pa), (b, pb) in itertools.combinations(enumerate(points), 2):
            d = float(np.linalg.norm(pa - pb))
            now = min(now, d)
            key = (a, b)
            if d < self.min_separation_m:
                span = self._open.get(key)
                self._open[key] = (SeparationViolation(a, b, t_s, None, d) if span is None
                                   else SeparationViolation(a, b, span.t_start_s, None,
                                                            min(span.min_m, d)))
            elif key in self._open:
                span = self._open.pop(key)
                self.violations.append(SeparationViolation(a, b, span.t_start_s, t_s,
                                                            span.min_m))
        if now < self.closest_m:
            self.closest_m, self.closest_t_s = now, t_s
        return now

    def all_violations(self) -> list[SeparationViolation]:
        """Every span so far, the ones still open last (``t_end_s`` None)."""
        return [*self.violations, *self._open.values()]
