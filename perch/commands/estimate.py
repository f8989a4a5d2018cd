"""``perch estimate``: the pattern's pose from camera images.

One JSON object per image with ``--json`` (a contract: keys listed in
``docs/estimator.md``), a readable table otherwise. ``--roll`` and
``--pitch`` are the autopilot's degrees (MAVLink ATTITUDE: roll positive
right side down, pitch positive nose up), finite and under 90 in magnitude.

Exit status: 0 when every image was estimated (with or without a pose), 1
when an image could not be read or estimated (with ``--json`` its line has
an ``error`` field; the message also goes to stderr), 2 for a bad option,
camera or pattern file.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import cv2

from perch.camera import CameraError, CameraModel, load_camera
from perch.messages import Attitude
from perch.pattern import PAPER_PATTERN, PatternError, load_pattern
from perch.vision import EstimatorConfig, FrameResult, PoseEstimator
from perch.vision.image import uint8_from_image

#: The largest roll or pitch accepted, degrees (exclusive): the camera looks down.
MAX_TILT_DEG = 90.0


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "estimate", help="estimate the pattern's pose from images",
        description="Estimate the relative pose of the marker pattern from camera images "
                    "and the autopilot's roll and pitch at the time they were taken.")
    p.add_argument("images", nargs="+", metavar="IMAGE", help="image files (colour or gray)")
    p.add_argument("--roll", type=float, default=0.0, metavar="DEG",
                   help="autopilot roll, degrees, positive right side down (default 0)")
    p.add_argument("--pitch", type=float, default=0.0, metavar="DEG",
                   help="autopilot pitch, degrees, positive nose up (default 0)")
    p.add_argument("--camera", type=Path, metavar="FILE",
                   help="OpenCV calibration or ROS camera_info file "
                        "(default: the paper's 848x480, 69x42 deg camera looking down)")
    p.add_argument("--pattern", type=Path, metavar="FILE",
                   help="pattern file (default: the paper's Table 1 pattern)")
    p.add_argument("--method", choices=("board", "paper"), default="board",
                   help="fusion: gravity-aided joint fit (board, default) or the paper's eq. 2-4")
    p.add_argument("--json", action="store_true",
                   help="one JSON object per image and line (every key, its frame and unit: "
                        "docs/estimator.md)")
    p.set_defaults(func=run)


def _result_dict(path: str, result: FrameResult) -> dict[str, Any]:
    est = result.estimate
    out: dict[str, Any] = {
        "image": path,
        "detected": est is not None,
        "markers": list(est.marker_ids) if est else list(result.detections.ids),
        "unknown_markers": list(result.detections.unknown_ids),
        "duplicates": [d.as_dict() for d in result.duplicates],
        "unsolved_markers": list(result.unsolved_ids),
    }
    if est is None:
        out["reason"] = result.reason
        return out
    out.update({
        "pattern_in_stabilized": est.pattern_in_stabilized.as_dict(),
        "uav_in_pattern": est.uav_in_pattern.as_dict(),
        "method": est.method,
        "marker_areas_px": [round(a, 2) for a in est.marker_areas_px],
        "rejected_markers": list(est.rejected_ids),
        "reprojection_error_px": est.reprojection_error_px,
    })
    return out


def _error_dict(path: str, error: str) -> dict[str, Any]:
    """The JSON line of an image that could not be read or estimated."""
    return {"image": path, "detected": False, "markers": [], "unknown_markers": [],
            "duplicates": [], "unsolved_markers": [], "error": error}


def _notes(result: FrameResult) -> str:
    notes = [f"marker {d.marker_id} seen {len(d.copies_px)} times: {d.action}"
             for d in result.duplicates]
    if result.unsolved_ids:
        notes.append(f"no finite pose for markers {list(result.unsolved_ids)} (dropped)")
    return "".join(f"\n  note         : {n}" for n in notes)


def _table_row(path: str, result: FrameResult) -> str:
    est = result.estimate
    if est is None:
        return f"{path}: no pose ({result.reason}){_notes(result)}"
    s, u = est.pattern_in_stabilized, est.uav_in_pattern
    return (f"{path}: markers {list(est.marker_ids)}"
            f"{' rejected ' + str(list(est.rejected_ids)) if est.rejected_ids else ''}"
            f"{_notes(result)}\n"
            f"  pattern in s : x {s.x_m:+8.3f} m  y {s.y_m:+8.3f} m  z {s.z_m:+8.3f} m  "
            f"yaw {math.degrees(s.yaw_rad):+8.2f} deg\n"
            f"  UAV in p     : x {u.x_m:+8.3f} m  y {u.y_m:+8.3f} m  z {u.z_m:+8.3f} m  "
            f"yaw {math.degrees(u.yaw_rad):+8.2f} deg\n"
            f"  reprojection : {est.reprojection_error_px:.3f} px ({est.method})")


def _estimate_file(estimator: PoseEstimator, path: str, attitude: Attitude) -> FrameResult:
    """Read one image (any depth, see :func:`uint8_from_image`) and estimate;
    ValueError saying what is wrong with the file or the image."""
    try:
        image = cv2.imread(path, cv2.IMREAD_UNCHANGED) if Path(path).is_file() else None
    except cv2.error:
        image = None
    if image is None:
        raise ValueError("no such file" if not Path(path).exists() else "not a readable image")
    estimator.reset()  # images on the command line are independent
    return estimator.process(uint8_from_image(image), attitude)


def run(args: argparse.Namespace) -> int:
    try:
        camera = load_camera(args.camera) if args.camera else CameraModel.paper_default()
        pattern = load_pattern(args.pattern) if args.pattern else PAPER_PATTERN
    except (CameraError, PatternError) as exc:
        print(f"perch estimate: {exc}", file=sys.stderr)
        return 2
    for name in ("roll", "pitch"):
        value = getattr(args, name)
        if not (math.isfinite(value) and abs(value) < MAX_TILT_DEG):
            print(f"perch estimate: --{name} must be a finite angle in degrees with "
                  f"|{name}| < {MAX_TILT_DEG:g}, got {value!r}", file=sys.stderr)
            return 2
    attitude = Attitude.from_autopilot(0.0, math.radians(args.roll), math.radians(args.pitch))
    estimator = PoseEstimator(camera, pattern, EstimatorConfig(method=args.method))
    failures = 0
    for path in args.images:
        try:
            result = _estimate_file(estimator, path, attitude)
        except ValueError as exc:
            print(f"perch estimate: {path}: {exc}", file=sys.stderr)
            if args.json:
                print(json.dumps(_error_dict(path, str(exc))), flush=True)
            failures += 1
            continue
        if args.json:
            print(json.dumps(_result_dict(path, result)), flush=True)
        else:
            print(_table_row(path, result), flush=True)
    return 1 if failures else 0
