"""``--guidance precland``: the autopilot lands itself on perch's vision (ArduPilot AC_PrecLand).

With ``--guidance perch`` (the default) perch flies every phase with its own velocity
set-points, the landing included (:mod:`perch.mission.landing`). ArduPilot users often
let the autopilot do the precision landing and want only the target from the companion
computer (``PLND_ENABLED = 1``, ``PLND_TYPE = 1``: "Precision Landing", ArduPilot's
Copter documentation). :class:`PrecisionLandingGuidance` wraps perch's controller so that

- following, approaching and holding still use perch's set-points (the controller's);
- every pose estimate is sent to the autopilot as a ``LANDING_TARGET`` as it reaches the
  controller, so at the estimator's rate (the line of sight in ``MAV_FRAME_BODY_FRD`` at
  the image's capture time, ``time_usec`` the capture time on the autopilot's boot
  clock: :meth:`perch.autopilot.mavlink.MavlinkAutopilot.send_landing_target`);
- when the controller accepts a Land (it enters ``land_align``), perch commands LAND once
  and stops commanding: the autopilot's LAND descends toward the target
  (``AC_PrecLand``), with its own retries when the target is lost (``PLND_STRICT``,
  ``PLND_RET_MAX``, ``PLND_TIMEOUT``). The state is then ``precland`` until the vehicle
  reports it landed (then the controller's ``landed``); commands are refused meanwhile
  (the pilot's radio takes over, as with any autopilot mode).

ArduPilot creates its precision-landing backend once, at boot (``AC_PrecLand::init``):
:func:`check_precland_params` reads ``PLND_ENABLED`` and ``PLND_TYPE`` and, if they are
not 1 and 1, sets them and refuses to fly (a reboot is needed before they act).

PX4 (flown on SIH, ``docs/mavlink.md``, "PX4"): a ``LANDING_TARGET`` in
``MAV_FRAME_LOCAL_NED`` with ``position_valid`` goes straight to ``landing_target_pose``
(``MavlinkReceiver::handle_message_landing_target``; PX4's ``landing_target_estimator``
serves IR-LOCK, not MAVLink), which only the navigator's precision landing reads, in
``AUTO.PRECLAND`` (``AUTO.LAND`` ignores it). Nothing to enable: :func:`check_precland_params`
reads its ``PLD_*`` parameters (refusing a firmware without them) and makes the
adapter's LAND ``AUTO.PRECLAND``
(:meth:`~perch.autopilot.mavlink.MavlinkAutopilot.use_precision_landing`). PX4 flies
to the target at the height it is at, descends once within ``PLD_HACC_RAD`` of it for
2 s, and searches (``PLD_SRCH_ALT``, ``PLD_SRCH_TOUT``, ``PLD_MAX_SRCH`` times) when no
target came for ``PLD_BTOUT``, then lands where it is.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, Protocol

from perch.autopilot.base import AutopilotError
from perch.messages import PoseEstimate, VehicleStatus
from perch.mission.commands import Command, CommandResult
from perch.mission.types import Action, ControllerOutput

__all__ = ["GUIDANCE", "PRECLAND_PARAMS", "PX4_PRECLAND_PARAMS", "PrecisionLandingGuidance",
           "PreclandNotEnabled", "check_precland_params"]

_log = logging.getLogger(__name__)

#: The ``--guidance`` choices: perch's own landing, or the autopilot's on LANDING_TARGET.
GUIDANCE = ("perch", "precland")
#: What ArduPilot needs for a companion computer's LANDING_TARGET (read at boot).
PRECLAND_PARAMS = {"PLND_ENABLED": 1.0, "PLND_TYPE": 1.0}
#: PX4's precision-landing parameters perch reads (and reports): none needs setting.
PX4_PRECLAND_PARAMS = ("PLD_HACC_RAD", "PLD_BTOUT", "PLD_FAPPR_ALT")
#: The controller's states in which its own landing has begun (a Land accepted).
_PERCH_LANDING = frozenset({"land_align", "land_descend", "land_final"})
#: This guidance's state while the autopilot lands.
STATE = "precland"


class PreclandNotEnabled(AutopilotError):
    """The autopilot's precision landing is not enabled (``PLND_ENABLED``, ``PLND_TYPE``)."""


class _Params(Protocol):
    def get_param(self, name: str) -> float: ...

    def set_param(self, name: str, value: float) -> None: ...


def _is_px4(ap: object) -> bool:
    kind = getattr(ap, "kind", None)
    return getattr(kind, "value", None) == "px4"


def _check_px4(ap: Any) -> str:
    values: dict[str, float] = {}
    for name in PX4_PRECLAND_PARAMS:
        try:
            values[name] = ap.get_param(name)
        except AutopilotError as exc:
            raise PreclandNotEnabled(
                f"--guidance precland on PX4 needs its precision landing (the navigator's "
                f"AUTO.PRECLAND, parameters PLD_*): {exc}") from exc
    ap.use_precision_landing()
    found = ", ".join(f"{k} {v:g}" for k, v in values.items())
    return (f"PX4: LANDING_TARGET in MAV_FRAME_LOCAL_NED, LAND is AUTO.PRECLAND "
            f"({found})")


def check_precland_params(ap: _Params) -> str:
    """Check that the autopilot lands on perch's LANDING_TARGET; what was found, one line.

    ArduPilot: refuse (:class:`PreclandNotEnabled`) unless ``PLND_ENABLED = 1`` and
    ``PLND_TYPE = 1``. Values that differ are set (``PARAM_SET``) before refusing, so a
    reboot of the autopilot is all that is left to do: ArduPilot reads them only at boot.
    PX4 (``ap.kind``): read ``PLD_HACC_RAD``, ``PLD_BTOUT``, ``PLD_FAPPR_ALT`` (no answer:
    :class:`PreclandNotEnabled`, a firmware without the precision landing) and make the
    adapter's LAND ``AUTO.PRECLAND`` (``ap.use_precision_landing()``); nothing is set.
    Otherwise the adapter's :class:`~perch.autopilot.base.AutopilotError` (no answer)
    propagates.
    """
    if _is_px4(ap):
        return _check_px4(ap)
    enabled = ap.get_param("PLND_ENABLED")
    if enabled != 1.0:
        ap.set_param("PLND_ENABLED", 1.0)  # PLND_TYPE appears once PLND_ENABLED is 1
    kind = ap.get_param("PLND_TYPE")
    if kind != 1.0:
        ap.set_param("PLND_TYPE", 1.0)
    if (enabled, kind) != (1.0, 1.0):
        raise PreclandNotEnabled(
            f"--guidance precland needs PLND_ENABLED=1 and PLND_TYPE=1 (companion "
            f"computer); the autopilot had PLND_ENABLED={enabled:g}, PLND_TYPE={kind:g}: "
            f"perch has set them, and ArduPilot reads them at boot: reboot the autopilot "
            f"(restart SITL) and run again")
    return "PLND_ENABLED=1, PLND_TYPE=1 on the vehicle"


class PrecisionLandingGuidance:
    """perch's controller with the landing handed to the autopilot (module docstring).

    controller : perch's :class:`~perch.mission.controller.HighLevelController` (its
        other attributes are reached through this object).
    send_target : sends one estimate as a ``LANDING_TARGET``
        (``MavlinkAutopilot.send_landing_target``).

    ``targets_sent`` and ``targets_failed`` count the LANDING_TARGETs; a failure (the
    adapter's error: no attitude yet) is said once per run of failures in the step's
    events and never stops the flight.
    """

    def __init__(self, controller: Any,
                 send_target: Callable[[PoseEstimate], None]) -> None:
        self.controller = controller
        self.send_target = send_target
        self.handed_over = False
        self.targets_sent = 0
        self.targets_failed = 0
        self._failing = False

    def __getattr__(self, name: str) -> Any:
        # Only called for names not found here: the wrapped controller's (mode, config, ...).
        if name == "controller":
            raise AttributeError(name)
        return getattr(self.controller, name)

    @property
    def state(self) -> str:
        return STATE if self.handed_over else str(self.controller.state)

    def command(self, cmd: Command, t_s: float) -> CommandResult:
        """The controller's, except while the autopilot lands: refused."""
        if self.handed_over:
            return CommandResult(False, "the autopilot is landing on perch's LANDING_TARGET "
                                        "(--guidance precland): take over from the radio")
        result: CommandResult = self.controller.command(cmd, t_s)
        return result

    def _send(self, estimate: PoseEstimate, events: list[str]) -> None:
        try:
            self.send_target(estimate)
        except AutopilotError as exc:
            self.targets_failed += 1
            if not self._failing:
                self._failing = True
                events.append(f"LANDING_TARGET not sent: {exc}")
            return
        self.targets_sent += 1
        if self._failing:
            self._failing = False
            events.append("LANDING_TARGET sent again")

    def step(self, t_s: float, estimate: PoseEstimate | None,
             vehicle: VehicleStatus) -> ControllerOutput:
        """Send the estimate as a LANDING_TARGET (airborne), then the controller's step,
        its landing replaced by one LAND; while the autopilot lands, nothing is sent."""
        events: list[str] = []
        if estimate is not None and vehicle.in_air:
            self._send(estimate, events)
        if self.handed_over and not vehicle.landed:
            return ControllerOutput(t_s=t_s, action=Action.NONE, setpoint=None,
                                    mode=self.controller.mode, state=STATE,
                                    events=tuple(events))
        self.handed_over = False
        out: ControllerOutput = self.controller.step(t_s, estimate, vehicle)
        if out.state in _PERCH_LANDING:
            self.handed_over = True
            events.append("precland: LAND, the autopilot lands on perch's LANDING_TARGET "
                          "(its retries: ArduPilot's PLND_STRICT and PLND_RET_MAX, PX4's "
                          "PLD_MAX_SRCH)")
            return ControllerOutput(t_s=t_s, action=Action.LAND, setpoint=None,
                                    mode=out.mode, state=STATE,
                                    events=out.events + tuple(events))
        if events:
            return ControllerOutput(t_s=out.t_s, action=out.action, setpoint=out.setpoint,
                                    mode=out.mode, state=out.state,
                                    takeoff_height_m=out.takeoff_height_m,
                                    events=out.events + tuple(events))
        return out
