"""The ground station's wire format: one JSON text message per command, checked at the door.

:func:`parse_message` decodes one message (``MAX_MESSAGE_BYTES`` at most, UTF-8,
strict JSON, nested ``MAX_NESTING`` deep at most, integers a float can hold);
:func:`parse_command` turns its JSON value into a perch command;
:func:`parse_link_message` is what the control websocket reads (a command, or a
request to take or release control). Every refusal is a :class:`MessageError`
(not a message the ground station reads) or a :class:`CommandError` (a message,
but not a valid command), both ``ValueError`` with a text that says why; nothing
else escapes, whatever the input (``tests/test_groundstation_messages.py``).
"""

from __future__ import annotations

import enum
import json
from collections.abc import Mapping
from typing import Any

from perch.errors import PerchError
from perch.mission.commands import Command

__all__ = [
    "MAX_MESSAGE_BYTES",
    "MAX_NESTING",
    "CommandError",
    "ControlRequest",
    "MessageError",
    "parse_command",
    "parse_link_message",
    "parse_message",
]

#: A command message is a few dozen bytes: anything past this is refused.
MAX_MESSAGE_BYTES = 4096
#: Arrays and objects nested deeper than this are refused (a command is one flat object).
MAX_NESTING = 8


class MessageError(PerchError, ValueError):
    """A message the ground station does not read (too large, not UTF-8, not JSON, too deep)."""


class CommandError(PerchError, ValueError):
    """A ground station message is not a valid command; the text says what is wrong."""


class ControlRequest(enum.Enum):
    """What the control websocket may send besides commands (``docs/groundstation.md``)."""

    TAKE = "take_control"
    RELEASE = "release_control"


def _reject_constant(name: str) -> float:
    raise MessageError(f"{name} is not a number JSON allows")


def _parse_int(text: str) -> int:
    try:
        value = int(text)
        float(value)
    except (OverflowError, ValueError):  # ValueError: past Python's int-digits limit
        raise MessageError(f"integer of {len(text)} digits is out of range") from None
    return value


def _nesting(text: str) -> int:
    """How deep arrays and objects nest in the JSON ``text`` (brackets inside strings ignored)."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def parse_message(raw: bytes | str) -> Any:
    """Decode one JSON message; raises :class:`MessageError` saying why for anything else.

    raw : the HTTP body (bytes, UTF-8) or a websocket text message (str).
    Refused: more than ``MAX_MESSAGE_BYTES`` (UTF-8), bytes that are not UTF-8, text that
    is not JSON, NaN and Infinity (which Python's JSON reader would accept), nesting
    deeper than ``MAX_NESTING``, integers out of a float's range.
    """
    if isinstance(raw, bytes | bytearray):
        if len(raw) > MAX_MESSAGE_BYTES:
            raise MessageError(f"message of {len(raw)} bytes > {MAX_MESSAGE_BYTES}")
        try:
            text = bytes(raw).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise MessageError(f"not UTF-8 text: {exc}") from None
    elif isinstance(raw, str):
        size = len(raw.encode("utf-8", "surrogatepass"))
        if size > MAX_MESSAGE_BYTES:
            raise MessageError(f"message of {size} bytes > {MAX_MESSAGE_BYTES}")
        text = raw
    else:
        raise MessageError(f"expected bytes or text, got {type(raw).__name__}")
    depth = _nesting(text)
    if depth > MAX_NESTING:
        raise MessageError(f"nested {depth} deep > {MAX_NESTING} (a command is one flat "
                           f"JSON object)")
    try:
        return json.loads(text, parse_constant=_reject_constant, parse_int=_parse_int)
    except json.JSONDecodeError as exc:
        raise MessageError(f"not JSON: {exc}") from None


def parse_command(data: Any) -> Command:
    """A command from its JSON form (the scenario timeline's form, ``docs/groundstation.md``).

    ``{"type": "land"}``, ``{"type": "goto", "x_m": 0, "y_m": 0.5, "z_m": 3, "yaw_deg": 90}``
    (pattern frame, z = height), ``{"type": "teleop", "vx_m_s": .., "vy_m_s": ..,
    "vz_m_s": .., "wz_rad_s": ..}`` (stabilized frame, FLU), ``set_mode``
    (``mode``: autonomous | teleoperated), ``takeoff`` (``height_m``), ``hold``,
    ``abort_landing``. Only the form is checked here (types, finite numbers, no
    unknown key); the controller checks the limits. Raises :class:`CommandError`.
    """
    from perch.mission.parse import CommandFormError
    from perch.mission.parse import parse_command as parse

    if not isinstance(data, Mapping):
        raise CommandError(f"command: expected a JSON object with 'type', got {data!r}")
    if "type" in data and not isinstance(data["type"], str):
        raise CommandError(f"command.type must be a text, got {data['type']!r}")
    try:
        return parse("command", data)
    # RelativePose refuses NaN with a ValueError; an int past a float's range overflows
    except (CommandFormError, ValueError, OverflowError) as exc:
        raise CommandError(str(exc)) from None


def parse_link_message(raw: bytes | str) -> Command | ControlRequest:
    """One control websocket message after the auth: a command, or
    ``{"type": "take_control"}`` / ``{"type": "release_control"}``.
    Raises :class:`MessageError` or :class:`CommandError`."""
    data = parse_message(raw)
    if isinstance(data, Mapping) and isinstance(data.get("type"), str):
        try:
            request = ControlRequest(data["type"])
        except ValueError:
            request = None
        if request is not None:
            extra = sorted(k for k in data if k != "type")
            if extra:
                raise CommandError(f"{request.value}: unknown key(s) {extra}")
            return request
    return parse_command(data)
