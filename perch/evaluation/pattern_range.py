"""How high and how low a pattern gives a pose, and where its closest markers merge.

:func:`measure_pattern` renders the pattern (:class:`perch.sim.render.Renderer`) from a
level UAV straight above its origin at each height of a sweep, with the simulator's
sensor noise and a motion blur, and runs perch's estimator
(:class:`perch.vision.estimator.PoseEstimator`, a fresh one per height: a full-image
search, no tracking) on each image. It reports the lowest and highest heights with a
pose, and two figures for the closest two markers: the height above which they merge by
the pixel-gap rule (:func:`perch.pattern_design.merge_altitude_m`: their white gap under
one pixel) and the height up to which both are detected at every swept height (where
they merge, or where the smaller gets too small, whichever comes first). Merging near
the limit depends on where the gap falls between pixels, so each height is also seen
from half a pixel aside, and the pair counts as detected only when both views find
both (perch's detector still splits a 0.6 px gap in some views: Table 1's pair is found
at 3 m now and then, and lost from 1.8 m in others).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from perch.camera import CameraModel
from perch.geometry import transform_from
from perch.messages import Attitude
from perch.pattern import Pattern
from perch.pattern_design import merge_altitude_m, min_gap_m
from perch.sim.render import Renderer
from perch.vision.estimator import PoseEstimator

__all__ = ["PatternRange", "default_heights_m", "measure_pattern"]

#: Height of the platform top above the ground in the rendered views, m.
_PLATFORM_HEIGHT_M = 0.4


@dataclass(frozen=True)
class PatternRange:
    """What :func:`measure_pattern` measured.

    lowest_pose_m, highest_pose_m : lowest and highest swept height above the pattern
        with a pose (None: no pose at any).
    posed_heights_m : every swept height with a pose.
    closest_ids : the two markers with the smallest white gap, ``gap_m`` (m) apart.
    merge_altitude_m : the pixel-gap rule's height above which those two merge (m).
    pair_seen_up_to_m : the highest swept height up to which both were detected in both
        views at every swept height from the first where they were (None: never both).
    """

    lowest_pose_m: float | None
    highest_pose_m: float | None
    posed_heights_m: tuple[float, ...]
    closest_ids: tuple[int, int]
    gap_m: float
    merge_altitude_m: float
    pair_seen_up_to_m: float | None


def default_heights_m(low_m: float = 0.3, high_m: float = 16.0, step: float = 1.12
                      ) -> tuple[float, ...]:
    """A geometric sweep of heights from ``low_m`` to ``high_m`` (m), ``step`` apart
    (ratio), rounded to cm."""
    out, h = [], low_m
    while h <= high_m + 1e-9:
        out.append(round(h, 2))
        h *= step
    return tuple(out)


def measure_pattern(pattern: Pattern, *, camera: CameraModel | None = None,
                    platform_size_m: tuple[float, float] = (0.50, 0.56),
                    heights_m: Sequence[float] | None = None, noise_sigma: float = 2.0,
                    motion_blur_px: float = 1.5, seed: int = 0) -> PatternRange:
    """Measure ``pattern`` (module docstring) over ``heights_m`` (default
    :func:`default_heights_m`), seen by ``camera`` (default: the paper's) on a board of
    ``platform_size_m``, with ``noise_sigma`` gray levels of sensor noise (seeded) and a
    motion blur of ``motion_blur_px`` pixels along the image diagonal (across gaps of
    either direction)."""
    camera = camera if camera is not None else CameraModel.paper_default()
    heights = tuple(default_heights_m() if heights_m is None else heights_m)
    if not heights or not all(math.isfinite(h) and h > 0 for h in heights):
        raise ValueError(f"heights_m must be positive heights, got {heights!r}")
    renderer = Renderer(camera, pattern, platform_size_m=platform_size_m)
    T_w_p = transform_from(np.eye(3), [0.0, 0.0, _PLATFORM_HEIGHT_M])
    rng = np.random.default_rng(seed)
    blur = (motion_blur_px / math.sqrt(2.0), motion_blur_px / math.sqrt(2.0))  # across both axes
    gap, id_a, id_b = min_gap_m(pattern)
    focal_px = float(max(camera.camera_matrix[0, 0], camera.camera_matrix[1, 1]))
    posed: list[float] = []
    pair_seen: float | None = None
    pair_lost = False
    for h in sorted(heights):
        both = True
        for view in range(2):
            aside_m = 0.5 * h / focal_px * view  # half a pixel, in x and y
            T_w_b = transform_from(np.eye(3), [aside_m, aside_m, _PLATFORM_HEIGHT_M + h])
            image = renderer.render_from_body(T_w_b, T_w_p, rng=rng, noise_sigma=noise_sigma,
                                              motion_blur_px=blur)
            result = PoseEstimator(camera, pattern).process(image, Attitude(0.0, 0.0, 0.0))
            if view == 0 and result.estimate is not None:
                posed.append(h)
            seen = set(result.detections.ids) | {d.marker_id
                                                 for d in result.detections.duplicates}
            both = both and id_a in seen and id_b in seen
        if both and not pair_lost:
            pair_seen = h
        elif pair_seen is not None:
            pair_lost = True
    return PatternRange(
        lowest_pose_m=min(posed) if posed else None,
        highest_pose_m=max(posed) if posed else None,
        posed_heights_m=tuple(posed),
        closest_ids=(id_a, id_b),
        gap_m=gap,
        merge_altitude_m=merge_altitude_m(pattern, camera) if id_a >= 0 else math.inf,
        pair_seen_up_to_m=pair_seen,
    )
