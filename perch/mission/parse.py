"""Commands from their written form: a scenario timeline's, a ``perch fly --commands``
file's and the ground station's JSON all go through :func:`parse_command`.

``"land"`` or ``{type: goto, x_m: 0, y_m: 0.5, z_m: 3, yaw_deg: 90}``; the
types and their fields are :data:`COMMAND_FIELDS`. A bad form raises
:class:`CommandFormError` naming where it was found (``where``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from perch.checks import angle_rad, finite_number, keys
from perch.errors import ConfigError
from perch.messages import RelativePose
from perch.mission.commands import (
    AbortLanding,
    Command,
    GoTo,
    Hold,
    Land,
    Mode,
    SetMode,
    TakeOff,
    Teleop,
    limit_reason,
)
from perch.mission.config import MissionConfig

__all__ = ["COMMAND_FIELDS", "CommandFormError", "describe_command", "parse_command"]


class CommandFormError(ConfigError):
    """A written command is invalid; the message names where it was found and the field."""


#: The command types and the fields each may have.
COMMAND_FIELDS: dict[str, tuple[str, ...]] = {
    "takeoff": ("height_m",),
    "set_mode": ("mode",),
    "goto": ("x_m", "y_m", "z_m", "yaw_rad", "yaw_deg"),
    "land": (),
    "hold": (),
    "abort_landing": (),
    "teleop": ("vx_m_s", "vy_m_s", "vz_m_s", "wz_rad_s"),
}

_E = CommandFormError


def parse_command(where: str, data: Any, limits: MissionConfig | None = None) -> Command:
    """A high-level controller command from ``"land"`` or ``{type: goto, x_m: ...}``.

    Types: ``takeoff`` (height_m), ``set_mode`` (mode: autonomous | teleoperated),
    ``goto`` (x_m, y_m, z_m, yaw_rad or yaw_deg; pattern frame, z = height),
    ``land``, ``hold``, ``abort_landing``, ``teleop`` (vx_m_s, vy_m_s, vz_m_s,
    wz_rad_s; stabilized frame FLU). With ``limits`` (the mission config the
    controller will fly), a command it would refuse by its limits
    (:func:`perch.mission.commands.limit_reason`: take-off height, GoTo
    set-point) is refused here, naming ``where``; without, only the form is
    checked and the controller refuses it when it is sent. Raises
    :class:`CommandFormError`.
    """
    command = _parse_command(where, data)
    if limits is not None:
        reason = limit_reason(command, limits)
        if reason is not None:
            raise CommandFormError(f"{where}: {describe_command(command)}: {reason}")
    return command


def _parse_command(where: str, data: Any) -> Command:
    if isinstance(data, str):
        data = {"type": data}
    if not isinstance(data, Mapping) or "type" not in data:
        raise CommandFormError(f"{where}: expected a command name or a mapping with 'type' "
                               f"({', '.join(COMMAND_FIELDS)}), got {data!r}")
    kind = data["type"]
    if kind not in COMMAND_FIELDS:
        raise CommandFormError(f"{where}.type: unknown command {kind!r}; "
                               f"known: {', '.join(COMMAND_FIELDS)}")
    where = f"{where} ({kind})"
    keys(where, data, ("type", *COMMAND_FIELDS[kind]), error=_E)
    if kind == "takeoff":
        keys(where, data, ("type", "height_m"), ("height_m",), _E)
        return TakeOff(finite_number(f"{where}.height_m", data["height_m"], _E,
                                     minimum=0.0, strict=True))
    if kind == "set_mode":
        keys(where, data, ("type", "mode"), ("mode",), _E)
        try:
            return SetMode(Mode(data["mode"]))
        except ValueError:
            raise CommandFormError(f"{where}.mode: unknown mode {data['mode']!r}; known: "
                                   f"{', '.join(m.value for m in Mode)}") from None
    if kind == "goto":
        keys(where, data, (*COMMAND_FIELDS["goto"], "type"), ("x_m", "y_m", "z_m"), _E)
        return GoTo(RelativePose(
            x_m=finite_number(f"{where}.x_m", data["x_m"], _E),
            y_m=finite_number(f"{where}.y_m", data["y_m"], _E),
            z_m=finite_number(f"{where}.z_m", data["z_m"], _E),
            yaw_rad=angle_rad(where, data, "yaw", _E),
        ))
    if kind == "teleop":
        keys(where, data, ("type", *COMMAND_FIELDS["teleop"]), COMMAND_FIELDS["teleop"], _E)
        return Teleop(*(finite_number(f"{where}.{k}", data[k], _E)
                        for k in COMMAND_FIELDS["teleop"]))
    if kind == "land":
        return Land()
    if kind == "hold":
        return Hold()
    return AbortLanding()


def describe_command(command: Command) -> str:
    """Short human text of a command (for logs, the ground station and the figure)."""
    if isinstance(command, TakeOff):
        return f"take off to {command.height_m:g} m"
    if isinstance(command, SetMode):
        return f"mode {command.mode.value}"
    if isinstance(command, GoTo):
        s = command.setpoint
        return (f"go to ({s.x_m:g}, {s.y_m:g}, {s.z_m:g} m, "
                f"{math.degrees(s.yaw_rad):g} deg)")
    if isinstance(command, Teleop):
        return (f"teleop ({command.vx_m_s:g}, {command.vy_m_s:g}, {command.vz_m_s:g}, "
                f"{command.wz_rad_s:g})")
    return {Land: "land", Hold: "hold", AbortLanding: "abort landing"}[type(command)]
