"""Camera images of any depth to the 8-bit images the estimator takes.

The estimator (:class:`perch.vision.estimator.PoseEstimator`) takes 8-bit
gray or BGR images only and refuses the rest; :func:`uint8_from_image` is the
conversion for images read from files (16-bit PNG/TIFF, float EXR, ...),
outside the per-frame path.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["STRETCH_PERCENTILES", "uint8_from_image"]

#: The low and high percentiles of the finite pixel values that become 0 and 255.
STRETCH_PERCENTILES = (0.5, 99.5)


def uint8_from_image(image: NDArray[Any]) -> NDArray[np.uint8]:
    """An 8-bit copy of an image of any numeric dtype, same shape.

    uint8 images are returned as they are. Other images are stretched
    linearly so that the :data:`STRETCH_PERCENTILES` of their finite values
    become 0 and 255, then clipped: a few hot or dead pixels (a single
    saturated pixel of a 16-bit sensor) do not set the scale, which scaling by
    the maximum would do (the pattern then ends up in the bottom gray levels).
    NaN becomes 0, +-inf the ends of the range; bool images become 0 and 255;
    an image whose finite values are all equal becomes 0.

    Raises ValueError for a dtype that is not numeric (complex, object, str).
    """
    img = np.asarray(image)
    if img.dtype == np.uint8:
        return img
    if img.dtype == np.bool_:
        return img.astype(np.uint8) * np.uint8(255)
    if not (np.issubdtype(img.dtype, np.integer) or np.issubdtype(img.dtype, np.floating)):
        raise ValueError(f"image must have a numeric dtype, got {img.dtype}")
    values = img.astype(np.float64)
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        lo = hi = 0.0
    else:
        lo, hi = (float(v) for v in np.percentile(finite, STRETCH_PERCENTILES))
    if hi <= lo:
        scaled = np.where(values > lo, 255.0, 0.0)
    else:
        scaled = (values - lo) * (255.0 / (hi - lo))
    scaled = np.nan_to_num(scaled, nan=0.0, posinf=255.0, neginf=0.0)
    return np.clip(np.rint(scaled), 0, 255).astype(np.uint8)
