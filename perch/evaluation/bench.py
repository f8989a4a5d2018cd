"""Benchmarks in one place: estimator throughput against plain OpenCV, accuracy,
detection range, the simulator's speed relative to real time, and a fleet's (its
real-time factor and per-UAV cost against a lone UAV's).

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
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from perch.camera import CameraModel
from perch.geometry import relative_pose_from_transform
from perch.pattern import PAPER_PATTERN, Pattern
from perch.vision import EstimatorConfig, PoseEstimator

from .views import View, ViewRenderer, yaw_error_rad

__all__ = [
    "BENCH_JSON_SCHEMA",
    "FLEET_TARGET_REALTIME_FACTOR",
    "FULL",
    "QUICK",
    "SEQUENCES",
    "AccuracyRow",
    "BenchConfig",
    "CampaignRate",
    "FleetFactor",
    "PlainBaseline",
    "RangeRow",
    "SimFactor",
    "SimSpeed",
    "Throughput",
    "bench_json",
    "detection_limits",
    "format_accuracy",
    "format_campaign_rates",
    "format_fleet_factor",
    "format_range",
    "format_sim_factors",
    "format_sim_speed",
    "format_throughput",
    "measure_accuracy",
    "measure_campaign_rate",
    "measure_detection_range",
    "measure_fleet_factor",
    "measure_sim_factor",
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
    # Interleaved: each frame goes through perch and the baseline in turn, so that a
    # change of machine load during the run affects both alike (the machine
    # is shared; the ratio is the figure that counts). The order alternates from
    # frame to frame: the first to read a frame pays for bringing its 400 kB
    # into the cache (perch's time was 15 % higher first than second).
    runs = []
    found_ours = found_base = lost = 0
    for _ in range(repeats):
        estimator = PoseEstimator(views.camera, views.pattern)
        baseline = PlainBaseline(views.camera, views.pattern)
        t_ours, t_base = [], []
        found_ours = found_base = lost = 0
        for k, f in enumerate(frames):
            if k % 2:
                t0 = clock()
                base = baseline.process(f.image) > 0
                t1 = clock()
                ours = estimator.process(f.image, f.attitude).estimate is not None
                t2 = clock()
                t_base.append(t1 - t0)
                t_ours.append(t2 - t1)
            else:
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
             f"frame through perch and plain OpenCV in turn (alternating which goes first), "
             f"median of {r0.repeats} runs",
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


@dataclass(frozen=True)
class SimFactor:
    """One ``perch sim`` command, run as a user runs it (its own process, from start to
    exit: imports, setup, the flight, the output files).

    sim_time_s : simulated seconds (``metrics.json``).
    wall_s : the command's wall time; cpu_s : its user + sys CPU time (s), the figure that
        counts on a shared machine.
    outputs : True with the default outputs (camera video and MCAP log), False with
        ``--no-video --no-log``.
    """

    scenario: str
    seed: int
    outputs: bool
    sim_time_s: float
    wall_s: float
    cpu_s: float
    metrics: dict[str, object] = field(default_factory=dict)

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_time_s / max(self.wall_s, 1e-9)

    @property
    def cpu_realtime_factor(self) -> float:
        """Simulated seconds per CPU second (user + sys)."""
        return self.sim_time_s / max(self.cpu_s, 1e-9)


def measure_sim_factor(scenario: str = "paper", seed: int = 0, *, outputs: bool = True,
                       duration_s: float | None = None, python: str | None = None,
                       pythonpath: str | None = None) -> SimFactor:
    """Run ``perch sim --scenario S --seed N [--no-video --no-log]`` in a child process
    (into a temporary folder) and time it: wall and user + sys CPU seconds of the child.

    duration_s : cut the scenario short (a copy of it with this ``duration_s``; quick runs).
    python, pythonpath : the interpreter and ``PYTHONPATH`` of the child (default: this
        one's, the folder of this process's perch first; another checkout's folder for a
        before/after comparison).
    Raises RuntimeError with the command's stderr unless it exits with 0 or 3 (goal not met).
    """
    import json
    import os
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from perch.sim.scenario import load_scenario

    with tempfile.TemporaryDirectory(prefix="perch-bench-") as tmp:
        source = scenario
        if duration_s is not None:
            import yaml

            from perch.evaluation.campaign import load_scenario_data

            data, _ = load_scenario_data(scenario)
            data = dict(data, duration_s=float(duration_s))
            source = str(Path(tmp) / f"{load_scenario(scenario).name}.yaml")
            Path(source).write_text(yaml.safe_dump(data), encoding="utf-8")
        out = Path(tmp) / "run"
        cmd = [python or sys.executable, "-m", "perch", "sim", "--scenario", source,
               "--seed", str(seed), "--out", str(out), "--quiet"]
        if not outputs:
            cmd += ["--no-video", "--no-log"]
        env = dict(os.environ)
        if pythonpath is None:  # the child runs this process's perch
            import perch

            here = str(Path(perch.__file__).resolve().parent.parent)
            pythonpath = os.pathsep.join(p for p in (here, env.get("PYTHONPATH")) if p)
        env["PYTHONPATH"] = pythonpath
        err_path = Path(tmp) / "stderr.txt"
        with err_path.open("w", encoding="utf-8") as err:
            wall0 = time.perf_counter()
            # cwd: not this folder, whose perch/ ``python -m`` would put before PYTHONPATH's.
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env=env,
                                    cwd=tmp)
            _, status, rusage = os.wait4(proc.pid, 0)
            wall = time.perf_counter() - wall0
        proc.returncode = os.waitstatus_to_exitcode(status)
        stderr = err_path.read_text(encoding="utf-8", errors="replace").strip()
        if proc.returncode not in (0, 3):
            raise RuntimeError(f"{' '.join(cmd)}: exit status {proc.returncode}: {stderr}")
        metrics_path = out / "metrics.json"
        if not metrics_path.exists():
            raise RuntimeError(f"{' '.join(cmd)} wrote no metrics.json: {stderr}")
        metrics = json.loads(metrics_path.read_text(encoding="utf-8"))
    return SimFactor(str(metrics["scenario"]), seed, outputs, float(metrics["sim_time_s"]),
                     wall, rusage.ru_utime + rusage.ru_stime, metrics)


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


def format_sim_factors(results: Sequence[SimFactor]) -> str:
    """The ``perch sim`` command's real-time factors (one line each)."""
    lines = ["## Simulator: perch sim as a user runs it (own process, start to exit)",
             "| scenario | outputs | simulated s | wall s | real-time factor | CPU s "
             "(user + sys) | per CPU second |",
             "|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.scenario}, seed {r.seed} | "
                     f"{'video + log' if r.outputs else '--no-video --no-log'} | "
                     f"{r.sim_time_s:.1f} | {r.wall_s:.1f} | {r.realtime_factor:.1f}x | "
                     f"{r.cpu_s:.1f} | {r.cpu_realtime_factor:.1f}x |")
    return "\n".join(lines)


# --------------------------------------------------------------------------- fleets

#: Issue 16: a 3-UAV fleet runs at least this many times real time (default outputs).
FLEET_TARGET_REALTIME_FACTOR = 3.0


@dataclass(frozen=True)
class FleetFactor:
    """A fleet scenario's ``perch sim`` runs (:func:`measure_sim_factor`, default outputs:
    every UAV's camera video, MCAP log and figure, by one output worker), against one-UAV
    runs of its first UAV measured in the same bench run (a one-UAV fleet
    flies exactly as ``perch sim`` flies that UAV's scenario alone).

    fleet, single : the runs (``repeats`` each, alternated); ``uavs`` the fleet's UAVs.
    """

    scenario: str
    seed: int
    uavs: int
    fleet: tuple[SimFactor, ...]
    single: tuple[SimFactor, ...]

    @property
    def realtime_factor(self) -> float:
        """The fleet's median real-time factor (simulated s per wall s, whole command)."""
        return statistics.median(r.realtime_factor for r in self.fleet)

    @property
    def single_realtime_factor(self) -> float:
        return statistics.median(r.realtime_factor for r in self.single)

    @property
    def cpu_s_per_sim_s_per_uav(self) -> float:
        """Median CPU seconds (user + sys) per simulated second and UAV of the fleet."""
        return statistics.median(r.cpu_s / max(r.sim_time_s, 1e-9) / self.uavs
                                 for r in self.fleet)

    @property
    def single_cpu_s_per_sim_s(self) -> float:
        """The same of the one-UAV runs."""
        return statistics.median(r.cpu_s / max(r.sim_time_s, 1e-9) for r in self.single)

    @property
    def per_uav_cost_ratio(self) -> float:
        """A fleet UAV's CPU cost over a lone UAV's (1: a fleet costs the sum of its UAVs)."""
        return self.cpu_s_per_sim_s_per_uav / max(self.single_cpu_s_per_sim_s, 1e-12)

    @property
    def meets_target(self) -> bool:
        return self.realtime_factor >= FLEET_TARGET_REALTIME_FACTOR


def _fleet_file(folder: str, scenario: str, uavs: int | None,
                duration_s: float | None) -> str:
    """A copy of fleet scenario ``scenario`` in ``folder``: its first ``uavs`` UAVs (None:
    all), cut to ``duration_s`` (None: whole); its path."""
    from pathlib import Path

    import yaml

    from perch.evaluation.campaign import is_fleet_data, load_scenario_data

    data, source = load_scenario_data(scenario)
    if not is_fleet_data(data):
        raise ValueError(f"{source}: not a fleet scenario (a fleet list of UAVs)")
    data = dict(data)
    if uavs is not None:
        data["fleet"] = data["fleet"][:uavs]
    if duration_s is not None:
        data["duration_s"] = float(duration_s)
    path = Path(folder) / f"{data['name']}-{uavs or 'all'}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return str(path)


def measure_fleet_factor(scenario: str = "fleet-land", seed: int = 0, *, repeats: int = 3,
                         duration_s: float | None = None) -> FleetFactor:
    """Time ``perch sim --scenario SCENARIO`` (default outputs) ``repeats`` times, and as
    often the same with its first UAV alone, alternated so that a change of load touches
    both; medians in :class:`FleetFactor`. ``duration_s`` cuts both short."""
    import tempfile

    if not (isinstance(repeats, int) and repeats >= 1):
        raise ValueError(f"repeats must be a whole number >= 1, got {repeats!r}")
    with tempfile.TemporaryDirectory(prefix="perch-bench-fleet-") as tmp:
        whole = _fleet_file(tmp, scenario, None, duration_s)
        alone = _fleet_file(tmp, scenario, 1, duration_s)
        fleet, single = [], []
        for _ in range(repeats):
            fleet.append(measure_sim_factor(whole, seed, outputs=True))
            single.append(measure_sim_factor(alone, seed, outputs=True))
    uavs = len(fleet[0].metrics["vehicles"])  # type: ignore[arg-type]
    return FleetFactor(str(fleet[0].metrics["scenario"]), seed, uavs, tuple(fleet),
                       tuple(single))


def format_fleet_factor(r: FleetFactor) -> str:
    """The fleet's real-time factor and per-UAV cost against a lone UAV's."""
    n = len(r.fleet)
    return "\n".join([
        f"## Fleet: {r.scenario}, seed {r.seed}, {r.uavs} UAVs, perch sim with its default "
        f"outputs (median of {n} run{'s' if n > 1 else ''})",
        "| run | UAVs | simulated s | wall s | real-time factor | CPU s per simulated s "
        "and UAV |",
        "|---|---|---|---|---|---|",
        f"| fleet | {r.uavs} | {statistics.median(x.sim_time_s for x in r.fleet):.1f} | "
        f"{statistics.median(x.wall_s for x in r.fleet):.1f} | {r.realtime_factor:.2f}x | "
        f"{r.cpu_s_per_sim_s_per_uav:.3f} |",
        f"| its first UAV alone | 1 | {statistics.median(x.sim_time_s for x in r.single):.1f}"
        f" | {statistics.median(x.wall_s for x in r.single):.1f} | "
        f"{r.single_realtime_factor:.2f}x | {r.single_cpu_s_per_sim_s:.3f} |",
        f"per-UAV cost in the fleet / alone: {r.per_uav_cost_ratio:.2f}; fleet real-time "
        f"factor / alone: {r.realtime_factor / max(r.single_realtime_factor, 1e-9):.2f}",
        f"[{'pass' if r.meets_target else 'FAIL'}] {r.uavs} UAVs >= "
        f"{FLEET_TARGET_REALTIME_FACTOR:g}x real time ({r.realtime_factor:.2f}x)",
    ])


def _fleet_json(r: FleetFactor | None) -> dict[str, object] | None:
    if r is None:
        return None

    def runs(rs: Sequence[SimFactor]) -> list[dict[str, object]]:
        return [{"sim_time_s": x.sim_time_s, **_sim_json(x)} for x in rs]

    return {"scenario": r.scenario, "seed": r.seed, "uavs": r.uavs, "outputs": "default",
            "realtime_factor": r.realtime_factor,
            "single_realtime_factor": r.single_realtime_factor,
            "cpu_s_per_sim_s_per_uav": r.cpu_s_per_sim_s_per_uav,
            "single_cpu_s_per_sim_s": r.single_cpu_s_per_sim_s,
            "per_uav_cost_ratio": r.per_uav_cost_ratio,
            "target_realtime_factor": FLEET_TARGET_REALTIME_FACTOR,
            "meets_target": r.meets_target,
            "fleet_runs": runs(r.fleet), "single_runs": runs(r.single)}


# --------------------------------------------------------------------------- campaigns


@dataclass(frozen=True)
class CampaignRate:
    """How fast a campaign flies its trials.

    workers : processes of the ``process`` backend; None on Ray (the cluster's CPUs).
    wall_s : from the first trial's start to the last one's end (s).
    """

    scenario: str
    trials: int
    backend: str
    workers: int | None
    wall_s: float
    failed_trials: int

    @property
    def trials_per_hour(self) -> float:
        return 3600.0 * self.trials / max(self.wall_s, 1e-9)


def measure_campaign_rate(scenario: str = "smoke", trials: int = 4, *, workers: int | None = 1,
                          backend: str = "process", seed: int = 0,
                          duration_s: float | None = None) -> CampaignRate:
    """Fly a small campaign (:func:`perch.evaluation.campaign.run_campaign`, no files)
    and time it; ``duration_s`` cuts the scenario short."""
    from perch.evaluation.campaign import CampaignConfig, load_scenario_data, run_campaign

    data, _ = load_scenario_data(scenario)
    if duration_s is not None:
        data = dict(data, duration_s=float(duration_s))
    config = CampaignConfig(scenario=scenario, trials=trials, seed=seed, workers=workers)
    t0 = time.perf_counter()
    _, outcomes = run_campaign(config, backend=backend, base=data)
    wall = time.perf_counter() - t0
    return CampaignRate(str(data.get("name", scenario)), trials, backend,
                        workers if backend == "process" else None, wall,
                        sum(o.error is not None for o in outcomes))


def format_campaign_rates(rates: Sequence[CampaignRate]) -> str:
    lines = ["## Campaigns: trials per hour", "| scenario | trials | backend | workers | wall s "
             "| trials per hour |", "|---|---|---|---|---|---|"]
    for r in rates:
        lines.append(f"| {r.scenario} | {r.trials} | {r.backend} | "
                     f"{'cluster' if r.workers is None else r.workers} | {r.wall_s:.1f} | "
                     f"{r.trials_per_hour:.0f} |")
    return "\n".join(lines)


# --------------------------------------------------------------------------- all


@dataclass(frozen=True)
class BenchConfig:
    """How much :func:`run_all` measures (:data:`FULL`, :data:`QUICK`, or smaller).

    throughput_frames, throughput_repeats : per estimator sequence (:data:`SEQUENCES`).
    throughput_cpu_time : time each estimator frame with the thread's CPU time
        (``time.thread_time``, as ``benchmarks/bench_estimator.py --cpu-time``): on a
        shared, busy machine it leaves out the time spent waiting for a core, which the
        wall clock (False) adds to both sides of the ratio unevenly.
    accuracy_views : views per height (0: no accuracy table).
    range_frames, range_heights_m : the detection range sweep (0 frames: none).
    sim_scenario, sim_seed, sim_duration_s : the ``perch sim`` runs (with and without
        outputs; ``sim_duration_s`` cuts the scenario, None: whole).
    campaign_scenario, campaign_trials, campaign_duration_s, campaign_workers : the small
        campaign timed at each worker count.
    fleet_scenario, fleet_repeats, fleet_duration_s : the fleet's ``perch sim`` runs
        against its first UAV alone (:func:`measure_fleet_factor`; None: no fleet).
    """

    throughput_frames: int = 300
    throughput_repeats: int = 3
    throughput_cpu_time: bool = True
    accuracy_views: int = 60
    range_frames: int = 20
    range_heights_m: tuple[float, ...] = RANGE_HEIGHTS_M
    sim_scenario: str = "paper"
    sim_seed: int = 0
    sim_duration_s: float | None = None
    campaign_scenario: str = "real-land"
    campaign_trials: int = 4
    campaign_duration_s: float | None = None
    campaign_workers: tuple[int, ...] = (1, 2)
    fleet_scenario: str | None = None
    fleet_repeats: int = 3
    fleet_duration_s: float | None = None


#: ``perch bench``.
FULL = BenchConfig(fleet_scenario="fleet-land")
#: ``perch bench --quick``: a smoke run (fewer frames, a 20 s cut of the paper scenario, a
#: 10 s cut of fleet-land once).
QUICK = BenchConfig(throughput_frames=60, throughput_repeats=1, accuracy_views=10,
                    range_frames=5, range_heights_m=(0.25, 0.3, 1.0, 4.0, 8.0, 12.0, 13.0),
                    sim_duration_s=20.0, campaign_scenario="smoke", campaign_trials=2,
                    fleet_scenario="fleet-land", fleet_repeats=1, fleet_duration_s=10.0)

#: The ``schema`` value of :func:`bench_json`'s document (bumped when a key changes).
BENCH_JSON_SCHEMA = "perch-bench/1"


def _throughput_json(r: Throughput) -> dict[str, object]:
    return {"frames": r.frames, "repeats": r.repeats, "mean_ratio": r.ratio,
            "p95_ratio": r.p95_ratio, "mean_ratios": list(r.mean_ratios),
            "p95_ratios": list(r.p95_ratios), "perch_mean_ms": r.perch_mean_ms,
            "perch_p95_ms": r.perch_p95_ms, "opencv_mean_ms": r.baseline_mean_ms,
            "opencv_p95_ms": r.baseline_p95_ms, "perch_frames_with_pose": r.perch_found,
            "opencv_frames_with_marker": r.baseline_found, "frames_lost": r.lost}


def _sim_json(r: SimFactor) -> dict[str, object]:
    return {"wall_s": r.wall_s, "cpu_s": r.cpu_s, "realtime_factor": r.realtime_factor,
            "cpu_realtime_factor": r.cpu_realtime_factor}


def bench_json(results: dict[str, object]) -> dict[str, object]:
    """The JSON document of :func:`run_all`'s results (``perch bench --json FILE``).

    Keys: ``schema`` (:data:`BENCH_JSON_SCHEMA`), ``machine``, ``config`` (the
    :class:`BenchConfig`), ``estimator`` (per sequence: ``mean_ratio``, ``p95_ratio``, the
    ms figures, frames), ``accuracy`` and ``range`` (rows), ``simulator`` (``scenario``,
    ``seed``, ``sim_time_s``, ``with_outputs`` and ``without_outputs``: ``wall_s``,
    ``cpu_s``, ``realtime_factor``, ``cpu_realtime_factor``), ``campaign`` (``runs``:
    ``backend``, ``workers``, ``trials``, ``wall_s``, ``trials_per_hour``), ``fleet``
    (null without a fleet measurement; else ``scenario``, ``uavs``, the medians
    ``realtime_factor``, ``single_realtime_factor``, ``cpu_s_per_sim_s_per_uav``,
    ``single_cpu_s_per_sim_s``, ``per_uav_cost_ratio``, ``meets_target`` against
    ``target_realtime_factor`` and every run in ``fleet_runs`` / ``single_runs``).
    """
    import os
    import platform

    thr = results["throughput"]
    sims = results["sim"]
    rates = results["campaign"]
    config = results["config"]
    assert isinstance(thr, list) and isinstance(sims, list) and isinstance(rates, list)
    assert isinstance(config, BenchConfig)
    by_outputs = {r.outputs: r for r in sims}
    first = sims[0]
    return {
        "schema": BENCH_JSON_SCHEMA,
        "machine": {"machine": platform.machine(), "cores": os.cpu_count(),
                    "python": platform.python_version(), "opencv": cv2.__version__,
                    "load_average_1min": os.getloadavg()[0]},
        "config": asdict(config),
        "estimator": {r.sequence: _throughput_json(r) for r in thr},
        "accuracy": [asdict(row) for row in results["accuracy"]],  # type: ignore[attr-defined]
        "range": [asdict(row) for row in results["range"]],  # type: ignore[attr-defined]
        "simulator": {"scenario": first.scenario, "seed": first.seed,
                      "sim_time_s": first.sim_time_s,
                      "with_outputs": _sim_json(by_outputs[True]),
                      "without_outputs": _sim_json(by_outputs[False])},
        "campaign": {"scenario": rates[0].scenario if rates else config.campaign_scenario,
                     "runs": [{"backend": r.backend, "workers": r.workers, "trials": r.trials,
                               "wall_s": r.wall_s, "trials_per_hour": r.trials_per_hour,
                               "failed_trials": r.failed_trials} for r in rates]},
        "fleet": _fleet_json(results.get("fleet")),  # type: ignore[arg-type]
    }


def run_all(quick: bool = False, echo: Callable[[str], None] = print,
            config: BenchConfig | None = None) -> dict[str, object]:
    """Every benchmark, printed as it finishes; returns the measurements (for
    :func:`bench_json`).

    quick : :data:`QUICK` instead of :data:`FULL` (a smoke run; the simulator's targets
        are then not checked); ``config`` overrides both.
    """
    cfg = config if config is not None else (QUICK if quick else FULL)
    cv2.setNumThreads(1)
    views = ViewRenderer()
    clock = time.thread_time if cfg.throughput_cpu_time else time.perf_counter
    thr = [measure_throughput(views, cfg.throughput_frames, cfg.throughput_repeats, name, clock)
           for name in SEQUENCES]
    echo(f"clock: {'thread CPU time' if cfg.throughput_cpu_time else 'wall clock'}, OpenCV "
         f"{cv2.__version__}\n" + format_throughput(thr) + "\n")
    acc = measure_accuracy(views, cfg.accuracy_views) if cfg.accuracy_views else []
    if acc:
        echo(format_accuracy(acc) + "\n")
    rng_rows = (measure_detection_range(views, cfg.range_frames, cfg.range_heights_m)
                if cfg.range_frames else [])
    if rng_rows:
        echo(format_range(rng_rows) + "\n")
    sims = [measure_sim_factor(cfg.sim_scenario, cfg.sim_seed, outputs=outputs,
                               duration_s=cfg.sim_duration_s) for outputs in (True, False)]
    echo(format_sim_factors(sims) + "\n")
    if cfg.sim_duration_s is None:
        metrics = sims[1].metrics
        echo("\n".join(f"[{'pass' if ok(metrics.get(key)) else 'FAIL'}] {text} "
                       f"({metrics.get(key)})" for key, ok, text in SIM_TARGETS) + "\n")
    rates = [measure_campaign_rate(cfg.campaign_scenario, cfg.campaign_trials, workers=w,
                                   duration_s=cfg.campaign_duration_s)
             for w in cfg.campaign_workers]
    echo(format_campaign_rates(rates))
    fleet = None
    if cfg.fleet_scenario is not None:
        fleet = measure_fleet_factor(cfg.fleet_scenario, cfg.sim_seed,
                                     repeats=cfg.fleet_repeats,
                                     duration_s=cfg.fleet_duration_s)
        echo("\n" + format_fleet_factor(fleet))
    return {"throughput": thr, "accuracy": acc, "range": rng_rows, "sim": sims,
            "campaign": rates, "config": cfg, "fleet": fleet}
