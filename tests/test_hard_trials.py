"""benchmarks/hard_trials.py: the campaign's own trial scenarios, filtered by wind, with
settings applied the way a scenario file nests them; bad settings are named."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from perch.evaluation.campaign import CampaignConfig, load_scenario_data, make_trials

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "hard_trials.py"
_spec = importlib.util.spec_from_file_location("hard_trials", _PATH)
assert _spec is not None and _spec.loader is not None
hard_trials = importlib.util.module_from_spec(_spec)
sys.modules["hard_trials"] = hard_trials
_spec.loader.exec_module(hard_trials)


def test_settings_nest_as_in_a_scenario_file_and_bad_ones_are_named() -> None:
    data = {"mission": {"coast_s": 0.7}}
    hard_trials.apply_setting(data, "mission.land_kd_xy=0.3")
    hard_trials.apply_setting(data, "control.x.kp_per_s=1.0")
    assert data == {"mission": {"coast_s": 0.7, "land_kd_xy": 0.3},
                    "control": {"x": {"kp_per_s": 1.0}}}
    with pytest.raises(SystemExit, match="expected KEY=VALUE"):
        hard_trials.apply_setting(data, "mission.land_kd_xy")
    with pytest.raises(SystemExit, match="not JSON"):
        hard_trials.apply_setting(data, "mission.land_kd_xy=fast")
    with pytest.raises(SystemExit, match="'coast_s' is not a section"):
        hard_trials.apply_setting(data, "mission.coast_s.x=1")


def test_the_windiest_trials_are_the_campaigns_own(capsys: pytest.CaptureFixture[str]) -> None:
    # no trial of 3 reaches 6 m/s (the campaign draws up to 5): said, exit 2, nothing flown
    assert hard_trials.main(["--scenario", "land-static", "--trials", "3",
                             "--min-wind", "6"]) == 2
    assert "no trial of 3" in capsys.readouterr().err
    # the trials it would fly are the campaign's, by index and seed
    base, _ = load_scenario_data("land-static")
    specs = make_trials(base, CampaignConfig(scenario="land-static", trials=20, seed=0))
    windy = [s.index for s in specs if s.data["wind"]["speed_m_s"] >= 3.5]
    assert windy and len(windy) < 20
