"""The autopilot boundary: what flight code may ask of a vehicle.

:class:`~perch.autopilot.base.Autopilot` is implemented by the built-in
simulator's vehicle (:mod:`perch.sim.autopilot`) and by the MAVLink adapter,
so the flight code cannot tell them apart; what it reports is a
:class:`perch.messages.VehicleStatus`. Frames: everything perch sends and
receives here is in the stabilized frame (FLU); conversion to NED/FRD happens
only inside the MAVLink adapter.
"""

from perch.autopilot.base import Autopilot, AutopilotError

__all__ = ["Autopilot", "AutopilotError"]
