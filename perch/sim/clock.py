"""The clock part of the simulation loop: when the next physics step may be taken.

The simulation loop (:mod:`perch.sim.loop`) takes physics steps at ``n * dt``; a
:class:`SimClock` says when step ``n`` may run, and whether the run must end:

- :class:`LockstepClock`: at once, as fast as the machine goes (``perch sim``, also over
  MAVLink on loopback, whose link the vehicle part steps in lockstep).
- :class:`WallClock`: paced to the wall clock, ``speedup`` times faster
  (the live ground-station mode); it falls back to the wall clock rather than rushing
  to catch up when the machine is too slow.
- :class:`VehicleClock`: an external vehicle's clock (ArduPilot SITL's boot time):
  step ``n`` once the vehicle's time has passed it, so SITL's ``--speedup`` speeds
  the run up and a slow perch falls behind (said once) rather than bending time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Protocol

from perch.checks import is_number
from perch.sim.pipeline import EPS_S

__all__ = ["LockstepClock", "SimClock", "VehicleClock", "WallClock"]


class SimClock(Protocol):
    """When the simulation loop's physics steps run.

    progress_unit : what the progress bar counts (``"sim s"``, ``"vehicle s"``).
    """

    progress_unit: str

    def begin(self, t_s: float) -> None:
        """The loop starts (or goes on) from ``t_s``."""
        ...

    def wait_until(self, t_s: float) -> bool:
        """Wait until the physics step at ``t_s`` may run; False: the run must end."""
        ...

    def after_control(self, t_s: float) -> None:
        """A control step at ``t_s`` is done (where a paced clock waits)."""
        ...


class LockstepClock:
    """Every step at once: simulated time runs as fast as the machine allows."""

    progress_unit = "sim s"

    def begin(self, t_s: float) -> None:
        pass

    def wait_until(self, t_s: float) -> bool:
        return True

    def after_control(self, t_s: float) -> None:
        pass


class WallClock:
    """Paced to the wall clock after every control step.

    speedup : simulated seconds per wall second (> 0; ``math.inf``: unpaced).
    wall_clock : the wall clock (s, monotonic).
    sleep : waits up to this many wall seconds (a ``threading.Event.wait``: a stop wakes it).
    max_lag_s : running behind by more than this restarts the pacing (no catch-up rush).
    on_event : called with ``("world", text)`` the first time the pacing restarts.
    """

    progress_unit = "sim s"

    def __init__(self, speedup: float, wall_clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], object] = time.sleep, max_lag_s: float = 0.5,
                 on_event: Callable[[str, str], None] | None = None) -> None:
        if not (is_number(speedup) and speedup > 0 and not math.isnan(speedup)):
            raise ValueError(f"speedup must be > 0 (inf: unpaced), got {speedup!r}")
        self.speedup = float(speedup)
        self.wall_clock = wall_clock
        self.sleep = sleep
        self.max_lag_s = max_lag_s
        self.on_event = on_event
        #: Times the run fell more than ``max_lag_s`` behind the wall clock.
        self.lag_restarts = 0
        self._wall0 = 0.0
        self._sim0 = 0.0

    def begin(self, t_s: float) -> None:
        self._wall0, self._sim0 = self.wall_clock(), t_s

    def wait_until(self, t_s: float) -> bool:
        return True

    def after_control(self, t_s: float) -> None:
        if math.isinf(self.speedup):
            return
        ahead_s = (t_s - self._sim0) / self.speedup - (self.wall_clock() - self._wall0)
        if ahead_s > 0:
            self.sleep(ahead_s)
        elif ahead_s < -self.max_lag_s:
            self.lag_restarts += 1
            if self.lag_restarts == 1 and self.on_event is not None:
                self.on_event("world", f"the simulation runs behind the wall clock by more "
                                       f"than {self.max_lag_s} s (speedup {self.speedup:g}): "
                                       f"pacing restarted")
            self._wall0, self._sim0 = self.wall_clock(), t_s


class VehicleClock:
    """An external vehicle's clock paces the run.

    time_s : the vehicle's time now (s; the adapter's ``time_s``, its boot clock).
    link_ok : the link to the vehicle is up.
    stall_timeout_s : wall seconds the vehicle's clock may stand still.
    lag_warning_s : perch behind the vehicle's clock by more than this (s) is said once.
    on_event : called with ``("world", text)``: the lag, a lost link, a stopped clock.
    poll_s : wall seconds slept while waiting for the vehicle's clock.
    """

    progress_unit = "vehicle s"

    def __init__(self, time_s: Callable[[], float], link_ok: Callable[[], bool], *,
                 stall_timeout_s: float, lag_warning_s: float,
                 on_event: Callable[[str, str], None] | None = None,
                 poll_s: float = 0.001) -> None:
        self.time_s = time_s
        self.link_ok = link_ok
        self.stall_timeout_s = stall_timeout_s
        self.lag_warning_s = lag_warning_s
        self.on_event = on_event
        self.poll_s = poll_s
        #: The most perch fell behind the vehicle's clock (s).
        self.max_lag_s = 0.0
        self._lag_said = False
        self._clock_seen = 0.0
        self._clock_wall = 0.0

    def _say(self, text: str) -> None:
        if self.on_event is not None:
            self.on_event("world", text)

    def begin(self, t_s: float) -> None:
        self._clock_seen, self._clock_wall = self.time_s(), time.monotonic()

    def wait_until(self, t_s: float) -> bool:
        while True:
            vehicle_t = self.time_s()
            wall = time.monotonic()
            if vehicle_t > self._clock_seen:
                self._clock_seen, self._clock_wall = vehicle_t, wall
            if t_s <= vehicle_t + EPS_S:
                break
            # the vehicle is not there yet
            if not self.link_ok():
                self._say("the link to the vehicle is lost: the run ends")
                return False
            if wall - self._clock_wall > self.stall_timeout_s:
                self._say(f"the vehicle's clock stood still for {self.stall_timeout_s:g} s: "
                          f"the run ends")
                return False
            time.sleep(self.poll_s)
        lag = vehicle_t - t_s
        self.max_lag_s = max(self.max_lag_s, lag)
        if lag > self.lag_warning_s and not self._lag_said:
            self._lag_said = True
            self._say(f"perch is {lag:.1f} s behind the vehicle's clock (rendering and "
                      f"estimating slower than the vehicle runs; lower SITL's --speedup)")
        return True

    def after_control(self, t_s: float) -> None:
        pass
