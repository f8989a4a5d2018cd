"""Rendering ahead (perch.sim.pipeline, ``render_ahead``): a consumed frame's pixels drawn
on a thread beside the loop give the same images and the same run, bit for bit, as
drawing them at the capture; an error of the drawing thread reaches the run."""

from __future__ import annotations

from concurrent.futures import Future
from typing import Any

import numpy as np
import pytest

from perch.camera import CameraModel
from perch.pattern import PAPER_PATTERN
from perch.sim.clock import LockstepClock
from perch.sim.loop import RunSeeds, SimulationLoop, build_world
from perch.sim.render import RenderError
from perch.sim.results import FrameRecord
from perch.sim.scenario import scenario_from_dict
from perch.sim.vehicle import BuiltinVehicle

#: Hovering 1.2 m above the robot, off-centre, moving to the centre: ~14 rendered frames
#: with noise and motion blur, about a second of wall time.
SHORT = {"name": "short", "duration_s": 1.0,
         "vehicle": {"airborne": True, "height_m": 1.2, "offset_x_m": 0.15,
                     "offset_y_m": -0.1, "yaw_deg": 10},
         "timeline": [{"at_s": 0.1, "command": {"type": "set_mode", "mode": "autonomous"}},
                      {"delay_s": 0.1, "command": {"type": "goto", "x_m": 0.0, "y_m": 0.0,
                                                   "z_m": 1.0, "yaw_deg": 0}}]}


def _loop(render_ahead: bool, seed: int = 3,
          frames: list[FrameRecord] | None = None) -> SimulationLoop:
    scenario = scenario_from_dict(SHORT)
    world = build_world(scenario, RunSeeds.from_seed(seed))
    camera = CameraModel.paper_default()
    return SimulationLoop(scenario, seed, world=world, vehicle=BuiltinVehicle(world, camera),
                          clock=LockstepClock(), camera=camera, pattern=PAPER_PATTERN,
                          on_frame=None if frames is None else frames.append,
                          render_ahead=render_ahead)


def _run(render_ahead: bool) -> tuple[Any, list[FrameRecord], SimulationLoop]:
    frames: list[FrameRecord] = []
    loop = _loop(render_ahead, frames=frames)
    ended = loop.run()
    return loop.result(loop.scenario, ended, loop.now_s(), 1.0), frames, loop


def test_rendering_ahead_gives_the_same_images_and_the_same_run() -> None:
    ahead, frames_ahead, loop = _run(True)
    at_once, frames_at_once, _ = _run(False)
    assert len(frames_ahead) == len(frames_at_once) >= 10
    for a, b in zip(frames_ahead, frames_at_once, strict=True):
        assert a.t_capture_s == b.t_capture_s
        assert np.array_equal(a.image, b.image)  # noise and blur included, byte for byte
    assert sum(f.result is not None and f.result.estimate is not None
               for f in frames_ahead) >= 8  # the images were of the pattern
    for table in ("log", "frames"):
        a, b = getattr(ahead, table), getattr(at_once, table)
        for name in a.columns:
            x, y = np.asarray(a[name]), np.asarray(b[name])
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), (table, name)
    assert loop.pipeline._drawer is None  # the result closed the drawing thread


def test_frames_are_drawn_on_the_pipelines_thread_while_the_loop_goes_on() -> None:
    loop = _loop(True)
    loop.start()
    pipeline = loop.pipeline
    while not pipeline.jobs:
        loop.n += 1
        loop.sense_and_control(loop.n, loop.vehicle.step(loop.n))
    assert isinstance(pipeline.jobs[0][2], Future)  # the capture queued the drawing
    pipeline.close()
    assert pipeline._drawer is None
    pipeline.close()  # idempotent


def test_a_render_error_of_the_drawing_thread_reaches_the_run() -> None:
    loop = _loop(True)
    renderer = loop.pipeline.renderer
    assert renderer is not None

    def broken(*args: Any, **kwargs: Any) -> np.ndarray:
        raise RenderError("motion_blur_px must be finite, got (nan, 0.0)")

    renderer.render_from_body = broken  # type: ignore[method-assign]
    with pytest.raises(RenderError, match="motion_blur_px must be finite"):
        loop.run()
    loop.pipeline.close()


def test_poses_the_simulator_checked_render_the_same_image_unchecked() -> None:
    from perch.geometry import transform_from
    from perch.sim.ground import GroundTexture
    from perch.sim.render import Renderer

    camera = CameraModel.paper_default()
    renderer = Renderer(camera, PAPER_PATTERN, GroundTexture.uniform(texels=256))
    c, s = np.cos(0.4), np.sin(0.4)
    T_w_b = transform_from(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]),
                           [0.1, -0.2, 2.0])
    T_w_p = transform_from(np.eye(3), [0.0, 0.0, 0.3])
    T_w_q = transform_from(np.eye(3), [0.6, 0.2, 0.3])  # another robot's platform, in view
    options = {"motion_blur_px": (1.5, -0.5), "others": [(renderer, T_w_q)]}
    checked = renderer.render_from_body(T_w_b, T_w_p, **options)  # type: ignore[arg-type]
    trusted = renderer.render_from_body(T_w_b, T_w_p, poses_checked=True,
                                        **options)  # type: ignore[arg-type]
    assert np.array_equal(checked, trusted) and checked.std() > 10
    bad = T_w_b.copy()
    bad[0, 0] = np.nan  # not given as checked: refused, naming what is wrong
    with pytest.raises(ValueError, match="non-finite"):
        renderer.render_from_body(bad, T_w_p)
