"""Flying: the onboard loop shared by the simulator and a real vehicle.

- :mod:`perch.flight.loop`: :class:`FlightLoop`, one control step (status ->
  high-level controller -> autopilot) and the pairing of camera frames with the
  attitude at their capture time.
"""

from perch.flight.loop import ControllerLike, FlightEvent, FlightLoop, FlightStep, FrameEstimate

__all__ = ["ControllerLike", "FlightEvent", "FlightLoop", "FlightStep", "FrameEstimate"]
