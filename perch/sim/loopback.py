"""A simulated vehicle over real MAVLink on loopback, stepped in lockstep.

:class:`MavlinkLoopback` puts a :class:`~perch.sim.world.World` behind a
:class:`~perch.sim.mavlink_endpoint.MavlinkSimEndpoint` (perch's simulated
multirotor as an ArduCopter) and connects perch's own
:class:`~perch.autopilot.mavlink.MavlinkAutopilot` to it over UDP on 127.0.0.1,
so that flight code talks to the simulator through exactly the messages,
threads and refusals it meets on a real vehicle (``perch sim --autopilot mavlink``).

The caller owns the clock: :meth:`MavlinkLoopback.step` advances the world one
physics step (the endpoint answers what arrived first, then streams its
telemetry), and :meth:`MavlinkLoopback.sync` waits (wall clock) until the
adapter's receive thread has taken in the telemetry up to now, so the status
and attitude history the flight code reads are as fresh as the link allows.
The adapter's clock is the vehicle's (``clock="vehicle"``: ``time_boot_ms``),
which is the world's clock (the endpoint is created at world time 0).

Blocking adapter calls (connecting, taking control, arming, taking off) need
the vehicle to keep running while they wait for their acknowledgements:
:meth:`MavlinkLoopback.while_stepping` runs one on a helper thread and steps the
world until it returns. Runs are repeatable in their outcome, not bit for bit:
when a message is taken in depends on thread scheduling.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import TypeVar

from perch.autopilot.base import AutopilotError
from perch.autopilot.mavlink import MavlinkAutopilot, MavlinkConfig
from perch.sim.mavlink_endpoint import EndpointConfig, MavlinkSimEndpoint
from perch.sim.world import World

__all__ = ["LOOPBACK_CONFIG", "MavlinkLoopback"]

T = TypeVar("T")

#: The adapter's settings on loopback: the vehicle's clock, and telemetry fast enough
#: for the control loop (ArduPilot streams ATTITUDE and LOCAL_POSITION_NED at up to
#: 50 Hz and more; a real vehicle's defaults are in :class:`MavlinkConfig`). Field ages
#: are wall seconds while the world is stepped in lockstep, as fast as the machine
#: allows: ``stale_after_s`` is as long as the link timeout, so a busy machine's pause
#: never makes telemetry "stale" in a simulation (the same seed flies the same way).
LOOPBACK_CONFIG = MavlinkConfig(clock="vehicle", connect_timeout_s=10.0, link_timeout_s=5.0,
                                command_timeout_s=1.0, attitude_rate_hz=50.0,
                                position_rate_hz=50.0, state_rate_hz=10.0,
                                arm_timeout_s=30.0, takeoff_timeout_s=60.0,
                                stale_after_s=5.0)
#: Wall seconds :meth:`MavlinkLoopback.sync` waits before going on with older telemetry.
_SYNC_TIMEOUT_S = 0.5
#: Wall seconds a blocking call may take at most in :meth:`MavlinkLoopback.while_stepping`.
_CALL_TIMEOUT_S = 120.0


class MavlinkLoopback:
    """``world`` behind a MAVLink endpoint, perch's adapter connected to it.

    world : the simulated world (at time 0); the endpoint steps it.
    endpoint_config : the simulated ArduCopter's behaviour.
    config : the adapter's (default :data:`LOOPBACK_CONFIG`; ``clock`` must be ``"vehicle"``).
    pace_s : wall seconds slept per physics step while a blocking call waits (lets the
        adapter's threads run; the vehicle then runs at most ``dt / pace_s`` times
        faster than real time during those calls).

    Use as a context manager or call :meth:`close`.
    """

    def __init__(self, world: World, endpoint_config: EndpointConfig | None = None,
                 config: MavlinkConfig = LOOPBACK_CONFIG, pace_s: float = 0.0005) -> None:
        if config.clock != "vehicle":
            raise ValueError(f"MavlinkLoopback needs MavlinkConfig.clock 'vehicle', "
                             f"got {config.clock!r}")
        if abs(world.t_s) > 1e-9:
            raise ValueError(f"MavlinkLoopback needs a world at time 0 (its clock is the "
                             f"vehicle's boot clock), got t_s = {world.t_s!r}")
        self.world = world
        self.pace_s = pace_s
        self.sync_timeouts = 0
        self.endpoint = MavlinkSimEndpoint(world, "udpin:127.0.0.1:0", endpoint_config)
        cfg = world.vehicle.config
        #: The adapter's newest attitude sample is at least this recent (s) once it has
        #: taken in everything sent: sample latency, one sample period, one stream period.
        self._lag_s = (cfg.attitude_latency_s + 1.0 / cfg.attitude_rate_hz
                       + 1.0 / config.attitude_rate_hz + 2.0 * world.dt_s)
        self.autopilot: MavlinkAutopilot
        try:
            self.autopilot = self.while_stepping(
                lambda: MavlinkAutopilot(self.endpoint.connect_url, config))
        except BaseException:
            self.endpoint.close()
            raise

    def __enter__(self) -> MavlinkLoopback:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the adapter and the endpoint (idempotent)."""
        autopilot = getattr(self, "autopilot", None)
        if autopilot is not None:
            autopilot.close()
        self.endpoint.close()

    def step(self) -> None:
        """One physics step (the endpoint handles what arrived, then steps and streams)."""
        self.endpoint.step()

    def sync(self) -> bool:
        """Wait until the adapter has taken in the telemetry streamed up to now; False if
        it did not within half a second of wall time (then it goes on with older data)."""
        target = self.world.t_s - self._lag_s
        if self.autopilot.time_s() >= target:
            return True
        deadline = time.monotonic() + _SYNC_TIMEOUT_S
        while self.autopilot.time_s() < target:
            if time.monotonic() > deadline:
                self.sync_timeouts += 1
                return False
            time.sleep(0.0002)
        return True

    def while_stepping(self, fn: Callable[[], T], timeout_s: float = _CALL_TIMEOUT_S) -> T:
        """Call ``fn`` (a blocking adapter call) on a helper thread, stepping the world
        until it returns; its result, or its exception re-raised here."""
        box: dict[str, object] = {}

        def call() -> None:
            try:
                box["value"] = fn()
            except BaseException as exc:
                box["error"] = exc

        thread = threading.Thread(target=call, name="perch-loopback-call", daemon=True)
        thread.start()
        deadline = time.monotonic() + timeout_s
        while thread.is_alive():
            if time.monotonic() > deadline:
                raise AutopilotError(f"the adapter call did not return within {timeout_s:g} s "
                                     f"of wall time")
            self.step()
            if self.pace_s > 0:
                time.sleep(self.pace_s)
        if "error" in box:
            raise box["error"]  # type: ignore[misc]
        return box["value"]  # type: ignore[return-value]

    def take_control(self) -> None:
        """Put the (flying) vehicle in GUIDED under perch's control, stepping meanwhile."""
        self.while_stepping(self.autopilot.take_control)
