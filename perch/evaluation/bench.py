"""Benchmarks in one place: estimator throughput against plain OpenCV, accuracy,
detection range, and the simulator's speed relative to real time.

Each ``measure_*`` function returns plain data (frozen dataclasses) and each
``format_*`` turns it into a markdown table; :func:`run_all` does all of them
(``perch bench``, ``benchmarks/bench_estimator.py``, ``benchmarks/bench_sim.py``).
Images are rendered first (not timed) over the solar-farm ground; OpenCV is
held to one thread by the callers. The baseline is plain OpenCV: default
``cv2.aruco`` detector parameters on the full image every frame and
per-marker ``solvePnP`` (IPPE_SQUARE).
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from perch.camera import CameraModel
from perch.geometry import relative_pose_from_transform
from perch.pattern import PAPER_PATTERN, Pattern
from perch.vision import EstimatorConfig, PoseEstimator

from .views import View, ViewRenderer, yaw_error_rad

__all__ = [
    "SEQUENCES",
    "AccuracyRow",
    "PlainBaseline",
    "RangeRow",
    "SimSpeed",
    "Throughput",
    "detection_limits",
    "format_accuracy",
    "format_range",
    "format_sim_speed",
    "format_throughput",
    "measure_accuracy",
    "measure_detection_range",
    "measure_sim_speed",
    "measure_throughput",
    "run_all",
    "sequence_frames",
]

#: Heights (m) of the detection range sweep.
RANGE_HEIGHTS_M = (0.2, 0.25, 0.3, 0.5, 1.0, 2.0, 4.0, 6.0, 8.0, 10.0, 11.0, 12.0, 13.0, 14.0)


class PlainBaseline:
    """Default ArUco parameters, full image, per-marker solvePnP: plain OpenCV."""

    def __init__(self, camera: CameraModel, pattern: Pattern = PAPER_PATTERN) -> None:
        self.camera = camera
        self.pattern = pattern
        self.detector = cv2.aruco.ArucoDetector(pattern.aruco_dictionary(),
                                                cv2.aruco.DetectorParameters())

    def process(self, image: NDArray[np.uint8]) -> int:
        """Number of pattern markers found and solved in ``image``."""
        corners, ids, _ = self.detector.detectMarkers(image)
        n = 0
        if ids is not None:
            for c, i in zip(corners, ids.ravel(), strict=True):
                marker = self.pattern.by_id.get(int(i))
                if marker is None:
                    continue
                cv2.solvePnP(marker.corners_i(), c.reshape(4, 1, 2), self.camera.camera_matrix,
                             self.camera.distortion, flags=cv2.SOLVEPNP_IPPE_SQUARE)
                n += 1
        return n


# --------------------------------------------------------------------------- throughput

#: The throughput sequences: name -> what it is.
SEQUENCES = {
    "descending": "descending 12 m -> 0.25 m (geometric), drifting, turning, rolling",
    "following": "at 3 m over the moving robot: the pattern crosses the view and leaves it",
}


def sequence_frames(views: ViewRenderer, name: str, n_frames: int = 300) -> list[View]:
    """The rendered frames (30 fps, sensor noise sigma 2) of a throughput sequence
    (:data:`SEQUENCES`)."""
    frames = []
    for k in range(n_frames):
        t = k / 30.0
        s = k / max(n_frames - 1, 1)
        if name == "descending":
            h = 12.0 * (0.25 / 12.0) ** s
            frames.append(views.render(h, x_m=0.02 * h * math.sin(1.3 * t),
                                       y_m=0.02 * h * math.cos(0.9 * t), yaw_rad=0.3 * t,
                                       roll_rad=0.06 * math.sin(3 * t),
                                       pitch_rad=0.05 * math.cos(2.5 * t), noise_sigma=2.0,
                                       seed=k))
        elif name == "following":
            frames.append(views.render(3.0 + 0.3 * math.sin(0.7 * t), x_m=-1.5 + 3.8 * s,
                                       y_m=0.3 * math.sin(0.8 * t),
                                       yaw_rad=0.2 * math.sin(0.5 * t),
                                       roll_rad=0.08 * math.sin(2 * t),
                                       pitch_rad=0.08 * math.cos(1.7 * t), noise_sigma=2.0,
                                       seed=1000 + k))
        else:
            raise ValueError(f"unknown throughput sequence {name!r}; known: {sorted(SEQUENCES)}")
    return frames


@dataclass(frozen=True)
class Throughput:
    """Per-frame time of perch's estimator and of the baseline over one sequence.

    Times are medians over the repeats of each run's mean and 95th percentile
    (ms per frame); the ratios (baseline / perch, per run) are the figures that
    count on a shared machine. ``lost`` counts frames where the baseline found
    a pattern marker and perch gave no pose.
    """

    sequence: str
    frames: int
    repeats: int
    perch_mean_ms: float
    perch_p95_ms: float
    baseline_mean_ms: float
    baseline_p95_ms: float
    mean_ratios: tuple[float, ...]
    p95_ratios: tuple[float, ...]
    perch_found: int
    baseline_found: int
    lost: int

    @property
    def ratio(self) -> float:
        """Median over runs of baseline mean / perch mean."""
        return statistics.median(self.mean_ratios)

    @property
    def p95_ratio(self) -> float:
        """Median over runs of baseline p95 / perch p95."""
        return statistics.median(self.p95_ratios)


def measure_throughput(views: ViewRenderer, n_frames: int = 300, repeats: int = 3,
                       sequence: str = "descending",
                       clock: Callable[[], float] = time.perf_counter) -> Throughput:
    """Time perch and the plain OpenCV baseline on the frames of ``sequence``.

    clock : seconds; ``time.perf_counter`` (wall clock, the default) or
        ``time.thread_time`` (this thread's CPU time: on a machine shared with
        other jobs it leaves out the time the thread waits for a core).
    """
    frames = sequence_frames(views, sequence, n_frames)
    # Interleaved: each frame goes through perch, then the baseline, so that a
    # change of machine load during the run affects both alike (the machine
    # is shared; the ratio is the figure that counts).
    runs = []
    found_ours = found_base = lost = 0
    for _ in range(repeats):
        estimator = PoseEstimator(views.camera, views.pattern)
        baseline = PlainBaseline(views.camera, views.pattern)
        t_ours, t_base = [], []
        found_ours = found_base = lost = 0
        for f in frames:
            t0 = clock()
            ours = estimator.process(f.image, f.attitude).estimate is not None
            t1 = clock()
            base = baseline.process(f.image) > 0
            t2 = clock()
            t_ours.append(t1 - t0)
            t_base.append(t2 - t1)
            found_ours += ours
            found_base += base
            lost += base and not ours
        runs.append((1e3 * float(np.mean(t_ours)), 1e3 * float(np.percentile(t_ours, 95)),
                     1e3 * float(np.mean(t_base)), 1e3 * float(np.percentile(t_base, 95))))
    med = [statistics.median(r[k] for r in runs) for k in range(4)]
    return Throughput(sequence, n_frames, repeats, med[0], med[1], med[2], med[3],
                      tuple(r[2] / r[0] for r in runs), tuple(r[3] / r[1] for r in runs),
                      found_ours, found_base, lost)


def format_throughput(results: Sequence[Throughput]) -> str:
    """One table for all sequences, then the ratios of each run."""
    r0 = results[0]
    lines = [f"## Throughput: {r0.frames} frames per sequence at 30 fps, one thread, each "
             f"frame through perch then plain OpenCV, median of {r0.repeats} runs",
             "| sequence | estimator | mean ms/frame | p95 ms/frame | frames with a pose "
             "(OpenCV: >= 1 marker) |",
             "|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.sequence} | plain OpenCV baseline | {r.baseline_mean_ms:.2f} | "
                     f"{r.baseline_p95_ms:.2f} | {r.baseline_found}/{r.frames} |")
        lines.append(f"| {r.sequence} | perch (board, tracking) | {r.perch_mean_ms:.2f} | "
                     f"{r.perch_p95_ms:.2f} | {r.perch_found}/{r.frames} |")
    for r in results:
        lines.append(f"{r.sequence} ({SEQUENCES[r.sequence]}): ratio OpenCV / perch, mean "
                     f"{r.ratio:.2f}x, p95 {r.p95_ratio:.2f}x (runs: mean "
                     f"{', '.join(f'{x:.2f}' for x in r.mean_ratios)}; p95 "
                     f"{', '.join(f'{x:.2f}' for x in r.p95_ratios)}); frames OpenCV "
                     f"finds without a perch pose: {r.lost}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- accuracy


@dataclass(frozen=True)
class AccuracyRow:
    """Errors of one method at one height: position (m, 3D) and yaw (rad)."""

    height_m: float
    method: str
    position_p50_m: float
    position_p95_m: float
    yaw_p50_rad: float
    yaw_p95_rad: float
    missing: int
    views: int


def _accuracy_poses(views: ViewRenderer, height_m: float, n: int, rng: np.random.Generator
                    ) -> list[dict[str, float]]:
    poses: list[dict[str, float]] = []
    while len(poses) < n:
        roll, pitch = np.radians(rng.uniform(-20, 20, 2))
        yaw = float(rng.uniform(-math.pi, math.pi))
        c, s = math.cos(yaw), math.sin(yaw)
        # Forward/left offset (body, level) that puts the tilted camera's axis over the pattern.
        fwd, left = -height_m * math.tan(pitch), height_m * math.tan(roll)
        jitter = rng.uniform(-0.08, 0.08, 2) * height_m
        pose = dict(height_m=height_m, yaw_rad=yaw, roll_rad=float(roll),
                    pitch_rad=float(pitch),
                    x_m=float(-(c * fwd - s * left) + jitter[0]),
                    y_m=float(-(s * fwd + c * left) + jitter[1]))
        if views.pattern_in_view(pose["height_m"], pose["x_m"], pose["y_m"], pose["yaw_rad"],
                                 pose["roll_rad"], pose["pitch_rad"]):
            poses.append(pose)
    return poses


def measure_accuracy(views: ViewRenderer, n_per_height: int = 60,
                     heights_m: Sequence[float] = (1.0, 2.0, 3.0, 4.0), seed: int = 2023
                     ) -> list[AccuracyRow]:
    """Roll and pitch uniform in +-20 deg, random yaw, noise sigma 2, pattern in view."""
    rng = np.random.default_rng(seed)
    rows = []
    for h in heights_m:
        poses = _accuracy_poses(views, h, n_per_height, rng)
        rendered = [views.render(**pose, noise_sigma=2.0, seed=k) for k, pose in enumerate(poses)]
        for method in ("paper", "board"):
            estimator = PoseEstimator(views.camera, views.pattern,
                                      EstimatorConfig(method=method))
            pos, yaw, missing = [], [], 0
            for view in rendered:
                estimator.reset()
                est = estimator.process(view.image, view.attitude).estimate
                if est is None:
                    missing += 1
                    continue
                truth = relative_pose_from_transform(view.T_s_p)
                e = est.pattern_in_stabilized
                pos.append(math.dist((e.x_m, e.y_m, e.z_m), (truth.x_m, truth.y_m, truth.z_m)))
                yaw.append(yaw_error_rad(e.yaw_rad, truth.yaw_rad))
            nan = float("nan")
            rows.append(AccuracyRow(
                h, method,
                float(np.percentile(pos, 50)) if pos else nan,
                float(np.percentile(pos, 95)) if pos else nan,
                float(np.percentile(yaw, 50)) if yaw else nan,
                float(np.percentile(yaw, 95)) if yaw else nan, missing, len(rendered)))
    return rows


def format_accuracy(rows: Sequence[AccuracyRow]) -> str:
    n = rows[0].views if rows else 0
    lines = [f"## Accuracy: roll and pitch uniform in +-20 deg, random yaw, sensor noise "
             f"sigma 2, {n} views per height (pattern fully in view)",
             "| height | method | position p50 (cm) | p95 (cm) | p95 / height | yaw p50 (deg) "
             "| yaw p95 (deg) | no pose |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.height_m:g} m | {r.method} | {100 * r.position_p50_m:.2f} | "
                     f"{100 * r.position_p95_m:.2f} | "
                     f"{100 * r.position_p95_m / r.height_m:.2f} % | "
                     f"{math.degrees(r.yaw_p50_rad):.2f} | {math.degrees(r.yaw_p95_rad):.2f} | "
                     f"{r.missing} |")
    return "\n".join(lines)


# --------------------------------------------------------------------------- detection range


@dataclass(frozen=True)
class RangeRow:
    """Detection at one height, camera straight down over the pattern."""

    height_m: float
    frames: int
    perch_with_pose: int
    baseline_with_marker: int
    median_markers: float

    @property
    def fraction(self) -> float:
        return self.perch_with_pose / self.frames


def measure_detection_range(views: ViewRenderer, frames_per_height: int = 20,
                            heights_m: Sequence[float] = RANGE_HEIGHTS_M, seed: int = 7
                            ) -> list[RangeRow]:
    """Camera straight down over the pattern origin with small random drift and yaw,
    sensor noise sigma 2; perch (tracking across each height's frames) and the baseline."""
    rng = np.random.default_rng(seed)
    baseline = PlainBaseline(views.camera, views.pattern)
    rows = []
    for h in heights_m:
        estimator = PoseEstimator(views.camera, views.pattern)
        ok = base_ok = 0
        counts = []
        for k in range(frames_per_height):
            jitter = rng.uniform(-0.02, 0.02, 2) * max(h, 0.5)
            view = views.render(h, x_m=float(jitter[0]), y_m=float(jitter[1]),
                                yaw_rad=float(0.05 * k), noise_sigma=2.0, seed=k)
            est = estimator.process(view.image, view.attitude).estimate
            ok += est is not None
            counts.append(len(est.marker_ids) if est else 0)
            base_ok += baseline.process(view.image) > 0
        rows.append(RangeRow(h, frames_per_height, ok, base_ok, float(statistics.median(counts))))
    return rows


def detection_limits(rows: Sequence[RangeRow], min_fraction: float = 0.9
                     ) -> tuple[float | None, float | None]:
    """Lowest and highest height with a pose in at least ``min_fraction`` of frames."""
    good = [r.height_m for r in rows if r.fraction >= min_fraction]
    return (min(good), max(good)) if good else (None, None)


def format_range(rows: Sequence[RangeRow]) -> str:
    n = rows[0].frames if rows else 0
    lines = [f"## Detection range: camera straight down over the pattern origin, sensor noise "
             f"sigma 2, {n} frames per height (small random drift and yaw)",
             "| height (m) | perch: frames with a pose | plain OpenCV: frames with >= 1 marker "
             "| perch markers (median count) |",
             "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.height_m:.2f} | {r.perch_with_pose}/{r.frames} | "
                     f"{r.baseline_with_marker}/{r.frames} | {r.median_markers:.0f} |")
    low, high = detection_limits(rows)
    if low is not None:
        lines.append(f"perch: pose in >= 90 % of frames from {low:.2f} m to {high:.2f} m")
    return "\n".join(lines)


# --------------------------------------------------------------------------- simulator


@dataclass(frozen=True)
class SimSpeed:
    """One simulator run's speed: simulated over wall time (loop only: minus setup)."""

    scenario: str
    seed: int
    sim_time_s: float
    wall_time_s: float
    setup_time_s: float
    cpu_time_s: float
    metrics: dict[str, object]
    timing_s: dict[str, float]

    @property
    def loop_realtime_factor(self) -> float:
        return self.sim_time_s / max(self.wall_time_s - self.setup_time_s, 1e-9)

    @property
    def cpu_realtime_factor(self) -> float:
        return self.sim_time_s / max(self.cpu_time_s, 1e-9)


def measure_sim_speed(scenario_name: str = "paper", seed: int = 0,
                      duration_s: float | None = None) -> SimSpeed:
    """Fly a scenario (every consumed frame rendered and detected) and time it;
    ``duration_s`` cuts the run short (a quick measurement)."""
    import dataclasses

    from perch.sim.runner import run_scenario
    from perch.sim.scenario import load_scenario

    scenario = load_scenario(scenario_name)
    if duration_s is not None:
        scenario = dataclasses.replace(scenario, duration_s=duration_s)
    cpu0 = time.process_time()
    result = run_scenario(scenario, seed)
    cpu = time.process_time() - cpu0
    m = result.metrics
    return SimSpeed(scenario.name, seed, float(m["sim_time_s"]), float(m["wall_time_s"]),
                    float(m["setup_time_s"]), cpu, dict(m), dict(result.extra["timing_s"]))


#: Targets of issue 4 for the paper scenario: (metric, check, text).
SIM_TARGETS: tuple[tuple[str, Callable[[object], bool], str], ...] = (
    ("landed_on_platform", lambda v: v is True, "lands on the platform"),
    ("touchdown_error_m", lambda v: isinstance(v, float) and v < 0.05,
     "touchdown error < 0.05 m"),
    ("touchdown_yaw_error_rad", lambda v: isinstance(v, float) and v < math.radians(3.0),
     "yaw error < 3 deg"),
    ("follow_rms_error_m", lambda v: isinstance(v, float) and v < 0.15, "follow RMS < 0.15 m"),
    ("longest_loss_s", lambda v: isinstance(v, float) and v <= 1.0, "longest loss <= 1 s"),
)


def format_sim_speed(r: SimSpeed, targets: bool = True) -> str:
    lines = [f"## Simulator: {r.scenario}, seed {r.seed}, OpenCV on one thread",
             f"simulated {r.sim_time_s:.1f} s in {r.wall_time_s:.1f} s wall "
             f"(setup {r.setup_time_s:.1f} s): loop {r.loop_realtime_factor:.1f}x real time, "
             f"{r.cpu_realtime_factor:.1f}x per CPU second"]
    per_s = ", ".join(f"{k} {1e3 * v / max(r.sim_time_s, 1e-9):.1f}"
                      for k, v in r.timing_s.items())
    lines.append(f"wall ms per simulated s: {per_s}")
    if targets:
        for key, ok, text in SIM_TARGETS:
            lines.append(f"[{'pass' if ok(r.metrics.get(key)) else 'FAIL'}] {text} "
                         f"({r.metrics.get(key)})")
        ok10 = r.loop_realtime_factor >= 10.0
        lines.append(f"[{'pass' if ok10 else 'FAIL'}] loop >= 10x real time")
    return "\n".join(lines)


# --------------------------------------------------------------------------- all


def run_all(quick: bool = False, echo: Callable[[str], None] = print) -> dict[str, object]:
    """Every benchmark, printed as it finishes; returns the measurements.

    quick : fewer frames and a 20 s cut of the paper scenario (a smoke run;
        the simulator's targets are then not checked).
    """
    cv2.setNumThreads(1)
    views = ViewRenderer()
    thr = [measure_throughput(views, 60 if quick else 300, 1 if quick else 3, name)
           for name in SEQUENCES]
    echo(format_throughput(thr) + "\n")
    acc = measure_accuracy(views, 10 if quick else 60)
    echo(format_accuracy(acc) + "\n")
    heights = (0.25, 0.3, 1.0, 4.0, 8.0, 12.0, 13.0) if quick else RANGE_HEIGHTS_M
    rng_rows = measure_detection_range(views, 5 if quick else 20, heights)
    echo(format_range(rng_rows) + "\n")
    sim = measure_sim_speed("paper", 0, 20.0 if quick else None)
    echo(format_sim_speed(sim, targets=not quick))
    return {"throughput": thr, "accuracy": acc, "range": rng_rows, "sim": sim}
