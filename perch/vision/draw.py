"""Drawing detections on camera images (videos, the ground station)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from perch.vision.detect import Detections

__all__ = ["draw_markers"]


def draw_markers(bgr: NDArray[Any], detections: Detections,
                 id_scale: float | None = None) -> None:
    """Outline the pattern's detected markers in green with their ids, in place (BGR).

    id_scale : font scale of the ids (Hershey simplex; drawn white on black at the
        marker's first corner); None: OpenCV's own (0.5, blue). An image to be shrunk
        by ``f`` needs ``0.5 / f`` to stay readable.
    """
    if not detections.markers:
        return
    corners = [m.corners_px.reshape(1, 4, 2).astype(np.float32) for m in detections.markers]
    ids = np.array([[m.marker_id] for m in detections.markers], dtype=np.int32)
    if id_scale is None:
        cv2.aruco.drawDetectedMarkers(bgr, corners, ids, borderColor=(0, 255, 0))
        return
    cv2.aruco.drawDetectedMarkers(bgr, corners, None, borderColor=(0, 255, 0))
    thickness = max(1, round(2 * id_scale))
    for m in detections.markers:
        x, y = (round(v) for v in m.corners_px[0])
        for color, extra in (((0, 0, 0), 2 * thickness), ((255, 255, 255), 0)):
            cv2.putText(bgr, str(m.marker_id), (x, y - 4), cv2.FONT_HERSHEY_SIMPLEX, id_scale,
                        color, thickness + extra, cv2.LINE_AA)
