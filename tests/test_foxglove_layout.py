"""docs/foxglove/perch.json: every panel of the layout reads a topic (and field) perch writes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from perch.camera import CameraModel
from perch.logs import FlightLogReader, FlightLogWriter
from perch.messages import Attitude, PoseEstimate, RelativePose, VelocitySetpoint
from perch.mission.commands import Mode
from perch.mission.types import Action, ControllerOutput
from perch.pattern import PAPER_PATTERN

LAYOUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove" / "perch.json"


def _message_paths(layout: dict[str, Any]) -> list[str]:
    paths: list[str] = []
    for panel_id, config in layout["configById"].items():
        kind = panel_id.split("!")[0]
        if kind in ("Plot", "StateTransitions"):
            paths += [p["value"] for p in config["paths"]]
        elif kind == "Image":
            paths += [config["imageMode"]["imageTopic"], config["imageMode"]["calibrationTopic"]]
        elif kind == "3D":
            paths += list(config["topics"])
        elif kind == "RawMessages":
            paths.append(config["topicPath"])
        elif kind == "RosOut":
            paths.append(config["topicToRender"])
    return paths


def _panel_ids(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _panel_ids(node["first"]) + _panel_ids(node["second"])


def _log(path: Path) -> None:
    pose = RelativePose(0.1, 0.2, 1.5, 0.3)
    estimate = PoseEstimate(t_s=0.1, pattern_in_stabilized=pose, uav_in_pattern=pose,
                            method="board", marker_ids=(227,), marker_areas_px=(900.0,),
                            reprojection_error_px=0.2)
    sp = VelocitySetpoint(0.1, 0.1, 0.0, 0.0, 0.0)
    with FlightLogWriter(path, camera=CameraModel.paper_default(), pattern=PAPER_PATTERN,
                         clock="sim") as log:
        log.write_frame(0.1, np.zeros((480, 848), np.uint8))
        log.write_attitude(Attitude(0.1, 0.0, 0.0))
        log.write_estimate(estimate)
        log.write_setpoint(sp)
        log.write_controller(ControllerOutput(t_s=0.1, action=Action.SEND_VELOCITY,
                                              mode=Mode.AUTONOMOUS, state="follow", setpoint=sp))
        log.write_truth(0.1, {"uav_in_pattern": pose.as_dict()})
        log.write_event(0.1, "timeline: land")


def _has_field(value: Any, fields: list[str]) -> bool:
    for name in fields:
        if not isinstance(value, dict) or name not in value:
            return False
        value = value[name]
    return True


def test_every_layout_topic_and_field_is_in_a_perch_log(tmp_path: Path) -> None:
    layout = json.loads(LAYOUT.read_text(encoding="utf-8"))
    assert sorted(_panel_ids(layout["layout"])) == sorted(layout["configById"])
    path = tmp_path / "log.mcap"
    _log(path)
    with FlightLogReader(path) as reader:
        topics = set(reader.channels)
    from mcap.reader import make_reader

    json_messages: dict[str, Any] = {}
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json":
                json_messages[channel.topic] = json.loads(message.data)
    paths = _message_paths(layout)
    assert len(paths) >= 15
    for message_path in paths:
        topic = next((t for t in sorted(topics, key=len, reverse=True)
                      if message_path == t or message_path.startswith(t + ".")), None)
        assert topic is not None, f"{message_path}: no such topic in a perch log ({topics})"
        fields = message_path[len(topic) + 1:].split(".") if message_path != topic else []
        if fields:
            assert _has_field(json_messages[topic], fields), message_path
