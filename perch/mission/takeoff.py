"""When a take-off is complete: one notion for the controller and every autopilot adapter.

The controller (:class:`~perch.mission.controller.HighLevelController`) leaves its
take-off for the hold, and the MAVLink adapter's
:meth:`~perch.autopilot.mavlink.MavlinkAutopilot.arm_and_takeoff` returns (ArduPilot:
its ``NAV_TAKEOFF``; PX4: its OFFBOARD climb stops and holds the height), at the same
moment: :func:`takeoff_reached` on the same :class:`~perch.messages.VehicleStatus`,
with the same tolerance (:data:`TAKEOFF_TOLERANCE_M`, the controller's default
``takeoff_tolerance_m``). Two notions (the adapter once used ``max(0.1, 5 %)`` of the
height, the controller 0.15 m and "in the air") let one say "complete" while the other
still climbs: on PX4 SIH the vehicle overshot 1 m while the flight loop refused every
set-point with "take-off in progress".
"""

from __future__ import annotations

from perch.messages import VehicleStatus

__all__ = ["TAKEOFF_TOLERANCE_M", "takeoff_reached"]

#: The take-off is complete within this (m) below the commanded height.
TAKEOFF_TOLERANCE_M = 0.15


def takeoff_reached(status: VehicleStatus, height_m: float,
                    tolerance_m: float = TAKEOFF_TOLERANCE_M) -> bool:
    """True when ``status`` says the vehicle is in the air with its altitude (m above the
    take-off point) at least ``height_m - tolerance_m``; False without an altitude."""
    alt = status.altitude_m
    return bool(status.in_air) and alt is not None and alt >= height_m - tolerance_m
