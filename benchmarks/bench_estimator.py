"""Estimator benchmark: throughput, accuracy and detection range (issue 2).

Run by hand: ``python benchmarks/bench_estimator.py [--quick]``. Prints three
tables. Images are rendered first (not timed) with perch's renderer over the
solar-farm ground; OpenCV runs on one thread. The baseline is plain OpenCV:
default ``cv2.aruco`` detector parameters on the full image every frame and
per-marker ``solvePnP`` (IPPE_SQUARE), fused by the paper's averaging.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from scenes import render_view, yaw_error_rad

from perch.camera import CameraModel
from perch.geometry import relative_pose_from_transform
from perch.pattern import PAPER_PATTERN
from perch.vision import EstimatorConfig, PoseEstimator

CAMERA = CameraModel.paper_default()


class PlainBaseline:
    """Default ArUco parameters, full image, per-marker solvePnP: plain OpenCV."""

    def __init__(self) -> None:
        self.detector = cv2.aruco.ArucoDetector(PAPER_PATTERN.aruco_dictionary(),
                                                cv2.aruco.DetectorParameters())

    def process(self, image: np.ndarray) -> int:
        corners, ids, _ = self.detector.detectMarkers(image)
        n = 0
        if ids is not None:
            for c, i in zip(corners, ids.ravel(), strict=True):
                marker = PAPER_PATTERN.by_id.get(int(i))
                if marker is None:
                    continue
                cv2.solvePnP(marker.corners_i(), c.reshape(4, 1, 2), CAMERA.camera_matrix,
                             CAMERA.distortion, flags=cv2.SOLVEPNP_IPPE_SQUARE)
                n += 1
        return n


def throughput(n_frames: int, repeats: int) -> None:
    frames = []
    for k in range(n_frames):
        t = k / 30.0
        s = k / max(n_frames - 1, 1)
        frames.append(render_view(3.0 - 1.5 * s, x_m=0.15 * math.sin(1.3 * t),
                                  y_m=0.1 * math.cos(0.9 * t), yaw_rad=0.6 * t,
                                  roll_rad=0.06 * math.sin(3 * t),
                                  pitch_rad=0.05 * math.cos(2.5 * t), noise_sigma=2.0, seed=k))
    ours_fps, base_fps = [], []
    found_ours = found_base = 0
    for _ in range(repeats):
        estimator = PoseEstimator(CAMERA)
        t0 = time.perf_counter()
        found_ours = sum(estimator.process(f.image, f.attitude).estimate is not None
                         for f in frames)
        ours_fps.append(n_frames / (time.perf_counter() - t0))
        baseline = PlainBaseline()
        t0 = time.perf_counter()
        found_base = sum(baseline.process(f.image) > 0 for f in frames)
        base_fps.append(n_frames / (time.perf_counter() - t0))
    ours, base = statistics.median(ours_fps), statistics.median(base_fps)
    ratios = [o / b for o, b in zip(ours_fps, base_fps, strict=True)]
    print(f"\n## Throughput: {n_frames} frames at 30 fps, descending 3.0 -> 1.5 m and turning, "
          f"one thread, median of {repeats}")
    print("| estimator | frames/s | ms/frame | frames with a pose |")
    print("|---|---|---|---|")
    print(f"| plain OpenCV baseline | {base:.0f} | {1000 / base:.1f} | {found_base}/{n_frames} |")
    print(f"| perch (board, tracking) | {ours:.0f} | {1000 / ours:.1f} | {found_ours}/{n_frames} |")
    print(f"ratio perch / baseline: median {statistics.median(ratios):.2f}x "
          f"(runs: {', '.join(f'{r:.2f}' for r in ratios)})")


def pattern_in_view(view_pose: dict, margin_px: float = 5.0) -> bool:
    """True when the whole platform projects inside the image."""
    from perch.geometry import invert_transform, rotation_s_b, transform_from
    from perch.messages import Attitude

    att = Attitude(0.0, view_pose["roll_rad"], view_pose["pitch_rad"])
    T_p_s = transform_from(Rotation.from_euler("z", view_pose["yaw_rad"]).as_matrix(),
                           [view_pose["x_m"], view_pose["y_m"], view_pose["height_m"]])
    T_p_c = T_p_s @ transform_from(rotation_s_b(att), [0, 0, 0]) @ CAMERA.T_b_c
    T_c_p = invert_transform(T_p_c)
    x0, y0, x1, y1 = PAPER_PATTERN.bounds_m()
    corners = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]])
    P = corners @ T_c_p[:3, :3].T + T_c_p[:3, 3]
    if np.any(P[:, 2] <= 0.05):
        return False
    px = CAMERA.project(P)
    return bool(np.all((px >= margin_px) & (px <= [CAMERA.width_px - 1 - margin_px,
                                                    CAMERA.height_px - 1 - margin_px])))


def accuracy(n_per_height: int) -> None:
    rng = np.random.default_rng(2023)
    print(f"\n## Accuracy: roll and pitch uniform in +-20 deg, random yaw, sensor noise "
          f"sigma 2, {n_per_height} views per height (pattern fully in view)")
    print("| height | method | position p50 (cm) | p95 (cm) | p95 / height | yaw p50 (deg) "
          "| yaw p95 (deg) | no pose |")
    print("|---|---|---|---|---|---|---|---|")
    for h in (1.0, 2.0, 3.0, 4.0):
        poses = []
        while len(poses) < n_per_height:
            roll, pitch = np.radians(rng.uniform(-20, 20, 2))
            # Put the UAV so that its tilted camera looks near the pattern.
            pose = dict(height_m=h, yaw_rad=float(rng.uniform(-math.pi, math.pi)),
                        roll_rad=float(roll), pitch_rad=float(pitch))
            c, s = math.cos(pose["yaw_rad"]), math.sin(pose["yaw_rad"])
            # Forward/left offset (body, level) that puts the camera's axis over the pattern.
            fwd, left = -h * math.tan(pitch), h * math.tan(roll)
            jitter = rng.uniform(-0.08, 0.08, 2) * h
            pose["x_m"] = float(-(c * fwd - s * left) + jitter[0])
            pose["y_m"] = float(-(s * fwd + c * left) + jitter[1])
            if pattern_in_view(pose):
                poses.append(pose)
        for method in ("paper", "board"):
            estimator = PoseEstimator(CAMERA, config=EstimatorConfig(method=method))
            pos, yaw, missing = [], [], 0
            for k, pose in enumerate(poses):
                view = render_view(**pose, noise_sigma=2.0, seed=k)
                estimator.reset()
                est = estimator.process(view.image, view.attitude).estimate
                if est is None:
                    missing += 1
                    continue
                truth = relative_pose_from_transform(view.T_s_p)
                e = est.pattern_in_stabilized
                pos.append(math.dist((e.x_m, e.y_m, e.z_m), (truth.x_m, truth.y_m, truth.z_m)))
                yaw.append(math.degrees(yaw_error_rad(e.yaw_rad, truth.yaw_rad)))
            p50, p95 = np.percentile(pos, 50) * 100, np.percentile(pos, 95) * 100
            print(f"| {h:.0f} m | {method} | {p50:.2f} | {p95:.2f} | {p95 / h:.2f} % | "
                  f"{np.percentile(yaw, 50):.2f} | {np.percentile(yaw, 95):.2f} | {missing} |")


def detection_range(frames_per_height: int, heights: list[float]) -> None:
    print(f"\n## Detection range: camera straight down over the pattern origin, sensor noise "
          f"sigma 2, {frames_per_height} frames per height (small random drift and yaw)")
    print("| height (m) | perch: frames with a pose | plain OpenCV: frames with >= 1 marker "
          "| perch markers (median count) |")
    print("|---|---|---|---|")
    rng = np.random.default_rng(7)
    baseline = PlainBaseline()
    results = {}
    for h in heights:
        estimator = PoseEstimator(CAMERA)
        ok = base_ok = 0
        counts = []
        for k in range(frames_per_height):
            jitter = rng.uniform(-0.02, 0.02, 2) * max(h, 0.5)
            view = render_view(h, x_m=float(jitter[0]), y_m=float(jitter[1]),
                               yaw_rad=float(0.05 * k), noise_sigma=2.0, seed=k)
            est = estimator.process(view.image, view.attitude).estimate
            ok += est is not None
            counts.append(len(est.marker_ids) if est else 0)
            base_ok += baseline.process(view.image) > 0
        results[h] = ok / frames_per_height
        print(f"| {h:.2f} | {ok}/{frames_per_height} | {base_ok}/{frames_per_height} | "
              f"{statistics.median(counts):.0f} |")
    good = [h for h, f in results.items() if f >= 0.9]
    if good:
        print(f"perch: pose in >= 90 % of frames from {min(good):.2f} m to {max(good):.2f} m")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer frames (a smoke run)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    q = args.quick
    throughput(60 if q else 300, 1 if q else 3)
    accuracy(10 if q else 60)
    heights = [0.2, 0.25, 0.3, 0.5, 1.0, 2.0, 4.0, 6.0, 8.0, 10.0, 11.0, 12.0, 13.0, 14.0]
    detection_range(5 if q else 20, heights)


if __name__ == "__main__":
    main()
