"""docs/estimator.md lists every key ``perch estimate --json`` writes, and no other."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from perch.cli import main
from perch.vision.estimator import DuplicateMarker

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "perch" / "data" / "sample_2m.png"
HEADING = "## `perch estimate --json`: every key"


def documented_keys() -> set[str]:
    text = (ROOT / "docs" / "estimator.md").read_text(encoding="utf-8")
    assert HEADING in text
    section = text.split(HEADING, 1)[1].split("\n## ", 1)[0]
    keys = re.findall(r"^\| `([^`]+)` \|", section, flags=re.MULTILINE)
    assert len(keys) == len(set(keys)), "a key is listed twice"
    return set(keys)


def flat_keys(value: Any, prefix: str = "") -> set[str]:
    """``a``, ``a.b`` for nested objects, ``a[].b`` for objects in lists."""
    keys: set[str] = set()
    if isinstance(value, dict):
        for key, item in value.items():
            name = f"{prefix}.{key}" if prefix else key
            keys |= {name} | flat_keys(item, name)
    elif isinstance(value, list):
        for item in value:
            keys |= flat_keys(item, prefix + "[]")
    return keys


def test_every_key_written_is_documented_and_every_documented_key_written(tmp_path, capsys):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 848), 200, dtype=np.uint8))
    status = main(["estimate", "--json", str(SAMPLE), str(blank), str(tmp_path / "none.png")])
    assert status == 1  # the missing image
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [line["detected"] for line in lines] == [True, False, False]
    assert "reason" in lines[1] and "error" in lines[2]
    written = set().union(*(flat_keys(line) for line in lines))
    # a duplicate marker is reported by DuplicateMarker.as_dict (the sample has none)
    duplicate = DuplicateMarker(7, ((1.0, 2.0), (3.0, 4.0)), None, "dropped")
    written |= flat_keys({"duplicates": [duplicate.as_dict()]})
    documented = documented_keys()
    assert written - documented == set(), "written but not in docs/estimator.md"
    assert documented - written == set(), "in docs/estimator.md but never written"


def test_the_documented_sample_pose_is_what_the_command_says(capsys):
    assert main(["estimate", "--json", str(SAMPLE)]) == 0
    pose = json.loads(capsys.readouterr().out)["uav_in_pattern"]
    text = (ROOT / "docs" / "estimator.md").read_text(encoding="utf-8")
    shown = re.search(r'"uav_in_pattern": \{"x": ([-\d.]+), "y": ([-\d.]+), "z": ([-\d.]+), '
                      r'"yaw": ([-\d.]+)\}', text)
    assert shown is not None
    for key, value in zip(("x", "y", "z", "yaw"), shown.groups(), strict=True):
        assert abs(pose[key] - float(value)) < 1e-3, key
