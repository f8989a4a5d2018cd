"""Config files: YAML 1.2 floats, duplicate keys, non-UTF-8 and oversized files, in every
perch config reader (control, mission, scenario, pattern), with the file named."""

from __future__ import annotations

import pytest

from perch.configfile import MAX_CONFIG_BYTES, DuplicateKeyError, load_json, load_yaml
from perch.control import ControlConfigError, load_control_config
from perch.mission import MissionConfigError, load_mission_config
from perch.pattern import PatternError, load_pattern
from perch.sim.scenario import ScenarioError, load_scenario

SCENARIO = """name: t
camera: {exposure_s: 8e-3}
timeline:
  - {at_s: 1E-1, command: {type: takeoff, height_m: 1.5}}
"""


def test_yaml_reads_exponent_numbers_as_yaml_1_2_does():
    data = load_yaml("a: 1e9\nb: 1E-3\nc: .5\nd: -2.5e+3\ne: 12\nf: e9\ng: 1e\nh: '1e9'\n")
    assert data == {"a": 1e9, "b": 1e-3, "c": 0.5, "d": -2500.0, "e": 12, "f": "e9",
                    "g": "1e", "h": "1e9"}
    assert isinstance(data["e"], int)


def test_exponent_numbers_reach_every_config(tmp_path):
    control = tmp_path / "control.yaml"
    control.write_text("dt_s: 5e-2\nx: {max_speed: 8E-1}\n")
    cfg = load_control_config(control)
    assert cfg.dt_s == 0.05 and cfg.x.max_speed == 0.8
    mission = tmp_path / "mission.yaml"
    mission.write_text("land_xy_error_m: 5e-2\n")
    assert load_mission_config(mission).land_xy_error_m == 0.05
    scenario = tmp_path / "s.yaml"
    scenario.write_text(SCENARIO)
    s = load_scenario(scenario)
    assert s.camera.exposure_s == 0.008 and s.timeline[0].trigger.at_s == 0.1
    pattern = tmp_path / "p.yaml"
    pattern.write_text("markers: [{id: 1, side_m: 1e-1, x_m: 0, y_m: 0}]\n")
    assert load_pattern(pattern).markers[0].side_m == 0.1


def test_duplicate_keys_are_refused_naming_key_and_line(tmp_path):
    with pytest.raises(DuplicateKeyError, match=r"duplicate key 'a' at line 3 \(first given "
                                                r"at line 1\)"):
        load_yaml("a: 1\nb: 2\na: 3\n")
    assert load_yaml("base: &b {a: 1}\nd:\n  <<: *b\n  a: 2\n")["d"] == {"a": 2}  # merge
    with pytest.raises(DuplicateKeyError, match="duplicate key 'a'"):
        load_json('{"a": 1, "a": 2}')
    cases = [
        ("s.yaml", "name: t\nseed: 1\nseed: 2\ntimeline: [{command: land}]\n", load_scenario,
         ScenarioError, "duplicate key 'seed' at line 3"),
        ("c.yaml", "x:\n  kp_per_s: 0.4\n  kp_per_s: 4\n", load_control_config,
         ControlConfigError, "duplicate key 'kp_per_s' at line 3"),
        ("m.json", '{"coast_s": 1, "coast_s": 2}', load_mission_config, MissionConfigError,
         "duplicate key 'coast_s'"),
        ("p.yaml", "markers:\n  - {id: 1, side_m: 0.1, x_m: 0, x_m: 1, y_m: 0}\n", load_pattern,
         PatternError, "duplicate key 'x_m' at line 2"),
        ("p.csv", "id,side_m,x_m,x_m,y_m\n1,0.1,0,1,0\n", load_pattern, PatternError,
         r"\['x_m'\] given twice"),
    ]
    for name, text, load, error, message in cases:
        path = tmp_path / name
        path.write_text(text)
        with pytest.raises(error, match=message) as info:
            load(path)
        assert str(path) in str(info.value)


@pytest.mark.parametrize("name, load, error", [
    ("c.yaml", load_control_config, ControlConfigError),
    ("m.toml", load_mission_config, MissionConfigError),
    ("s.yaml", load_scenario, ScenarioError),
    ("p.yaml", load_pattern, PatternError),
])
def test_non_utf8_and_oversized_files_are_refused_naming_the_file(tmp_path, name, load, error):
    path = tmp_path / name
    path.write_bytes(b"dt_s: 0.05 # caf\xe9\n")  # Latin-1
    with pytest.raises(error) as info:
        load(path)
    assert not isinstance(info.value, UnicodeDecodeError)
    assert str(path) in str(info.value) and "not UTF-8" in str(info.value)
    assert "0xe9 at offset 16" in str(info.value)
    path.write_bytes(b"# " + b"x" * MAX_CONFIG_BYTES + b"\n")
    with pytest.raises(error, match=f"larger than {MAX_CONFIG_BYTES} bytes"):
        load(path)
