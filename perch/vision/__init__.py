"""Relative pose of the marker pattern from one camera image and the attitude.

:class:`PoseEstimator` is the entry point: detection with tracking
(:mod:`perch.vision.detect`), per-marker IPPE poses with the gravity check
(:mod:`perch.vision.marker_pose`), and fusion by the paper's method or the
gravity-aided joint fit (:mod:`perch.vision.fusion`).
"""

from perch.vision.detect import Detections, DetectorConfig, MarkerDetection, MarkerDetector
from perch.vision.estimator import DuplicateMarker, EstimatorConfig, FrameResult, PoseEstimator

__all__ = [
    "Detections",
    "DetectorConfig",
    "DuplicateMarker",
    "EstimatorConfig",
    "FrameResult",
    "MarkerDetection",
    "MarkerDetector",
    "PoseEstimator",
]
