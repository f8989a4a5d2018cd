"""A bool is never a number: ``True`` (an ``int`` to Python) is refused wherever perch
checks a number, with the module's own error naming the field, as perch.checks says."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from perch.control.pi import DiscretePI
from perch.evaluation.campaign import CampaignError, Randomization
from perch.logs.mcap_log import ns_from_s
from perch.pattern import PAPER_PATTERN, Pattern, PatternError
from perch.sim.clock import WallClock
from perch.sim.ground import GroundError, GroundTexture, make_ground
from perch.sim.outputs import CameraVideo
from perch.vision.detect import DetectorConfig
from perch.vision.estimator import EstimatorConfig


def _sim_autopilot_with_a_bool_history() -> object:
    from perch.sim.autopilot import SimAutopilot
    from perch.sim.multirotor import MultirotorConfig
    from perch.sim.robot import Robot, RobotConfig
    from perch.sim.wind import Wind, WindConfig
    from perch.sim.world import World

    cfg = MultirotorConfig.default()
    world = World(cfg, Robot(RobotConfig(), cfg.dt_s, ()),
                  Wind(WindConfig(), cfg.dt_s, np.random.default_rng(0)),
                  np.random.default_rng(1))
    return SimAutopilot(world, history_s=True)


def _pattern_with_a_bool_side() -> object:
    first = PAPER_PATTERN.markers[0]
    marker = type(first)(marker_id=first.marker_id, side_m=True, x_m=first.x_m, y_m=first.y_m)
    return Pattern((marker,))


CASES: list[tuple[str, Callable[[Path], object], type[Exception], str]] = [
    ("logs.ns_from_s", lambda _: ns_from_s(True), ValueError, "True"),
    ("control.DiscretePI dt_s",
     lambda _: DiscretePI(kp=1.0, ki=0.0, dt_s=True, output_limit=1.0), ValueError, "dt_s"),
    ("control.DiscretePI elapsed_s",
     lambda _: DiscretePI(kp=1.0, ki=0.0, dt_s=0.1, output_limit=1.0)
     .integration_step_s(True),
     ValueError, "elapsed_s"),
    ("vision.EstimatorConfig", lambda _: EstimatorConfig(max_tilt_deg=True), ValueError,
     "EstimatorConfig.max_tilt_deg"),
    ("vision.DetectorConfig", lambda _: DetectorConfig(roi_margin=True), ValueError,
     "DetectorConfig.roi_margin"),
    ("pattern marker side", lambda _: _pattern_with_a_bool_side(), PatternError, "side_m"),
    ("campaign range", lambda _: Randomization(wind_speed_m_s=(True, 2.0)), CampaignError,
     "wind_speed_m_s"),
    ("sim.SimAutopilot history_s", lambda _: _sim_autopilot_with_a_bool_history(), ValueError,
     "SimAutopilot.history_s"),
    ("sim.WallClock speedup", lambda _: WallClock(speedup=True), ValueError, "speedup"),
    ("sim ground texel size",
     lambda _: make_ground("grass", np.random.default_rng(0), size_m=True), GroundError,
     "size_m"),
    ("sim ground texture",
     lambda _: GroundTexture(np.zeros((4, 4), np.uint8), m_per_texel=True), GroundError,
     "m_per_texel"),
    ("sim.CameraVideo scale", lambda tmp: CameraVideo(tmp / "v.mp4", scale=True), ValueError,
     "scale"),
]


@pytest.mark.parametrize(("where", "call", "error", "names"), CASES,
                         ids=[case[0] for case in CASES])
def test_true_is_refused_as_a_number(where: str, call: Callable[[Path], object],
                                     error: type[Exception], names: str,
                                     tmp_path: Path) -> None:
    with pytest.raises(error, match=names) as caught:
        call(tmp_path)
    assert "True" in str(caught.value)
