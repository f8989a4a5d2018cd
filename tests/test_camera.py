"""Camera model: field of view, scaling, validation and calibration files."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from perch.camera import CameraError, CameraModel, load_camera
from perch.geometry import R_B_C_DOWNWARD, transform_from

K = np.array([[612.5, 0.0, 421.25], [0.0, 611.75, 238.5], [0.0, 0.0, 1.0]])
D5 = np.array([0.11, -0.23, 0.001, -0.002, 0.05])


def assert_same_camera(camera: CameraModel, width: int = 848, height: int = 480,
                       K_expected: np.ndarray = K, D_expected: np.ndarray = D5) -> None:
    np.testing.assert_allclose(camera.camera_matrix, K_expected)
    np.testing.assert_allclose(camera.distortion, D_expected)
    assert (camera.width_px, camera.height_px) == (width, height)


# --- the model --------------------------------------------------------------

def test_from_fov_gives_the_field_of_view_at_the_image_edges():
    camera = CameraModel.from_fov(848, 480, hfov_deg=69.0, vfov_deg=42.0)
    # Rays at half the field of view land on the outer edges of the edge pixels
    # (pixel centres are at integer coordinates, so the image spans -0.5 .. W - 0.5).
    h, v = math.tan(math.radians(34.5)), math.tan(math.radians(21.0))
    rays_c = np.array([[-h, 0, 1], [h, 0, 1], [0, -v, 1], [0, v, 1], [-h, -v, 1], [h, v, 1]])
    np.testing.assert_allclose(camera.project(rays_c),
                               [[-0.5, 239.5], [847.5, 239.5], [423.5, -0.5], [423.5, 479.5],
                                [-0.5, -0.5], [847.5, 479.5]], atol=1e-9)
    # The optical axis hits the image centre.
    np.testing.assert_allclose(camera.project(np.array([[0.0, 0.0, 1.0]])), [[423.5, 239.5]])
    assert not camera.has_distortion


def test_paper_default():
    camera = CameraModel.paper_default()
    assert (camera.width_px, camera.height_px) == (848, 480)
    np.testing.assert_allclose(camera.T_b_c[:3, :3], R_B_C_DOWNWARD)
    np.testing.assert_allclose(camera.T_b_c[:3, 3], 0.0)
    np.testing.assert_allclose(camera.distortion, np.zeros(5))
    fx, fy = camera.camera_matrix[0, 0], camera.camera_matrix[1, 1]
    assert 2 * math.degrees(math.atan(424 / fx)) == pytest.approx(69.0)
    assert 2 * math.degrees(math.atan(240 / fy)) == pytest.approx(42.0)


def test_from_fov_keeps_a_given_mounting():
    T_b_c = transform_from(R_B_C_DOWNWARD, [0.05, 0.0, -0.1])
    camera = CameraModel.from_fov(T_b_c=T_b_c)
    np.testing.assert_allclose(camera.T_b_c, T_b_c)


@pytest.mark.parametrize("factor", [0.5, 0.25, 2.0])
def test_scaled_keeps_pixel_centres(factor):
    camera = CameraModel(K, D5, 848, 480)
    small = camera.scaled(factor)
    assert (small.width_px, small.height_px) == (round(848 * factor), round(480 * factor))
    rng = np.random.default_rng(0)
    points_c = np.column_stack([rng.uniform(-1, 1, (20, 2)), rng.uniform(1, 4, 20)])
    # A point's pixel in the resized image: (u + 0.5) * factor - 0.5 (cv2.resize's mapping).
    np.testing.assert_allclose(small.project(points_c),
                               (camera.project(points_c) + 0.5) * factor - 0.5, atol=1e-9)
    np.testing.assert_allclose(small.distortion, camera.distortion)
    np.testing.assert_allclose(small.T_b_c, camera.T_b_c)


def test_project_matches_the_pinhole_formula():
    camera = CameraModel(K, np.zeros(5), 848, 480)
    uv = camera.project(np.array([[0.2, -0.1, 2.0]]))
    assert uv[0] == pytest.approx([612.5 * 0.1 + 421.25, 611.75 * -0.05 + 238.5])


def test_empty_distortion_becomes_zeros_and_to_dict():
    camera = CameraModel(K, np.zeros(0), 640, 360)
    np.testing.assert_allclose(camera.distortion, np.zeros(5))
    d = camera.to_dict()
    assert d["image_width"] == 640 and d["image_height"] == 360
    assert d["camera_matrix"] == K.tolist()
    assert np.asarray(d["T_b_c"]).shape == (4, 4)
    json.dumps(d)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"camera_matrix": np.eye(2)}, "camera_matrix must be a finite 3x3"),
        ({"camera_matrix": np.full((3, 3), np.nan)}, "camera_matrix must be a finite 3x3"),
        ({"camera_matrix": np.diag([-500.0, 500.0, 1.0])}, "not a pinhole matrix"),
        ({"camera_matrix": np.array([[500.0, 0, 1], [0, 500, 1], [0, 0, 2]])},
         "not a pinhole matrix"),
        ({"distortion": np.zeros(3)}, "distortion must have 0, 4, 5, 8, 12 or 14"),
        ({"distortion": [0.1, np.nan, 0, 0, 0]}, "finite coefficients"),
        ({"width_px": 0}, "width_px must be an integer >= 1, got 0"),
        ({"height_px": -480}, "height_px must be an integer >= 1, got -480"),
        ({"width_px": 848.5}, "width_px must be an integer >= 1, got 848.5"),
        ({"T_b_c": np.eye(3)}, "T_b_c: expected a transform of shape"),
        ({"T_b_c": np.diag([1.0, 1.0, -1.0, 1.0])}, "T_b_c: not a proper rotation"),
    ],
)
def test_model_validation(kwargs, match):
    args = {"camera_matrix": K, "distortion": D5, "width_px": 848, "height_px": 480, **kwargs}
    with pytest.raises(CameraError, match=match):
        CameraModel(**args)


def test_camera_error_is_a_value_error():
    assert issubclass(CameraError, ValueError)


# --- calibration files ------------------------------------------------------

def write_filestorage(path, distortion_shape=(1, 5)):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 848)
    fs.write("image_height", 480)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", D5.reshape(distortion_shape))
    fs.release()


@pytest.mark.parametrize("suffix", [".yml", ".yaml", ".xml", ".json"])
def test_opencv_filestorage_files(tmp_path, suffix):
    path = tmp_path / f"calib{suffix}"
    write_filestorage(path)
    if suffix in (".yml", ".yaml"):
        assert "!!opencv-matrix" in path.read_text()
    if suffix == ".xml":
        assert "<opencv_storage>" in path.read_text()
    assert_same_camera(load_camera(path))


def test_opencv_filestorage_column_distortion_and_no_size(tmp_path):
    path = tmp_path / "calib.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", K)
    fs.write("dist_coeffs", D5.reshape(5, 1))
    fs.release()
    assert_same_camera(load_camera(path))  # size defaults to 848x480


def test_opencv_yaml_without_the_header(tmp_path):
    source = tmp_path / "calib.yml"
    write_filestorage(source)
    headless = tmp_path / "headless.yaml"
    headless.write_text(source.read_text().split("---\n", 1)[1])
    assert_same_camera(load_camera(headless))


def test_opencv_xml_with_a_plain_sequence(tmp_path):
    path = tmp_path / "calib.xml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", K)
    fs.write("image_width", 640)
    fs.write("image_height", 360)
    fs.startWriteStruct("distortion_coefficients", cv2.FileNode_SEQ)
    for value in D5:
        fs.write("", float(value))
    fs.endWriteStruct()
    fs.release()
    assert_same_camera(load_camera(path), 640, 360)


def test_plain_yaml_and_json(tmp_path):
    yaml_path = tmp_path / "plain.yaml"
    yaml_path.write_text(
        f"image_width: 1280\nimage_height: 720\ncamera_matrix: {K.tolist()}\n"
        f"distortion_coefficients: {D5.tolist()}\n")
    assert_same_camera(load_camera(yaml_path), 1280, 720)
    json_path = tmp_path / "plain.json"
    json_path.write_text(json.dumps({"K": K.ravel().tolist(), "D": D5.tolist(),
                                     "width": 1280, "height": 720}))
    assert_same_camera(load_camera(json_path), 1280, 720)


def test_plain_file_with_mounting(tmp_path):
    T_b_c = transform_from(R_B_C_DOWNWARD, [0.1, 0.0, -0.05])
    path = tmp_path / "mounted.json"
    path.write_text(json.dumps({"camera_matrix": K.tolist(), "dist_coeffs": D5.tolist(),
                                "T_b_c": T_b_c.tolist()}))
    np.testing.assert_allclose(load_camera(path).T_b_c, T_b_c)


ROS_CAMERA_INFO = f"""\
image_width: 848
image_height: 480
camera_name: d435_color
camera_matrix:
  rows: 3
  cols: 3
  data: {K.ravel().tolist()}
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: {D5.tolist()}
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [612.5, 0, 421.25, 0, 0, 611.75, 238.5, 0, 0, 0, 1, 0]
"""


def test_ros_camera_info_yaml(tmp_path):
    path = tmp_path / "camera_info.yaml"
    path.write_text(ROS_CAMERA_INFO)
    camera = load_camera(path)
    assert_same_camera(camera)
    np.testing.assert_allclose(camera.T_b_c[:3, :3], R_B_C_DOWNWARD)  # default mounting


def test_ros_rational_polynomial(tmp_path):
    D8 = np.array([0.1, -0.2, 0.001, 0.002, 0.03, 0.01, -0.02, 0.005])
    path = tmp_path / "camera_info.yaml"
    path.write_text(ROS_CAMERA_INFO.replace("plumb_bob", "rational_polynomial")
                    .replace(f"cols: 5\n  data: {D5.tolist()}", f"cols: 8\n  data: {D8.tolist()}"))
    assert_same_camera(load_camera(path), D_expected=D8)


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("garbage.yaml", "camera_matrix: [1, 2\n", "not valid YAML/JSON"),
        ("garbage.json", "{camera_matrix", "not valid YAML/JSON"),
        ("garbage.xml", "<opencv_storage><camera_matrix", "not a valid OpenCV calibration file"),
        ("broken.yml", "%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   data: [1,",
         "not valid YAML/JSON"),
        ("list.yaml", "- 1\n- 2\n", "expected a mapping with camera_matrix"),
        ("empty.yaml", "", "expected a mapping with camera_matrix"),
        ("nok.yaml", "distortion_coefficients: [0, 0, 0, 0, 0]\n", "no camera matrix"),
        ("k2x2.yaml", "camera_matrix: [[1, 0], [0, 1]]\n", "camera_matrix must be a finite 3x3"),
        ("kragged.yaml", "camera_matrix: [[1, 0, 2], [0, 1]]\n", "not a numeric matrix"),
        ("ktext.yaml", "camera_matrix: hello\n", "not a numeric matrix"),
        ("kros.yaml", "camera_matrix: {rows: 3, cols: 3, data: [1, 2, 3]}\n",
         "camera_matrix has 3 values for 3x3"),
        ("krows.yaml", "camera_matrix: {rows: three, cols: 3, data: [1, 2, 3]}\n",
         "not a numeric matrix"),
        ("knodata.yaml", "camera_matrix: {rows: 3, cols: 3}\n", "camera_matrix has no 'data'"),
        ("d3.yaml", f"camera_matrix: {K.tolist()}\ndistortion_coefficients: [0.1, 0.2, 0.3]\n",
         "distortion must have 0, 4, 5, 8, 12 or 14"),
        ("model.yaml", ROS_CAMERA_INFO.replace("plumb_bob", "equidistant"),
         "distortion_model 'equidistant' is not supported"),
        ("width.yaml", f"camera_matrix: {K.tolist()}\nimage_width: wide\n",
         "image_width must be an integer, got 'wide'"),
        ("zero.yaml", f"camera_matrix: {K.tolist()}\nimage_height: 0\n",
         "image_height must be an integer >= 1, got 0"),
        ("tbc.yaml", f"camera_matrix: {K.tolist()}\nT_b_c: [[1, 0], [0, 1]]\n",
         "T_b_c: expected a transform of shape"),
    ],
)
def test_bad_files_name_the_file(tmp_path, name, content, match):
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(CameraError, match=match) as info:
        load_camera(path)
    assert str(info.value).startswith(f"{path}: ")


def test_wrong_shape_in_a_filestorage_file(tmp_path):
    path = tmp_path / "calib.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.eye(4))
    fs.release()
    with pytest.raises(CameraError, match=f"{path}: camera_matrix must be a finite 3x3"):
        load_camera(path)


def test_missing_and_binary_files(tmp_path):
    missing = tmp_path / "none.yaml"
    with pytest.raises(CameraError, match=f"{missing}: cannot read camera file"):
        load_camera(missing)
    binary = tmp_path / "calib.yaml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(CameraError, match=f"{binary}: not a text calibration file"):
        load_camera(binary)


# --- implausible values ------------------------------------------------------

def _plain(**fields) -> str:
    """A plain YAML calibration of K, D5, 848x480 with some fields replaced."""
    data = {"image_width": 848, "image_height": 480, "camera_matrix": K.tolist(),
            "distortion_coefficients": D5.tolist(), **fields}
    return "".join(f"{key}: {json.dumps(value)}\n" for key, value in data.items())


def _K(**entries) -> list:
    k = K.copy()
    index = {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2)}
    for name, value in entries.items():
        k[index[name]] = value
    return k.tolist()


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (_plain(image_width=True), "image_width must be an integer, got True"),
        (_plain(image_height=False), "image_height must be an integer, got False"),
        (_plain(image_width=848.7), "image_width must be an integer >= 1, got 848.7"),
        (_plain(image_width="848"), "image_width must be an integer, got '848'"),
        (_plain(image_height=-480), "image_height must be an integer >= 1, got -480"),
        (_plain(camera_matrix=_K(fx=1e-9)), r"fx = 1e-09 px is not a plausible focal length"),
        (_plain(camera_matrix=_K(fy=1e6)), r"fy = 1000000.0 px is not a plausible focal"),
        (_plain(camera_matrix=_K(cx=-5000.0)), r"cx = -5000.0 px: the principal point must "
                                               r"be inside the 848x480 image"),
        (_plain(camera_matrix=_K(cy=480.0)), r"cy = 480.0 px: the principal point"),
        (_plain(distortion_coefficients=[1e300, 0, 0, 0, 0]),
         r"distortion coefficient 0 is 1e\+300, not a plausible lens"),
        (_plain(distortion_coefficients=[0.1, 0, 0, 0, -5e3]), "distortion coefficient 4"),
        (ROS_CAMERA_INFO.replace("image_width: 848\n", ""),
         "a ROS camera_info must give image_width"),
        (ROS_CAMERA_INFO.replace("image_height: 480\n", ""),
         "a ROS camera_info must give image_height"),
    ],
)
def test_implausible_calibrations_name_the_file_field_and_value(tmp_path, content, match):
    path = tmp_path / "calib.yaml"
    path.write_text(content)
    with pytest.raises(CameraError, match=match) as info:
        load_camera(path)
    assert str(info.value).startswith(f"{path}: ")


def test_the_limits_keep_real_calibrations():
    CameraModel(K, D5, 848, 480)
    CameraModel(np.array([[1.5, 0, -0.5], [0, 1.5, 479.5], [0, 0, 1]]), D5, 848, 480)
    CameraModel.from_fov(32, 24).scaled(0.5)
    CameraModel(K, np.array([0.1, -0.2, 0, 0, 0.03, 80.0, -120.0, 900.0]), 848, 480)


_XML_K = """<?xml version="1.0"?>
<opencv_storage>
<camera_matrix type_id="opencv-matrix"><rows>3</rows><cols>3</cols><dt>d</dt>
  <data>{}</data></camera_matrix>
</opencv_storage>
"""


@pytest.mark.parametrize(("data", "match"), [
    ("612.5 0. 421.25 0. 611.75 238.5 0. 0.", "camera_matrix is not a valid matrix"),
    ("612.5 0. 421.25 0. abc 238.5 0. 0. 1.", "camera_matrix is not a valid matrix"),
])
def test_a_filestorage_matrix_of_the_wrong_size_or_with_text(tmp_path, data, match):
    """cv2.FileStorage raised cv2.error on these (in perch fly and perch replay)."""
    path = tmp_path / "calib.xml"
    path.write_text(_XML_K.format(data))
    with pytest.raises(CameraError, match=f"{path}: {match}"):
        load_camera(path)


def test_a_filestorage_sequence_with_text(tmp_path):
    path = tmp_path / "calib.yml"
    path.write_text(f"%YAML:1.0\n---\ncamera_matrix: {K.tolist()}\n"
                    "distortion_coefficients: [0.1, wide, 0, 0, 0]\n")
    with pytest.raises(CameraError, match=r"not a numeric matrix|not a number"):
        load_camera(path)


def test_the_sample_calibrations_still_load():
    from pathlib import Path

    data = Path(__file__).resolve().parents[1] / "perch" / "data"
    files = [p for p in data.rglob("*") if p.suffix in (".yaml", ".yml", ".xml", ".json")
             and "camera" in p.read_text(errors="ignore")[:4000]]
    for path in files:
        if any(key in path.read_text(errors="ignore") for key in ("camera_matrix", "K:")):
            load_camera(path)
