"""perch.geometry.AttitudeHistory: the one attitude history both autopilot adapters keep."""

from __future__ import annotations

import math

import pytest

from perch.geometry import AttitudeHistory
from perch.messages import Attitude


def _att(t_s: float, roll_rad: float = 0.0, pitch_rad: float = 0.0) -> Attitude:
    return Attitude(t_s=t_s, roll_rad=roll_rad, pitch_rad=pitch_rad)


def test_interpolates_between_samples_and_is_none_outside() -> None:
    h = AttitudeHistory(horizon_s=2.0)
    assert h.at(0.0) is None and h.latest is None and len(h) == 0
    assert h.append(_att(0.0, 0.0, 0.2)) and h.append(_att(0.1, 0.1, 0.0))
    mid = h.at(0.025)
    assert mid is not None and mid.t_s == 0.025
    assert mid.roll_rad == pytest.approx(0.025) and mid.pitch_rad == pytest.approx(0.15)
    assert h.at(-0.01) is None and h.at(0.11) is None and h.at(math.nan) is None
    assert h.latest == _att(0.1, 0.1, 0.0)


def test_a_repeat_or_older_sample_changes_nothing() -> None:
    h = AttitudeHistory(horizon_s=2.0)
    h.append(_att(1.0, 0.1))
    assert not h.append(_att(1.0, 0.5))        # the same sample time again
    assert not h.append(_att(0.5, 0.5))        # older
    assert h.times_s == (1.0,) and h.samples == (_att(1.0, 0.1),)


def test_keeps_the_horizon_trimming_in_batches() -> None:
    h = AttitudeHistory(horizon_s=1.0, trim_slack_s=0.5)
    for k in range(31):                        # 0.0 .. 3.0 s at 10 Hz
        h.append(_att(0.1 * k))
    times = h.times_s
    assert times[-1] == pytest.approx(3.0)
    assert 3.0 - 1.5 <= times[0] <= 3.0 - 1.0 + 1e-9   # trimmed, but not every sample
    assert h.at(3.0 - 0.9) is not None and h.at(0.5) is None
    assert list(times) == sorted(times) and len(times) == len(h.samples)


def test_clear_empties_it() -> None:
    h = AttitudeHistory(horizon_s=2.0)
    h.append(_att(5.0))
    h.clear()
    assert len(h) == 0 and h.at(5.0) is None
    assert h.append(_att(0.1))                 # a restarted clock starts over


@pytest.mark.parametrize(("field", "value"), [("horizon_s", 0.0), ("horizon_s", math.inf),
                                              ("horizon_s", True), ("trim_slack_s", -1.0),
                                              ("trim_slack_s", math.nan)])
def test_bad_sizes_are_refused_naming_the_field(field: str, value: object) -> None:
    kwargs: dict[str, object] = {"horizon_s": 2.0, field: value}
    with pytest.raises(ValueError, match=f"AttitudeHistory.{field}"):
        AttitudeHistory(**kwargs)  # type: ignore[arg-type]
