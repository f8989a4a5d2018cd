"""The landing order at run time: who may land now, and what a failed UAV changes.

:class:`LandingCoordinator` keeps what each UAV of a fleet is doing about landing
(:class:`LandingPhase`) and answers :meth:`LandingCoordinator.may_land`: UAV ``i`` (priority
``i``, 0 the highest: the lowest altitude layer) may start its landing only when no UAV of
higher priority whose landing point lies within ``conflict_radius_m`` of its own (the
rule of :func:`perch.fleet.separation.landing_order`, on the landing points *now*: the
robots move) is still to land or landing. A UAV that has landed, has failed or is not to
land at all does not hold anyone.

When a UAV fails (its target-loss policy gave up and it hovers or is handed back to
the operator, it touched down anywhere but on its own robot, or its run ended unlanded;
an autopilot landing, the centred hand-off or the failsafe's, is still landing until
its touchdown says where), the others carry
on: each keeps its layer (the failed UAV's layer stays reserved: nobody moves into it),
and the landing order skips the failed one, so a UAV held behind it may land at once.

Plain data in, plain answers out: the simulator (``perch/sim/fleet.py``) feeds it each
control step; a fleet ground station can do the same from telemetry.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass, field

from numpy.typing import ArrayLike

from perch.fleet.separation import landing_order

__all__ = ["LandingCoordinator", "LandingPhase"]


class LandingPhase(enum.Enum):
    """Where one UAV is with its landing."""

    NOT_LANDING = "not landing"  # no Land to come (e.g. a UAV that only follows)
    TO_LAND = "to land"  # a Land is still to come or held
    LANDING = "landing"  # its Land was accepted: it is coming down
    LANDED = "landed"  # touched down on its own robot
    FAILED = "failed"  # see the module docstring


#: Phases that hold a lower-priority UAV whose landing point is near.
_HOLDING = (LandingPhase.TO_LAND, LandingPhase.LANDING)


@dataclass
class LandingCoordinator:
    """The fleet's landing order (module docstring). ``names`` in priority order (index 0
    the highest); ``conflict_radius_m`` (m, >= 0) as :func:`landing_order`'s."""

    names: tuple[str, ...]
    conflict_radius_m: float = 2.0
    phases: list[LandingPhase] = field(default_factory=list)
    #: Why each failed UAV failed ("" for the others).
    reasons: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.names or len(set(self.names)) != len(self.names):
            raise ValueError(f"LandingCoordinator.names must be distinct and not empty, "
                             f"got {self.names!r}")
        self.phases = self.phases or [LandingPhase.NOT_LANDING] * len(self.names)
        self.reasons = self.reasons or [""] * len(self.names)
        if len(self.phases) != len(self.names) or len(self.reasons) != len(self.names):
            raise ValueError("LandingCoordinator: one phase and one reason per name")

    def set_phase(self, k: int, phase: LandingPhase, reason: str = "") -> bool:
        """UAV ``k`` is in ``phase`` now (``reason``: why it failed). A landed or failed
        UAV stays so. True when this changed its phase."""
        if self.phases[k] in (LandingPhase.LANDED, LandingPhase.FAILED) or \
                self.phases[k] is phase:
            return False
        self.phases[k] = phase
        if phase is LandingPhase.FAILED:
            self.reasons[k] = reason
        return True

    def waits_for(self, k: int, landing_xy_m: ArrayLike) -> tuple[int, ...]:
        """The UAVs of higher priority than ``k`` that hold its landing now: still to land
        or landing, their landing point (``landing_xy_m[j]``, (x, y) m, one level frame,
        one per UAV) within ``conflict_radius_m`` of ``k``'s."""
        near = landing_order(landing_xy_m, self.conflict_radius_m)[k]
        return tuple(j for j in near if self.phases[j] in _HOLDING)

    def may_land(self, k: int, landing_xy_m: ArrayLike) -> tuple[bool, str]:
        """(may UAV ``k`` start its landing now, why not: the UAVs it waits for)."""
        waits = self.waits_for(k, landing_xy_m)
        if not waits:
            return True, ""
        return False, self.describe_wait(waits)

    def describe_wait(self, waits: Sequence[int]) -> str:
        """Why UAVs ``waits`` hold a landing, in words."""
        who = ", ".join(f"{self.names[j]} ({self.phases[j].value})" for j in waits)
        return (f"{who}: higher priority, landing point within "
                f"{self.conflict_radius_m:g} m (landing order)")

    def describe_release(self, waited: Sequence[int]) -> str:
        """What became of the UAVs ``waited`` for, in words (e.g. ``uav-1 landed``)."""
        said = [f"{self.names[j]} {self.phases[j].value}"
                + (f" ({self.reasons[j]})" if self.reasons[j] else "") for j in waited]
        return ", ".join(said)
