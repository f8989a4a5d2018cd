"""Coordination of several UAVs and robots (issue 16): who follows which robot, how the
UAVs keep apart, and who lands first. Plain functions on positions in one shared,
level frame (metres): they run on a ground station or in the simulator alike
(``docs/fleet.md``)."""

from perch.fleet.assignment import Assignment, assign_robots, distance_costs
from perch.fleet.landing import LandingCoordinator, LandingPhase
from perch.fleet.separation import (
    AltitudeLayers,
    SeparationMonitor,
    SeparationViolation,
    landing_order,
)

__all__ = [
    "AltitudeLayers",
    "Assignment",
    "LandingCoordinator",
    "LandingPhase",
    "SeparationMonitor",
    "SeparationViolation",
    "assign_robots",
    "distance_costs",
    "landing_order",
]
