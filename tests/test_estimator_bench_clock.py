"""The estimator benchmark times each frame with the clock it is given
(``benchmarks/bench_estimator.py --cpu-time`` passes the thread's CPU time), so that
ratios on a busy machine can leave out the time spent waiting for a core."""

from __future__ import annotations

import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from perch.camera import CameraModel
from perch.evaluation.bench import measure_throughput
from perch.messages import Attitude
from perch.pattern import PAPER_PATTERN


class _BlankViews:
    """Stands in for ViewRenderer: blank frames (no rendering, nothing to find)."""

    camera = CameraModel.paper_default()
    pattern = PAPER_PATTERN

    def render(self, height_m, **_):
        image = np.full((self.camera.height_px, self.camera.width_px), 128, np.uint8)
        return SimpleNamespace(image=image, attitude=Attitude(0.0, 0.0, 0.0))


def test_measure_throughput_reads_the_given_clock():
    # A clock that advances 1 ms per reading: each frame reads it 3 times (before
    # perch, between, after the baseline), so both take exactly 1 ms a frame.
    ticks = itertools.count()
    result = measure_throughput(_BlankViews(), n_frames=3, repeats=1, sequence="following",
                                clock=lambda: next(ticks) * 1e-3)
    assert result.perch_mean_ms == pytest.approx(1.0)
    assert result.baseline_mean_ms == pytest.approx(1.0)
    assert result.mean_ratios == pytest.approx((1.0,))
    assert next(ticks) == 3 * 3


def test_measure_throughput_alternates_which_goes_first(monkeypatch):
    # The first to read a frame pays for bringing it into the cache (perch's time
    # was 15 % higher first than second), so neither may always go first.
    from perch.evaluation import bench

    order = []
    real_perch, real_base = bench.PoseEstimator.process, bench.PlainBaseline.process
    monkeypatch.setattr(bench.PoseEstimator, "process",
                        lambda self, *a: order.append("perch") or real_perch(self, *a))
    monkeypatch.setattr(bench.PlainBaseline, "process",
                        lambda self, *a: order.append("opencv") or real_base(self, *a))
    measure_throughput(_BlankViews(), n_frames=4, repeats=1, sequence="following")
    assert order == ["perch", "opencv", "opencv", "perch"] * 2
