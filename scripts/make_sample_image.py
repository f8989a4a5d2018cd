"""Regenerate perch/data/sample_2m.png: the paper's pattern seen from 2 m.

The UAV hovers level 2 m above the pattern, 0.10 m to its right (pattern -x)
and yawed by 35 degrees, over the simulated solar farm, with sensor noise.
Run: python scripts/make_sample_image.py
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from perch.camera import CameraModel
from perch.geometry import transform_from
from perch.sim.render import Renderer

OUT = Path(__file__).resolve().parents[1] / "perch" / "data" / "sample_2m.png"


def main() -> None:
    renderer = Renderer(CameraModel.paper_default())
    T_w_p = transform_from(Rotation.from_euler("z", 0.3).as_matrix(), [2.0, -1.0, 0.4])
    T_p_b = transform_from(Rotation.from_euler("z", math.radians(35)).as_matrix(),
                           [-0.10, 0.0, 2.0])
    image = renderer.render_from_body(T_w_p @ T_p_b, T_w_p, rng=np.random.default_rng(7),
                                      noise_sigma=2.0)
    cv2.imwrite(str(OUT), image)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
