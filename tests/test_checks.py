"""perch.checks: one place for the numeric checks at perch's boundaries."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from perch.checks import angle_rad, finite_number, is_finite_number, keys, positive, whole_number
from perch.errors import ConfigError


@pytest.mark.parametrize("value", [True, False, math.nan, math.inf, -math.inf, "1", None, [1]])
def test_finite_number_refuses_bools_nan_inf_and_non_numbers_naming_field_and_value(value):
    assert not is_finite_number(value)
    wanted = rf"^a\.b must be a finite number, got {re.escape(repr(value))}$"
    with pytest.raises(ConfigError, match=wanted):
        finite_number("a.b", value, ConfigError)


def test_finite_number_returns_a_float_and_checks_the_minimum():
    assert finite_number("x", 2) == 2.0 and isinstance(finite_number("x", 2), float)
    assert finite_number("x", np.float32(0.5)) == 0.5
    assert finite_number("x", 0.0, minimum=0.0) == 0.0
    with pytest.raises(ValueError, match=r"^x must be > 0.0, got 0.0$"):
        finite_number("x", 0.0, minimum=0.0, strict=True)
    with pytest.raises(ValueError, match=r"^x must be >= 1, got 0.5$"):
        finite_number("x", 0.5, minimum=1)


def test_positive():
    assert positive("rate_hz", 5) == 5.0
    for bad in (0, -1.0, math.nan, True):
        wanted = rf"^rate_hz must be a finite number > 0, got {bad!r}$"
        with pytest.raises(ConfigError, match=wanted):
            positive("rate_hz", bad, ConfigError)


def test_whole_number():
    assert whole_number("n", np.int64(3), minimum=1) == 3
    assert type(whole_number("n", np.int64(3))) is int
    for bad, wanted in [(True, "an integer >= 1"), (2.0, "an integer >= 1"),
                        (0, "an integer >= 1")]:
        with pytest.raises(ValueError, match=rf"^n must be {wanted}, got {bad!r}$"):
            whole_number("n", bad, minimum=1)
    with pytest.raises(ValueError, match=r"^id must be an integer 1\.\.255, got 256$"):
        whole_number("id", 256, minimum=1, maximum=255)
    with pytest.raises(ValueError, match=r"^k must be an integer <= 3, got 4$"):
        whole_number("k", 4, maximum=3)
    with pytest.raises(ValueError, match=r"^k must be an integer, got '4'$"):
        whole_number("k", "4")


def test_keys_and_angle():
    assert keys("w", {"a": 1}, ("a", "b"), ("a",)) == {"a": 1}
    with pytest.raises(ConfigError, match=r"w: unknown key\(s\) \['c'\]"):
        keys("w", {"a": 1, "c": 2}, ("a",), error=ConfigError)
    with pytest.raises(ValueError, match=r"w: missing \['a'\]"):
        keys("w", {}, ("a",), ("a",))
    with pytest.raises(ValueError, match="w: expected a mapping, got 3"):
        keys("w", 3, ("a",))
    assert angle_rad("w", {"yaw_deg": 90}, "yaw") == pytest.approx(math.pi / 2)
    assert angle_rad("w", {}, "yaw") == 0.0
    with pytest.raises(ValueError, match="w: give yaw_rad or yaw_deg, not both"):
        angle_rad("w", {"yaw_rad": 1, "yaw_deg": 2}, "yaw")
    with pytest.raises(ValueError, match=r"w: missing yaw_rad \(or yaw_deg\)"):
        angle_rad("w", {}, "yaw", default=None)
