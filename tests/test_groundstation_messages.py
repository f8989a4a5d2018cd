"""Properties of the ground station's message parser (:mod:`perch.groundstation.message`).

Whatever arrives (any JSON value, any text with surrogates and control characters, any
bytes, any nesting) the parser gives a command or refuses with a reason, and the reason
can be sent back to the browser; it never raises anything else.
"""

from __future__ import annotations

import json
import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from perch.groundstation.message import (
    MAX_MESSAGE_BYTES,
    MAX_NESTING,
    CommandError,
    ControlRequest,
    MessageError,
    parse_link_message,
    parse_message,
)
from perch.groundstation.server import _error, _json_text
from perch.mission import Teleop
from perch.mission.commands import Command

SETTINGS = settings(derandomize=True, deadline=None, max_examples=300)

#: Any character, lone surrogates and control characters included.
ANY_CHAR = st.characters(exclude_categories=())
KEYS = st.one_of(st.sampled_from(["type", "x_m", "y_m", "z_m", "yaw_deg", "yaw_rad",
                                  "height_m", "mode", "vx_m_s", "vy_m_s", "vz_m_s",
                                  "wz_rad_s", "token"]), st.text(ANY_CHAR, max_size=8))
TYPES = st.sampled_from(["land", "hold", "abort_landing", "takeoff", "goto", "teleop",
                         "set_mode", "take_control", "release_control", "auth", ""])
SCALARS = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(10**400), max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True), st.text(ANY_CHAR, max_size=12), TYPES)
JSON_VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(KEYS, inner, max_size=5),
                            st.fixed_dictionaries({"type": st.one_of(TYPES, inner)},
                                                  optional={"x_m": inner, "y_m": inner,
                                                            "z_m": inner, "height_m": inner,
                                                            "vx_m_s": inner})),
    max_leaves=20)


def outcome(raw: bytes | str) -> Command | ControlRequest | str:
    """What the control link does with ``raw``: the command, or the refusal's reason
    (checked to be a text that the server can send back)."""
    try:
        return parse_link_message(raw)
    except (MessageError, CommandError) as exc:
        reason = str(exc)
        assert reason, "a refusal without a reason"
        json.loads(_json_text({"type": "error", "reason": reason}))  # encodes, any input
        assert json.loads(_error(400, "malformed", reason).body)["reason"] == reason
        return reason


@SETTINGS
@given(JSON_VALUES)
def test_any_json_value_is_a_command_or_a_refusal(value: Any) -> None:
    text = json.dumps(value)  # NaN and Infinity included: Python writes them
    result = outcome(text)
    if isinstance(result, str):
        return
    assert isinstance(value, dict) and isinstance(value.get("type"), str)
    if isinstance(result, Teleop):
        assert all(math.isfinite(v) for v in (result.vx_m_s, result.vy_m_s,
                                              result.vz_m_s, result.wz_rad_s))


@SETTINGS
@given(st.text(ANY_CHAR, max_size=200))
def test_any_text_is_a_command_or_a_refusal(text: str) -> None:
    outcome(text)


@SETTINGS
@given(st.binary(max_size=200))
def test_any_bytes_are_a_command_or_a_refusal(data: bytes) -> None:
    outcome(data)


@settings(derandomize=True, deadline=None, max_examples=100)
@given(st.lists(st.sampled_from("[{"), min_size=1, max_size=3000), st.booleans())
def test_any_nesting_is_parsed_or_refused_for_its_depth(opening: list[str],
                                                        closed: bool) -> None:
    body = "".join(opening)
    if closed:  # valid JSON: arrays hold the next level, objects hold it under "k"
        body = ""
        for bracket in reversed(opening):
            body = f"[{body}]" if bracket == "[" else (
                f'{{"k": {body}}}' if body else "{}")
    result = outcome(body)
    if len(opening) > MAX_NESTING and len(body.encode()) <= MAX_MESSAGE_BYTES:
        assert isinstance(result, str) and f"nested {len(opening)} deep" in result


finite = st.floats(min_value=-50, max_value=50, allow_nan=False)


@SETTINGS
@given(finite, finite, finite, finite)
def test_a_valid_teleop_message_gives_that_teleop(vx: float, vy: float, vz: float,
                                                  wz: float) -> None:
    text = json.dumps({"type": "teleop", "vx_m_s": vx, "vy_m_s": vy, "vz_m_s": vz,
                       "wz_rad_s": wz})
    assert parse_link_message(text) == Teleop(vx, vy, vz, wz)


@pytest.mark.parametrize(("raw", "reason"), [
    ('{"type": "take_control"}', None),
    ('{"type": "release_control"}', None),
    ('{"type": "take_control", "now": 1}', r"unknown key\(s\) \['now'\]"),
    ('{"type": ["land"]}', "command.type must be a text"),
    ('{"type": "goto", "x_m": 1' + "0" * 400 + ', "y_m": 0, "z_m": 1}', "out of range"),
    ('{"type": "land", "\\ud800": 1}', "unknown key"),
    (b'\xff{"type": "land"}', "not UTF-8"),
    ("[" * (MAX_NESTING + 1) + "]" * (MAX_NESTING + 1), f"nested {MAX_NESTING + 1} deep"),
    ('{"type": "land", "pad": "' + "\u00e9" * MAX_MESSAGE_BYTES + '"}', "bytes > 4096"),
])
def test_refusals_that_used_to_escape(raw: str | bytes, reason: str | None) -> None:
    import re

    result = outcome(raw)
    if reason is None:
        assert isinstance(result, ControlRequest)
    else:
        assert isinstance(result, str) and re.search(reason, result), result


def test_parse_message_keeps_strict_json() -> None:
    assert parse_message(b'{"a": [1, 2.5, "x"]}') == {"a": [1, 2.5, "x"]}
    with pytest.raises(MessageError, match="NaN is not a number JSON allows"):
        parse_message("NaN")
