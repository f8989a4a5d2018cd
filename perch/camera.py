"""Camera model: intrinsics, distortion, image size and mounting ``T_b_c``.

The camera frame ``c`` is OpenCV's: x right, y down, z along the optical
axis. ``T_b_c`` is the pose of the camera in the body frame (FLU). The
default is the paper's camera: 848x480 pixels, 69 x 42 degree field of view,
no distortion, looking straight down with the image top towards the body's
front (:data:`perch.geometry.R_B_C_DOWNWARD`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from perch.checks import is_number, whole_number
from perch.errors import PerchError
from perch.geometry import R_B_C_DOWNWARD, check_transform, transform_from

__all__ = ["DISTORTION_MAX_ABS", "FOCAL_MAX_IMAGE_SIZES", "CameraError", "CameraModel",
           "load_camera"]

#: The largest focal length accepted, in image sizes (the larger of width and
#: height): 100 is a field of view of about 0.6 degree.
FOCAL_MAX_IMAGE_SIZES = 100.0
#: The largest magnitude accepted for a distortion coefficient (OpenCV's
#: rational model reaches tens; 1e3 is far past any real lens).
DISTORTION_MAX_ABS = 1e3


class CameraError(PerchError, ValueError):
    """A camera description or calibration file is invalid."""


def _default_T_b_c() -> NDArray[np.float64]:
    return transform_from(R_B_C_DOWNWARD, [0.0, 0.0, 0.0])


@dataclass(frozen=True, eq=False)
class CameraModel:
    """A pinhole camera with OpenCV distortion.

    camera_matrix : (3, 3) ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in pixels,
        pixel centres at integer coordinates (OpenCV).
    distortion : (n,) OpenCV coefficients ``(k1, k2, p1, p2[, k3, ...])``.
    width_px, height_px : image size.
    T_b_c : (4, 4) camera pose in the body frame (FLU), metres.
    """

    camera_matrix: NDArray[np.float64]
    distortion: NDArray[np.float64]
    width_px: int
    height_px: int
    T_b_c: NDArray[np.float64] = field(default_factory=_default_T_b_c)

    def __post_init__(self) -> None:
        try:
            K = np.asarray(self.camera_matrix, dtype=float)
        except (TypeError, ValueError):
            raise CameraError(f"camera_matrix is not a numeric matrix: "
                              f"{self.camera_matrix!r}") from None
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise CameraError(f"camera_matrix must be a finite 3x3 matrix, got {K.tolist()}")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
            raise CameraError(f"camera_matrix is not a pinhole matrix: {K.tolist()}")
        try:
            d = np.asarray(self.distortion, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise CameraError(f"distortion is not a list of numbers: "
                              f"{self.distortion!r}") from None
        if d.size not in (0, 4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
            raise CameraError(f"distortion must have 0, 4, 5, 8, 12 or 14 finite coefficients, "
                              f"got {d.tolist()}")
        if np.any(np.abs(d) > DISTORTION_MAX_ABS):
            k = int(np.argmax(np.abs(d)))
            raise CameraError(f"distortion coefficient {k} is {float(d[k])!r}, not a "
                              f"plausible lens (|coefficient| <= {DISTORTION_MAX_ABS:g})")
        for name in ("width_px", "height_px"):
            value = getattr(self, name)
            object.__setattr__(self, name, whole_number(name, value, CameraError, minimum=1))
        w, h = int(self.width_px), int(self.height_px)
        f_max = FOCAL_MAX_IMAGE_SIZES * max(w, h)
        for name, f in (("fx", K[0, 0]), ("fy", K[1, 1])):
            if not 1.0 < f < f_max:
                raise CameraError(f"camera_matrix {name} = {float(f)!r} px is not a plausible "
                                  f"focal length for a {w}x{h} image (1 < {name} < {f_max:g})")
        for name, c, size in (("cx", K[0, 2], w), ("cy", K[1, 2], h)):
            if not -0.5 <= c <= size - 0.5:
                raise CameraError(f"camera_matrix {name} = {float(c)!r} px: the principal point "
                                  f"must be inside the {w}x{h} image (-0.5 <= {name} <= "
                                  f"{size - 0.5:g})")
        try:
            T = check_transform(self.T_b_c)
        except ValueError as exc:
            raise CameraError(f"T_b_c: {exc}") from None
        object.__setattr__(self, "camera_matrix", K)
        object.__setattr__(self, "distortion", d if d.size else np.zeros(5))
        object.__setattr__(self, "T_b_c", T)

    @classmethod
    def from_fov(cls, width_px: int = 848, height_px: int = 480, hfov_deg: float = 69.0,
                 vfov_deg: float = 42.0, T_b_c: NDArray[np.float64] | None = None) -> CameraModel:
        """An ideal camera from its image size and full fields of view (degrees)."""
        fx = (width_px / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        fy = (height_px / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
        K = np.array([[fx, 0.0, (width_px - 1) / 2.0], [0.0, fy, (height_px - 1) / 2.0],
                      [0.0, 0.0, 1.0]])
        return cls(K, np.zeros(5), width_px, height_px,
                   _default_T_b_c() if T_b_c is None else T_b_c)

    @classmethod
    def paper_default(cls) -> CameraModel:
        """The paper's camera (section 5.1): 848x480, 69 x 42 deg, looking down."""
        return cls.from_fov()

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.distortion != 0.0))

    def scaled(self, factor: float) -> CameraModel:
        """The same camera for an image resized by ``factor`` (pixel centres kept)."""
        K = self.camera_matrix.copy()
        K[0, 0] *= factor
        K[1, 1] *= factor
        K[0, 2] = (K[0, 2] + 0.5) * factor - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * factor - 0.5
        return CameraModel(K, self.distortion, round(self.width_px * factor),
                           round(self.height_px * factor), self.T_b_c)

    def project(self, points_c: NDArray[np.float64]) -> NDArray[np.float64]:
        """Pixels (n, 2) of points (n, 3) given in the camera frame."""
        pts = np.asarray(points_c, dtype=float).reshape(-1, 1, 3)
        image_points, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.camera_matrix,
                                            self.distortion)
        return np.asarray(image_points.reshape(-1, 2))

    def to_dict(self) -> dict[str, Any]:
        return {
            "image_width": self.width_px,
            "image_height": self.height_px,
            "camera_matrix": self.camera_matrix.tolist(),
            "distortion_coefficients": self.distortion.tolist(),
            "T_b_c": self.T_b_c.tolist(),
        }


def _matrix(value: Any, name: str, path: Path) -> NDArray[np.float64]:
    """A matrix given as nested lists, a flat list, or a ROS ``{rows, cols, data}`` mapping."""
    if isinstance(value, np.ndarray):
        return value.astype(float)
    if isinstance(value, dict):
        if "data" not in value:
            raise CameraError(f"{path}: {name} has no 'data'")
        try:
            data = np.asarray(value["data"], dtype=float)
            rows, cols = value.get("rows"), value.get("cols")
            if rows is not None and cols is not None:
                if data.size != int(rows) * int(cols):
                    raise CameraError(f"{path}: {name} has {data.size} values for {rows}x{cols}")
                data = data.reshape(int(rows), int(cols))
        except (TypeError, ValueError) as exc:
            if isinstance(exc, CameraError):
                raise
            raise CameraError(f"{path}: {name} is not a numeric matrix: {value!r}") from None
        return data
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise CameraError(f"{path}: {name} is not a numeric matrix: {value!r}") from None


_K_KEYS = ("camera_matrix", "K", "cameraMatrix", "intrinsics")
_D_KEYS = ("distortion_coefficients", "dist_coeffs", "distortion", "D", "distCoeffs",
           "dist_coeff")
_W_KEYS = ("image_width", "width")
_H_KEYS = ("image_height", "height")


#: Keys only a ROS camera_info has: such a file always gives its image size.
_ROS_ONLY_KEYS = ("distortion_model", "camera_name", "rectification_matrix", "projection_matrix")


def _image_size(value: Any, name: str, path: Path) -> int:
    """An image width or height from a file: a whole number >= 1 (``848`` or, as
    ``cv2.FileStorage`` reads it, ``848.0``); bool, text and fractions refused."""
    if not is_number(value):
        raise CameraError(f"{path}: {name} must be an integer, got {value!r}")
    if not (math.isfinite(value) and float(value).is_integer() and value >= 1):
        raise CameraError(f"{path}: {name} must be an integer >= 1, got {value!r}")
    return int(value)


def _first(data: dict[str, Any], keys: tuple[str, ...]) -> Any:
    for key in keys:
        if key in data:
            return data[key]
    return None


class _OpenCVYamlLoader(yaml.SafeLoader):
    """PyYAML loader for ``cv2.FileStorage`` YAML: ``!!opencv-matrix`` is a mapping
    ``{rows, cols, dt, data}``."""


_OpenCVYamlLoader.add_constructor(
    "tag:yaml.org,2002:opencv-matrix",
    lambda loader, node: loader.construct_mapping(node, deep=True),  # type: ignore[arg-type]
)


def _filestorage_number(node: Any, key: str, path: Path) -> float:
    if not (node.isInt() or node.isReal()):
        raise CameraError(f"{path}: {key} holds a value that is not a number: "
                          f"{node.string() or node.type()!r}")
    return float(node.real())


def _load_opencv_filestorage(path: Path) -> dict[str, Any]:
    """Read an OpenCV XML calibration file with ``cv2.FileStorage``."""
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # cv2 raises SystemError wrapping its parse error
        cause = exc.__cause__ if exc.__cause__ is not None else exc
        raise CameraError(f"{path}: not a valid OpenCV calibration file: "
                          f"{str(cause).strip().splitlines()[-1]}") from None
    if not fs.isOpened():
        raise CameraError(f"{path}: OpenCV cannot open this calibration file")
    out: dict[str, Any] = {}
    try:
        for key in (*_K_KEYS, *_D_KEYS, *_W_KEYS, *_H_KEYS, "T_b_c"):
            node = fs.getNode(key)
            if node.empty():
                continue
            try:
                if node.isInt() or node.isReal():
                    out[key] = node.real()
                elif node.isSeq():
                    out[key] = [_filestorage_number(node.at(i), key, path)
                                for i in range(node.size())]
                else:
                    mat = node.mat()
                    out[key] = mat if mat is not None else None
            except (cv2.error, SystemError) as exc:
                cause = exc.__cause__ if exc.__cause__ is not None else exc
                reason = str(cause).strip().splitlines()[-1] if str(cause).strip() else ""
                raise CameraError(f"{path}: {key} is not a valid matrix (it must hold "
                                  f"rows x cols numbers): {reason}") from None
    finally:
        fs.release()
    return out


def load_camera(path: str | Path) -> CameraModel:
    """Load a camera from an OpenCV calibration file (YAML/XML/JSON written by
    ``cv2.FileStorage`` or plain YAML/JSON with ``camera_matrix`` and
    distortion coefficients) or a ROS ``camera_info`` YAML.

    An optional ``T_b_c`` (4x4, camera pose in the FLU body frame) sets the
    mounting; without it the camera looks straight down, image top forward.
    Image size defaults to 848x480 when an OpenCV or plain file does not give
    it; a ROS ``camera_info`` must give it. Raises :class:`CameraError` naming
    the file, the field and the value for anything else: a size that is not a
    whole number >= 1, an implausible focal length (not 1 px < f < 100 image
    sizes), a principal point outside the image, a non-finite or implausible
    distortion coefficient (|k| > 1e3), a matrix of the wrong size or with text
    in it.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise CameraError(f"{path}: cannot read camera file: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise CameraError(f"{path}: not a text calibration file") from None
    data: Any
    stripped = text.lstrip()
    if path.suffix.lower() == ".xml" or stripped.startswith("<"):
        data = _load_opencv_filestorage(path)
    else:
        if stripped.startswith("%YAML:"):  # OpenCV's header, not a valid YAML directive
            stripped = stripped.split("\n", 1)[1] if "\n" in stripped else ""
        try:
            if path.suffix.lower() == ".json" or stripped.startswith("{"):
                data = json.loads(stripped)
            else:
                data = yaml.load(stripped, Loader=_OpenCVYamlLoader)  # a SafeLoader subclass
        except (json.JSONDecodeError, yaml.YAMLError) as exc:
            raise CameraError(f"{path}: not valid YAML/JSON: {exc}") from None
    if not isinstance(data, dict):
        raise CameraError(f"{path}: expected a mapping with camera_matrix and distortion")
    K_raw = _first(data, _K_KEYS)
    if K_raw is None:
        raise CameraError(f"{path}: no camera matrix (looked for {', '.join(_K_KEYS)})")
    K = _matrix(K_raw, "camera_matrix", path)
    if K.size == 9:
        K = K.reshape(3, 3)
    D_raw = _first(data, _D_KEYS)
    D = np.zeros(5) if D_raw is None else _matrix(D_raw, "distortion", path).reshape(-1)
    model = data.get("distortion_model")
    if model not in (None, "plumb_bob", "rational_polynomial"):
        raise CameraError(f"{path}: distortion_model {model!r} is not supported "
                          f"(use plumb_bob or rational_polynomial)")
    ros = any(key in data for key in _ROS_ONLY_KEYS)
    size = []
    for keys, default in ((_W_KEYS, 848), (_H_KEYS, 480)):
        value = _first(data, keys)
        if value is None and ros:
            raise CameraError(f"{path}: a ROS camera_info must give {keys[0]} (the image "
                              f"size the calibration is for)")
        size.append(default if value is None else _image_size(value, keys[0], path))
    T_raw = data.get("T_b_c")
    try:
        return CameraModel(
            camera_matrix=K,
            distortion=D,
            width_px=size[0],
            height_px=size[1],
            T_b_c=_default_T_b_c() if T_raw is None else _matrix(T_raw, "T_b_c", path),
        )
    except CameraError as exc:
        raise CameraError(f"{path}: {exc}") from None
