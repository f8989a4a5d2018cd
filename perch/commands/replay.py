"""``perch replay``: rerun the estimator on a recorded flight and compare.

Reads a flight log (``perch.logs``), runs a fresh estimator over its camera
frames in order, each with the attitude at the frame's capture time (roll and
pitch interpolated linearly between the recorded attitudes, held at the
ends), and compares the replayed estimates with the recorded ones (frames
matched by capture time, to the nanosecond) and with the simulator's truth
when the log has it (``/sim/truth`` at the frame's time, with a
``uav_in_pattern`` or ``pattern_in_stabilized`` entry ``{x, y, z, yaw}``).

Every comparison is made in the ``uav_in_pattern`` view (the UAV in the
pattern frame: z = height, the view set-points are typed in). Position RMS
is of the 3-D distance; yaw differences are wrapped to (-180, 180] degrees.
The camera and pattern are those recorded in the log unless ``--camera`` /
``--pattern`` are given.

A frame the estimator refuses (a frame of another size than the camera
model, an image it cannot use) is listed in the report with its index, time
and reason, and the replay goes on with the next frame.

Exit status: 0 when every frame was replayed, 1 when some frames failed (the
report is printed, listing them), 2 for a bad log or option (one line on
stderr naming the file).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np

from perch.camera import CameraError, CameraModel, load_camera
from perch.errors import PerchError
from perch.geometry import (
    invert_transform,
    relative_pose_from_transform,
    transform_from_relative_pose,
)
from perch.logs import TOPICS, FlightLogError, FlightLogReader, Truth, ns_from_s
from perch.logs.mcap_log import TruncatedLogError
from perch.messages import Attitude, PoseEstimate, RelativePose
from perch.pattern import PAPER_PATTERN, Pattern, PatternError, load_pattern
from perch.sources import Frame
from perch.vision import EstimatorConfig, PoseEstimator
from perch.vision.estimator import METHODS

__all__ = ["Comparison", "FrameFailure", "ReplayError", "ReplayReport", "format_report",
           "register", "replay", "run"]


class ReplayError(PerchError, ValueError):
    """The log cannot be replayed (no frames, no camera model, mismatched sizes)."""


@dataclass(frozen=True)
class Comparison:
    """Differences between two series of poses (``uav_in_pattern`` view) over matched frames.

    pairs : frames where both have a pose.
    rms_xyz_m : RMS difference per axis (x, y, z), metres.
    rms_position_m : RMS of the 3-D distance, metres.
    rms_yaw_deg : RMS of the wrapped yaw difference, degrees.
    """

    pairs: int
    rms_xyz_m: tuple[float, float, float]
    rms_position_m: float
    rms_yaw_deg: float

    def as_dict(self) -> dict[str, Any]:
        return {"pairs": self.pairs, "rms_xyz_m": list(self.rms_xyz_m),
                "rms_position_m": self.rms_position_m, "rms_yaw_deg": self.rms_yaw_deg}


@dataclass(frozen=True)
class FrameFailure:
    """A frame the estimator could not process: its index in the log, capture time, why."""

    index: int
    t_s: float
    error: str

    def as_dict(self) -> dict[str, Any]:
        return {"index": self.index, "t_s": self.t_s, "error": self.error}


@dataclass(frozen=True)
class ReplayReport:
    """What a replay found. Fractions are of ``frames`` (failed frames included, as
    frames without a replayed pose); comparisons None without pairs."""

    frames: int
    method: str
    recorded_detected: int
    replayed_detected: int
    frames_outside_attitude: int
    replayed_vs_recorded: Comparison | None
    replayed_vs_truth: Comparison | None
    recorded_vs_truth: Comparison | None
    failed_frames: tuple[FrameFailure, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        def cmp(c: Comparison | None) -> dict[str, Any] | None:
            return None if c is None else c.as_dict()

        return {
            "frames": self.frames, "method": self.method,
            "recorded_detected": self.recorded_detected,
            "recorded_detection_fraction": self.recorded_detected / self.frames,
            "replayed_detected": self.replayed_detected,
            "replayed_detection_fraction": self.replayed_detected / self.frames,
            "frames_outside_attitude": self.frames_outside_attitude,
            "replayed_vs_recorded": cmp(self.replayed_vs_recorded),
            "replayed_vs_truth": cmp(self.replayed_vs_truth),
            "recorded_vs_truth": cmp(self.recorded_vs_truth),
            "failed_frames": [f.as_dict() for f in self.failed_frames],
        }


def _compare(a: Mapping[int, RelativePose], b: Mapping[int, RelativePose]) -> Comparison | None:
    keys = sorted(set(a) & set(b))
    if not keys:
        return None
    d = np.array([[a[k].x_m - b[k].x_m, a[k].y_m - b[k].y_m, a[k].z_m - b[k].z_m] for k in keys])
    dyaw = np.array([math.remainder(a[k].yaw_rad - b[k].yaw_rad, 2 * math.pi) for k in keys])
    rms = np.sqrt(np.mean(d**2, axis=0))
    return Comparison(pairs=len(keys), rms_xyz_m=(float(rms[0]), float(rms[1]), float(rms[2])),
                      rms_position_m=float(np.sqrt(np.mean(np.sum(d**2, axis=1)))),
                      rms_yaw_deg=math.degrees(float(np.sqrt(np.mean(dyaw**2)))))


def _truth_view(truth: Truth) -> RelativePose | None:
    """The true ``uav_in_pattern`` from a truth record, or None if it has neither view."""
    for key in ("uav_in_pattern", "pattern_in_stabilized"):
        d = truth.values.get(key)
        if isinstance(d, Mapping) and {"x", "y", "z", "yaw"} <= set(d):
            pose = RelativePose(float(d["x"]), float(d["y"]), float(d["z"]), float(d["yaw"]))
            if key == "uav_in_pattern":
                return pose
            return relative_pose_from_transform(invert_transform(
                transform_from_relative_pose(pose)))
    return None


def _attitude_at(t_s: float, times: np.ndarray, rolls: np.ndarray, pitches: np.ndarray
                 ) -> Attitude:
    if times.size == 0:
        return Attitude.level(t_s)
    return Attitude(t_s, float(np.interp(t_s, times, rolls)), float(np.interp(t_s, times, pitches)))


def replay(log: FlightLogReader, camera: CameraModel, pattern: Pattern, method: str
           ) -> ReplayReport:
    """Rerun the estimator over ``log``'s frames and compare (see the module docstring)."""
    attitudes = sorted(log.values(TOPICS["attitude"]), key=lambda a: a.t_s)
    times = np.array([a.t_s for a in attitudes])
    rolls = np.array([a.roll_rad for a in attitudes])
    pitches = np.array([a.pitch_rad for a in attitudes])
    recorded: dict[int, RelativePose] = {}
    for est in log.values(TOPICS["estimate_detail"]):
        assert isinstance(est, PoseEstimate)
        recorded[ns_from_s(est.t_s)] = est.uav_in_pattern
    truth: dict[int, RelativePose] = {}
    for record in log.values(TOPICS["truth"]):
        view = _truth_view(record)
        if view is not None:
            truth[ns_from_s(record.t_s)] = view
    if method not in METHODS:
        raise ReplayError(f"method must be one of {METHODS}, got {method!r}")
    config = EstimatorConfig(method=cast(Literal["board", "paper"], method))
    estimator = PoseEstimator(camera, pattern, config)
    replayed: dict[int, RelativePose] = {}
    frame_keys: list[int] = []
    failures: list[FrameFailure] = []
    outside = 0
    for frame in log.values(TOPICS["image"]):
        assert isinstance(frame, Frame)
        if times.size and not (times[0] <= frame.t_s <= times[-1]):
            outside += 1
        attitude = _attitude_at(frame.t_s, times, rolls, pitches)
        key = ns_from_s(frame.t_s)
        frame_keys.append(key)
        try:
            result = estimator.process(frame.image, attitude, t_s=frame.t_s)
        except ValueError as exc:  # this frame only; the next is searched afresh
            failures.append(FrameFailure(frame.index, frame.t_s, str(exc)))
            estimator.reset()
            continue
        if result.estimate is not None:
            replayed[key] = result.estimate.uav_in_pattern
    if not frame_keys:
        raise ReplayError(f"{log.path}: no camera frames ({TOPICS['image']}) in the log")
    recorded = {k: v for k, v in recorded.items() if k in set(frame_keys)}
    return ReplayReport(
        frames=len(frame_keys), method=method,
        recorded_detected=len(recorded), replayed_detected=len(replayed),
        frames_outside_attitude=outside if times.size else len(frame_keys),
        replayed_vs_recorded=_compare(replayed, recorded),
        replayed_vs_truth=_compare(replayed, truth),
        recorded_vs_truth=_compare(recorded, truth),
        failed_frames=tuple(failures),
    )


# -- command line ----------------------------------------------------------------------------


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "replay", help="rerun the estimator on a flight log and compare",
        description="Rerun the pose estimator on the camera frames of a flight log (MCAP), "
                    "with the recorded attitude at each frame's time, and compare its "
                    "estimates with the recorded ones and with the simulator's truth.")
    p.add_argument("log", type=Path, metavar="LOG", help="flight log (.mcap)")
    p.add_argument("--method", choices=("board", "paper"), default="board",
                   help="fusion: gravity-aided joint fit (board, default) or the paper's eq. 2-4")
    p.add_argument("--camera", type=Path, metavar="FILE",
                   help="calibration file (default: the camera recorded in the log)")
    p.add_argument("--pattern", type=Path, metavar="FILE",
                   help="pattern file (default: the pattern recorded in the log, else the "
                        "paper's)")
    p.add_argument("--recover", action="store_true",
                   help="read a log that was not closed (a crash) up to where it stops")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.set_defaults(func=run)


def _row(label: str, c: Comparison | None) -> str:
    if c is None:
        return f"  {label:<22} {'-':>6}"
    return (f"  {label:<22} {c.pairs:>6}  {c.rms_position_m:>10.4f}  "
            f"{c.rms_xyz_m[0]:>8.4f} {c.rms_xyz_m[1]:>8.4f} {c.rms_xyz_m[2]:>8.4f}  "
            f"{c.rms_yaw_deg:>8.3f}")


def format_report(path: Path, r: ReplayReport) -> str:
    lines = [
        f"{path}: {r.frames} frames, method {r.method}",
        f"  poses recorded {r.recorded_detected} ({100.0 * r.recorded_detected / r.frames:.1f} %),"
        f" replayed {r.replayed_detected} ({100.0 * r.replayed_detected / r.frames:.1f} %)",
    ]
    if r.frames_outside_attitude:
        lines.append(f"  note: {r.frames_outside_attitude} frame(s) outside the recorded "
                     f"attitudes (nearest attitude held, or level if none)")
    lines.append(f"  {'RMS (uav_in_pattern)':<22} {'pairs':>6}  {'position m':>10}  "
                 f"{'x m':>8} {'y m':>8} {'z m':>8}  {'yaw deg':>8}")
    lines.append(_row("replayed vs recorded", r.replayed_vs_recorded))
    lines.append("  (replayed from the log's JPEG copies of the frames, lossy: hence mm, not 0)")
    lines.append(_row("replayed vs truth", r.replayed_vs_truth))
    lines.append(_row("recorded vs truth", r.recorded_vs_truth))
    if r.failed_frames:
        lines.append(f"  {len(r.failed_frames)} frame(s) failed (no replayed pose):")
        lines.extend(f"    frame {f.index} at {f.t_s:.3f} s: {f.error}" for f in r.failed_frames)
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    try:
        with FlightLogReader(args.log, recover=args.recover) as log:
            camera = load_camera(args.camera) if args.camera else log.camera
            if camera is None:
                raise ReplayError(f"{args.log}: the log has no camera model; give --camera FILE")
            pattern = (load_pattern(args.pattern) if args.pattern
                       else log.pattern or PAPER_PATTERN)
            report = replay(log, camera, pattern, args.method)
    except TruncatedLogError as exc:
        print(f"perch replay: {exc.path}: truncated or corrupt MCAP: no valid summary at its "
              f"end ({exc.detail}); the recording did not finish (a crash?): "
              f"perch replay --recover reads what was written", file=sys.stderr)
        return 2
    except (FlightLogError, ReplayError, CameraError, PatternError) as exc:
        print(f"perch replay: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"log": str(args.log), **report.as_dict()}))
    else:
        print(format_report(args.log, report))
    for f in report.failed_frames:
        print(f"perch replay: {args.log}: frame {f.index} at {f.t_s:.3f} s: {f.error}",
              file=sys.stderr)
    return 1 if report.failed_frames else 0
