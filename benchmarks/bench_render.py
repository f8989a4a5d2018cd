"""Time the camera renderer: median milliseconds per 848x480 frame on one thread.

Run: ``python benchmarks/bench_render.py [--frames N]``. Poses: a UAV 1.5 to
4 m above the platform (and a high 10 to 30 m set), roll and pitch up to
20 deg, any yaw, the platform near the image centre; the paper's camera.
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from perch.camera import CameraModel
from perch.geometry import R_B_C_DOWNWARD, transform_from
from perch.sim.render import Renderer


def _poses(rng: np.random.Generator, n: int, alt_lo: float, alt_hi: float,
           ) -> list[tuple[np.ndarray, np.ndarray]]:
    poses = []
    for _ in range(n):
        p_w_p = np.array([rng.uniform(-100, 100), rng.uniform(-100, 100), 0.3])
        T_w_p = transform_from(Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix(),
                               p_w_p)
        roll, pitch = np.radians(rng.uniform(-20, 20, size=2))
        R_w_b = Rotation.from_euler("ZYX", [rng.uniform(-np.pi, np.pi), pitch, roll]).as_matrix()
        altitude = rng.uniform(alt_lo, alt_hi)
        offset = rng.uniform(-0.3, 0.3, size=2) * altitude
        T_w_c = transform_from(R_w_b @ R_B_C_DOWNWARD,
                               p_w_p + np.array([offset[0], offset[1], altitude]))
        poses.append((T_w_c, T_w_p))
    return poses


def _time_ms(fn, poses, rounds: int) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """Median wall-clock and CPU (this thread) milliseconds per frame, best of ``rounds``."""
    fn(*poses[0])
    best_wall, best_cpu = math.inf, math.inf
    for _ in range(rounds):
        wall, cpu = [], []
        for T_w_c, T_w_p in poses:
            w0, c0 = time.perf_counter(), time.thread_time()
            fn(T_w_c, T_w_p)
            wall.append(time.perf_counter() - w0)
            cpu.append(time.thread_time() - c0)
        best_wall = min(best_wall, 1e3 * float(np.median(wall)))
        best_cpu = min(best_cpu, 1e3 * float(np.median(cpu)))
    return best_wall, best_cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    camera = CameraModel.paper_default()
    t0 = time.perf_counter()
    renderer = Renderer(camera)
    build_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    low = _poses(rng, args.frames, 1.5, 4.0)
    high = _poses(rng, args.frames, 10.0, 30.0)
    landing = _poses(rng, args.frames, 0.3, 1.5)
    lens = CameraModel(camera.camera_matrix, np.array([-0.12, 0.05, 0.001, -0.0008, 0.0]),
                       camera.width_px, camera.height_px)
    distorted = Renderer(lens)
    noise_rng = np.random.default_rng(1)
    cases = {
        "clean, 1.5-4 m": (renderer.render, low),
        "clean, 10-30 m": (renderer.render, high),
        "clean, 0.3-1.5 m (landing)": (renderer.render, landing),
        "ground only, 1.5-4 m": (lambda T_w_c, T_w_p: renderer.render(T_w_c, None), low),
        "clean, lens distortion k1 = -0.12, 1.5-4 m": (distorted.render, low),
        "noise 3 + blur (4, 2) px + gain 1.2, 1.5-4 m": (
            lambda T_w_c, T_w_p: renderer.render(T_w_c, T_w_p, rng=noise_rng, noise_sigma=3.0,
                                                 motion_blur_px=(4.0, 2.0), exposure_gain=1.2),
            low),
    }
    print(f"renderer build (first one, ground generated): {build_s:.2f} s")
    print(f"{'case':48s} {'wall ms':>8s} {'cpu ms':>8s} {'fps':>6s}")
    for name, (fn, poses) in cases.items():
        wall_ms, cpu_ms = _time_ms(fn, poses, args.rounds)
        print(f"{name:48s} {wall_ms:8.2f} {cpu_ms:8.2f} {1e3 / wall_ms:6.0f}")


if __name__ == "__main__":
    main()
