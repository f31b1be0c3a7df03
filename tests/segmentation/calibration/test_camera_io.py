"""Camera files: ROS camera_info and OpenCV YAML read back by read_intrinsics; the extrinsic file."""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from segmentation.calibration import (
    BoardViews,
    CalibrationError,
    CalibrationOptions,
    CameraCalibration,
    Extrinsic,
    calibrate_camera,
    read_corner_points,
    read_extrinsic,
    write_camera_files,
    write_extrinsic,
)
from segmentation.core.errors import FormatError, RgbdDetectError, ValidationError
from segmentation.frame import Intrinsics
from segmentation.loaders import read_intrinsics
from tests.segmentation.calibration.conftest import KINECT_DIR

ROS_KEYS = ("image_width", "image_height", "camera_name", "camera_matrix", "distortion_model",
            "distortion_coefficients", "rectification_matrix", "projection_matrix")


@pytest.fixture(scope="module")
def left_camera(left_views: BoardViews) -> CameraCalibration:
    return calibrate_camera(left_views, options=CalibrationOptions(fix_aspect_ratio=True))


def _assert_same(intr: Intrinsics, cam: CameraCalibration) -> None:
    assert (intr.width, intr.height) == cam.image_size
    assert np.allclose(intr.matrix, cam.camera_matrix, rtol=1e-12, atol=0)
    assert np.allclose(np.array(intr.distortion), cam.distortion, rtol=1e-12, atol=0)


def test_ros_and_opencv_yaml_round_trip_through_read_intrinsics(left_camera: CameraCalibration,
                                                                 tmp_path: Path) -> None:
    ros, ocv = write_camera_files(tmp_path / "left.yaml", left_camera, camera_name="narrow_stereo/left")
    assert ocv == tmp_path / "left.opencv.yaml"
    _assert_same(read_intrinsics(ros), left_camera)
    _assert_same(read_intrinsics(ocv), left_camera)


def test_ros_yaml_layout(left_camera: CameraCalibration, tmp_path: Path) -> None:
    ros, _ = write_camera_files(tmp_path / "cam.yml", left_camera, camera_name="left")
    text = ros.read_text()
    assert not text.startswith("%YAML")  # plain YAML, as ROS's camera_calibration writes
    assert [line.split(":")[0] for line in text.splitlines() if not line.startswith(" ")] == list(ROS_KEYS)
    fs = cv2.FileStorage(str(ros), cv2.FILE_STORAGE_READ)
    try:
        assert fs.getNode("camera_name").string() == "left"
        assert fs.getNode("distortion_model").string() == "plumb_bob"
        for key, shape in (("camera_matrix", (3, 3)), ("distortion_coefficients", (1, 5)),
                           ("rectification_matrix", (3, 3)), ("projection_matrix", (3, 4))):
            node = fs.getNode(key)
            assert (int(node.getNode("rows").real()), int(node.getNode("cols").real())) == shape
            assert node.getNode("data").size() == shape[0] * shape[1]
    finally:
        fs.release()


def test_rational_model_round_trip(left_views: BoardViews, tmp_path: Path) -> None:
    cam = calibrate_camera(left_views, options=CalibrationOptions(radial=6))
    ros, ocv = write_camera_files(tmp_path / "rational.yaml", cam)
    assert "distortion_model: rational_polynomial" in ros.read_text()
    _assert_same(read_intrinsics(ros), cam)
    _assert_same(read_intrinsics(ocv), cam)


def test_camera_file_needs_yaml_suffix(left_camera: CameraCalibration, tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="yaml"):
        write_camera_files(tmp_path / "cam.json", left_camera)


def test_extrinsic_round_trip_and_inverse(tmp_path: Path) -> None:
    m = np.eye(4)
    m[:3, :3] = cv2.Rodrigues(np.array([0.1, -0.2, 0.05]))[0]
    m[:3, 3] = (-0.052, 0.001, 0.002)
    path = write_extrinsic(tmp_path / "color_ir.json", Extrinsic(source="color", target="ir", matrix=m,
                                                                 metadata={"rms_px": 0.3}))
    doc = json.loads(path.read_text())
    assert doc["rms_px"] == 0.3
    assert "color_to_ir" in doc
    ext = read_extrinsic(path)
    np.testing.assert_allclose(ext.matrix, m, atol=1e-15)
    inv = read_extrinsic(path, source="ir", target="color")
    np.testing.assert_allclose(inv.matrix @ m, np.eye(4), atol=1e-12)
    assert inv.key == "ir_to_color"
    p = np.array([0.3, -0.1, 1.2, 1.0])
    np.testing.assert_allclose(inv.matrix @ (ext.matrix @ p), p, atol=1e-12)
    with pytest.raises(CalibrationError, match="accepted: a transform between depth and color"):
        read_extrinsic(path, source="depth", target="color")


def test_extrinsic_toml_and_bad_files(tmp_path: Path) -> None:
    good = tmp_path / "pose.toml"
    good.write_text("camera_to_world = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1]]\n")
    assert read_extrinsic(good).translation.tolist() == [0.0, 0.0, 0.5]
    cases = {
        "none.json": ('{"rms_px": 1}', "no SOURCE_to_TARGET key"),
        "two.json": ('{"a_to_b": [1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1], "b_to_c": [1]}', "keys"),
        "shape.json": ('{"a_to_b": [[1, 0], [0, 1]]}', "shape"),
        "scaled.json": ('{"a_to_b": [2,0,0,0,0,2,0,0,0,0,2,0,0,0,0,1]}', "not a rigid transform"),
        "broken.json": ('{"a_to_b": ', "invalid json"),
    }
    for name, (text, message) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(FormatError, match=message):
            read_extrinsic(tmp_path / name)
    with pytest.raises(FormatError, match="unreadable"):
        read_extrinsic(tmp_path / "missing.json")
    with pytest.raises(ValidationError, match="frame name"):
        Extrinsic(source="ir_depth", target="color", matrix=np.eye(4))


def test_read_corner_points(tmp_path: Path) -> None:
    pts = read_corner_points(KINECT_DIR / "0000_color_points.yaml")
    assert pts.shape == (35, 2)
    assert pts[0].tolist() == pytest.approx([898.949707, 831.405029])
    odd = tmp_path / "odd.yaml"
    odd.write_text("%YAML:1.0\npoints: [ 1., 2., 3. ]\n")
    with pytest.raises(RgbdDetectError, match="even-length"):
        read_corner_points(odd)


YAML11_FLOAT = re.compile(r"^[-+]?([0-9][0-9_]*)?\.[0-9.]*([eE][-+][0-9]+)?$")  # PyYAML's float resolver


def test_ros_yaml_numbers_are_yaml11_floats(left_camera: CameraCalibration, tmp_path: Path) -> None:
    """ROS's Python tools load camera_info with PyYAML (YAML 1.1): '1e-05' would be a string there."""
    tiny = replace(left_camera, distortion=np.array([1e-05, -2e-7, 0.0, 3.0, 1e20]))
    ros, _ = write_camera_files(tmp_path / "tiny.yaml", tiny)
    data = [v.strip() for line in ros.read_text().splitlines() if "data: [" in line
            for v in line.split("[")[1].rstrip("]").split(",")]
    assert len(data) == 9 + 5 + 9 + 12
    assert all(YAML11_FLOAT.match(v) for v in data), data
    assert read_intrinsics(ros).distortion == (1e-05, -2e-7, 0.0, 3.0, 1e20)
