"""Drawing detections on camera images (videos, the ground station)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from perch.vision.detect import Detections

__all__ = ["draw_markers"]


def draw_markers(bgr: NDArray[Any], detections: Detections) -> None:
    """Outline the pattern's detected markers in green with their ids, in place (BGR)."""
    if not detections.markers:
        return
    corners = [m.corners_px.reshape(1, 4, 2).astype(np.float32) for m in detections.markers]
    ids = np.array([[m.marker_id] for m in detections.markers], dtype=np.int32)
    cv2.aruco.drawDetectedMarkers(bgr, corners, ids, borderColor=(0, 255, 0))
