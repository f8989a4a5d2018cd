"""Regenerate the README's pictures in docs/img/.

- ``figure12.png``: the paper run's figure (``perch sim --scenario paper --seed 0
  --no-log``, its ``figure.png``), downsized to a README-friendly width;
- ``camera-frame.png``: one camera frame with its detections, as the simulator's
  video draws it: perch's renderer, estimator and ``perch.sim.outputs.annotate_frame``
  (``perch.vision.draw`` outlines). The UAV hovers 1.3 m over the pattern, off-centre,
  yawed 25 deg and rolled 3 deg, over the simulated solar farm with sensor noise.

Both are deterministic (seeded) and kept under about 300 kB each.
Run from the repository root: ``PYTHONPATH=. python scripts/make_readme_images.py``
(the simulator run takes a minute or two).
"""

from __future__ import annotations

import math
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation

from perch.camera import CameraModel
from perch.cli import main as perch_main
from perch.geometry import transform_from
from perch.messages import Attitude, RelativePose
from perch.pattern import PAPER_PATTERN
from perch.sim.outputs import annotate_frame
from perch.sim.render import Renderer
from perch.sim.runner import FrameRecord
from perch.vision import PoseEstimator

OUT = Path(__file__).resolve().parents[1] / "docs" / "img"
FIGURE_WIDTH_PX = 1000
MAX_BYTES = 300_000


def save_png(image: Image.Image, path: Path) -> None:
    """An optimized PNG; quantized to fewer colours (256, 128, 64) while over MAX_BYTES
    (the camera's sensor noise makes a gray frame hard to compress)."""
    image.save(path, optimize=True)
    for colours in (256, 128, 64):
        if path.stat().st_size <= MAX_BYTES:
            break
        image.convert("RGB").quantize(colours, dither=Image.Dither.NONE).save(path,
                                                                            optimize=True)
    size = path.stat().st_size
    print(f"wrote {path}: {image.size[0]} x {image.size[1]} px, {size / 1000:.0f} kB")
    if size > MAX_BYTES:
        raise SystemExit(f"{path} is {size} bytes, over {MAX_BYTES}")


def make_figure12(out: Path) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "paper-0"
        status = perch_main(["sim", "--scenario", "paper", "--seed", "0", "--no-log",
                             "--no-video", "--quiet", "--out", str(run)])
        if status != 0:
            raise SystemExit(f"perch sim exited with {status}")
        with Image.open(run / "figure.png") as figure:
            figure.load()
            scale = FIGURE_WIDTH_PX / figure.size[0]
            small = figure.convert("RGB").resize(
                (FIGURE_WIDTH_PX, round(figure.size[1] * scale)), Image.Resampling.LANCZOS)
    save_png(small, out)


def make_camera_frame(out: Path) -> None:
    camera = CameraModel.paper_default()
    renderer = Renderer(camera)
    T_w_p = transform_from(Rotation.from_euler("z", 0.3).as_matrix(), [2.0, -1.0, 0.4])
    truth = RelativePose(0.10, -0.06, 1.3, math.radians(25.0))
    attitude = Attitude(t_s=0.0, roll_rad=math.radians(3.0), pitch_rad=0.0)
    # R_p_b = Rz(yaw) Ry(pitch) Rx(roll) (perch.messages.Attitude: R_s_b = Ry Rx)
    R_p_b = Rotation.from_euler("ZYX", [truth.yaw_rad, attitude.pitch_rad,
                                        attitude.roll_rad]).as_matrix()
    T_p_b = transform_from(R_p_b, [truth.x_m, truth.y_m, truth.z_m])
    image = renderer.render_from_body(T_w_p @ T_p_b, T_w_p, rng=np.random.default_rng(7),
                                      noise_sigma=2.0)
    result = PoseEstimator(camera, PAPER_PATTERN).process(image, attitude)
    if result.estimate is None:
        raise SystemExit(f"no pose in the camera frame: {result.reason}")
    record = FrameRecord(t_capture_s=0.0, t_delivered_s=0.0, image=image, result=result,
                         attitude=attitude, truth=truth, state="HOLD", camera=camera)
    bgr = annotate_frame(record, scale=1.0)
    save_png(Image.fromarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)), out)


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    make_camera_frame(OUT / "camera-frame.png")
    make_figure12(OUT / "figure12.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
