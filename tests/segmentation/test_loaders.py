"""Loaders on real files from tests/data (properties from each set's SOURCES.md)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from segmentation.core.errors import FormatError, ValidationError
from segmentation.frame import DepthUnit, Frame, Intrinsics
from segmentation.loaders import (
    DepthFileEncoding,
    load_frame,
    read_color,
    read_depth,
    read_intrinsics,
)

DATA = Path(__file__).resolve().parents[1] / "data"
O3D = DATA / "open3d_rgbd"
CH7 = DATA / "slambook_rgbd" / "ch7"
JOIN = DATA / "slambook_rgbd" / "joinMap"
RTAB = DATA / "rtabmap_rgbd"
SHAPE = (480, 640)
TUM_FR2 = Intrinsics(520.9, 521.0, 325.1, 249.7, 640, 480)

ROS_CAMERA_INFO = """\
image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [613.204, 0.0, 319.939, 0.0, 613.419, 239.183, 0.0, 0.0, 1.0]
distortion_model: {model}
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.1, -0.25, 0.001, 0.002, 0.05]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [613.204, 0.0, 319.939, 0.0, 0.0, 613.419, 239.183, 0.0, 0.0, 0.0, 1.0, 0.0]
"""


def _imread_raw(path: Path) -> np.ndarray:
    """The samples as cv2 decodes them (independent of the loaders under test)."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None
    return np.asarray(img)


def _stats(depth: np.ndarray) -> tuple[float, float]:
    """(valid fraction, median of valid) of a metres image."""
    valid = np.isfinite(depth)
    return float(valid.mean()), float(np.median(depth[valid]))


def _check_metres(depth: np.ndarray) -> None:
    assert depth.shape == SHAPE
    assert depth.dtype == np.float32
    finite = depth[np.isfinite(depth)]
    assert (finite > 0).all()  # "no reading" is NaN, never 0


# ---------------------------------------------------------------- depth, every encoding


def test_tum_depth_is_value_over_5000() -> None:
    d = read_depth(O3D / "TUM_depth.png", "tum")
    _check_metres(d)
    valid, median = _stats(d)
    assert 0.79 < valid < 0.83  # 81% valid
    assert median == pytest.approx(2.42, abs=0.01)
    raw = _imread_raw(O3D / "TUM_depth.png")
    assert np.array_equal(np.isnan(d), raw == 0)


def test_nyu_depth_is_byteswapped_kinect_disparity() -> None:
    d = read_depth(O3D / "NYU_depth.pgm", DepthFileEncoding.NYU)
    _check_metres(d)
    valid, median = _stats(d)
    assert 0.06 < 1.0 - valid < 0.085  # 2047 = invalid, about 7%
    assert 1.0 < median < 6.0
    assert np.nanmin(d) > 0.5
    assert np.nanmax(d) < 10.0  # Kinect v1 range; an un-swapped read gives nonsense
    swapped = _imread_raw(O3D / "NYU_depth.pgm").byteswap()
    r, c = np.argwhere(swapped == np.median(swapped))[0]
    assert d[r, c] == pytest.approx(351.3 / (1092.5 - float(swapped[r, c])), rel=1e-5)


def test_sun_depth_is_bit_rotated_mm() -> None:
    d = read_depth(O3D / "SUN_depth.png", "sun")
    _check_metres(d)
    valid, median = _stats(d)
    assert median == pytest.approx(2.72, abs=0.01)
    assert 0.5 < valid < 0.95
    assert np.nanmax(d) < 12.0  # without the rotation values reach tens of metres


def test_kinect_person_depth_mm() -> None:
    d = read_depth(O3D / "kinect_person_depth_mm.png", DepthUnit.MM)
    _check_metres(d)
    valid, median = _stats(d)
    assert median == pytest.approx(1.59, abs=0.01)
    assert 0.7 < valid < 0.95


@pytest.mark.parametrize("name", ["1_depth.png", "2_depth.png"])
def test_ch7_desk_depth_tum_scale(name: str) -> None:
    d = read_depth(CH7 / name, "tum")
    _check_metres(d)
    valid, median = _stats(d)
    assert 0.62 < valid < 0.70  # about 66% valid
    assert median == pytest.approx(1.5, abs=0.1)  # desk about 1.5 m


def test_joinmap_big_endian_pgm_mm() -> None:
    d = read_depth(JOIN / "depth" / "1.pgm", "mm")
    _check_metres(d)
    valid, median = _stats(d)
    assert 0.67 < valid < 0.74  # 68-73% valid
    assert median == pytest.approx(2.9, abs=0.1)


def test_rtabmap_depth_mm() -> None:
    d = read_depth(RTAB / "depth" / "17.png", "mm")
    _check_metres(d)
    valid, _ = _stats(d)
    assert 0.72 < valid < 0.80  # about 76% valid
    assert np.nanmin(d) > 0.9  # range about 1.09-4.9 m
    assert np.nanmax(d) < 5.0


def test_metres_npy_and_float_tiff(tmp_path: Path) -> None:
    ref = read_depth(O3D / "TUM_depth.png", "tum")
    np.save(tmp_path / "d.npy", ref)
    from_npy = read_depth(tmp_path / "d.npy", "m")
    assert np.array_equal(from_npy, ref, equal_nan=True)
    ok, buf = cv2.imencode(".tiff", np.nan_to_num(ref, nan=0.0))
    assert ok
    (tmp_path / "d.tiff").write_bytes(buf.tobytes())
    from_tiff = read_depth(tmp_path / "d.tiff", "m")
    assert np.array_equal(from_tiff, ref, equal_nan=True)  # 0 -> NaN


# ---------------------------------------------------------------- color


@pytest.mark.parametrize("name", ["TUM_color.png", "NYU_color.ppm", "SUN_color.jpg"])
def test_read_color_formats(name: str) -> None:
    img = read_color(O3D / name)
    assert img.shape == (*SHAPE, 3)
    assert img.dtype == np.uint8
    assert 30 < img.mean() < 220  # a real exposure, not blank


def test_read_color_is_bgr() -> None:
    img = read_color(RTAB / "rgb" / "17.jpg").reshape(-1, 3).astype(float)
    blue, red = img[:, 0].mean(), img[:, 2].mean()
    assert red > blue + 20  # the lab's red wall: channel 2 is red in BGR


def test_read_color_expands_grayscale(tmp_path: Path) -> None:
    gray = cv2.cvtColor(read_color(O3D / "TUM_color.png"), cv2.COLOR_BGR2GRAY)
    cv2.imwrite(str(tmp_path / "gray.png"), gray)
    img = read_color(tmp_path / "gray.png")
    assert img.shape == (*SHAPE, 3)
    assert np.array_equal(img[:, :, 0], gray)
    assert np.array_equal(img[:, :, 2], gray)


def test_read_color_drops_alpha(tmp_path: Path) -> None:
    bgr = read_color(O3D / "TUM_color.png")
    bgra = cv2.cvtColor(bgr, cv2.COLOR_BGR2BGRA)
    bgra[:, :, 3] = 128
    cv2.imwrite(str(tmp_path / "alpha.png"), bgra)
    img = read_color(tmp_path / "alpha.png")
    assert img.shape == (*SHAPE, 3)
    assert np.array_equal(img, bgr)


# ---------------------------------------------------------------- intrinsics


def test_open3d_camera_json_is_column_major() -> None:
    intr = read_intrinsics(O3D / "camera_primesense.json")
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (525.0, 525.0, 319.5, 239.5)
    assert (intr.width, intr.height) == (640, 480)


def test_open3d_row_major_matrix_rejected(tmp_path: Path) -> None:
    data = json.loads((O3D / "camera_primesense.json").read_text())
    k = np.array(data["intrinsic_matrix"]).reshape(3, 3, order="F")
    data["intrinsic_matrix"] = k.ravel().tolist()  # row-major: wrong for Open3D
    (tmp_path / "cam.json").write_text(json.dumps(data))
    with pytest.raises(ValidationError, match="camera matrix"):
        read_intrinsics(tmp_path / "cam.json")


def test_rtabmap_calib_yaml() -> None:
    intr = read_intrinsics(RTAB / "calib" / "17.yaml")
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (525.0, 525.0, 319.5, 239.5)
    assert (intr.width, intr.height) == (640, 480)
    assert intr.distortion == ()


def test_ros_camera_info_yaml(tmp_path: Path) -> None:
    (tmp_path / "cam.yaml").write_text(ROS_CAMERA_INFO.format(model="plumb_bob"))
    intr = read_intrinsics(tmp_path / "cam.yaml")
    assert intr.fx == pytest.approx(613.204)
    assert intr.fy == pytest.approx(613.419)
    assert intr.cx == pytest.approx(319.939)
    assert intr.cy == pytest.approx(239.183)
    assert intr.distortion == pytest.approx((0.1, -0.25, 0.001, 0.002, 0.05))


def test_ros_fisheye_model_rejected(tmp_path: Path) -> None:
    (tmp_path / "cam.yaml").write_text(ROS_CAMERA_INFO.format(model="equidistant"))
    with pytest.raises(ValidationError, match=r"distortion_model.*equidistant"):
        read_intrinsics(tmp_path / "cam.yaml")


def test_opencv_matrix_yaml_needs_size(tmp_path: Path) -> None:
    text = ("%YAML:1.0\ncameraMatrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
            "   data: [ 1053.26, 0., 930.76, 0., 1059.14, 518.21, 0., 0., 1. ]\n")
    (tmp_path / "calib_color.yaml").write_text(text)
    with pytest.raises(ValidationError, match="width= and height="):
        read_intrinsics(tmp_path / "calib_color.yaml")
    intr = read_intrinsics(tmp_path / "calib_color.yaml", width=1920, height=1080)
    assert (intr.fx, intr.cy, intr.width) == (1053.26, 518.21, 1920)


def test_own_json_round_trip(tmp_path: Path) -> None:
    intr = Intrinsics(520.9, 521.0, 325.1, 249.7, 640, 480, (0.2, -0.1, 0.0, 0.0, 0.01))
    (tmp_path / "intrinsics.json").write_text(json.dumps(intr.to_dict()))
    assert read_intrinsics(tmp_path / "intrinsics.json") == intr


def test_intrinsics_size_disagreement(tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="320 requested but the file says 640"):
        read_intrinsics(O3D / "camera_primesense.json", width=320)


@pytest.mark.parametrize(("name", "text", "match"), [
    ("bad.json", "{not json", "invalid JSON"),
    ("list.json", "[525, 525]", "a JSON list"),
    ("other.json", '{"focal": 525}', "keys"),
    ("bad.yaml", "camera_matrix: [1, 2\nimage_width: {", "cannot parse"),
    ("nocam.yaml", "image_width: 640\nimage_height: 480\n", "camera_matrix"),
    ("cam.txt", "525 525 319.5 239.5", "suffix"),
])
def test_bad_intrinsics_files(tmp_path: Path, name: str, text: str, match: str) -> None:
    (tmp_path / name).write_text(text)
    with pytest.raises(FormatError, match=match):
        read_intrinsics(tmp_path / name)


def test_own_json_bad_value_names_file(tmp_path: Path) -> None:
    data = {**TUM_FR2.to_dict(), "fx": -1.0}
    (tmp_path / "intrinsics.json").write_text(json.dumps(data))
    with pytest.raises(ValidationError, match=r"intrinsics\.json: intrinsics\.fx"):
        read_intrinsics(tmp_path / "intrinsics.json")


# ---------------------------------------------------------------- frames


def test_load_frame_ch7_desk() -> None:
    f = load_frame(CH7 / "1.png", CH7 / "1_depth.png", unit="tum", intrinsics=TUM_FR2,
                   timestamp_ns=5, sequence=1, source="tum-fr2")
    assert isinstance(f, Frame)
    assert f.shape == SHAPE
    assert f.intrinsics == TUM_FR2
    assert (f.timestamp_ns, f.sequence, f.source) == (5, 1, "tum-fr2")
    assert 0.62 < float(f.valid_depth().mean()) < 0.70


def test_load_frame_rtabmap_with_yaml_intrinsics() -> None:
    f = load_frame(RTAB / "rgb" / "17.jpg", RTAB / "depth" / "17.png", unit="mm",
                   intrinsics=RTAB / "calib" / "17.yaml")
    assert f.intrinsics.fx == 525.0
    assert f.depth.dtype == np.float32


def test_load_frame_joinmap() -> None:
    intr = Intrinsics(518.0, 519.0, 325.5, 253.5, 640, 480)
    f = load_frame(JOIN / "color" / "1.png", JOIN / "depth" / "1.pgm", unit="mm",
                   intrinsics=intr)
    assert float(np.nanmedian(f.depth)) == pytest.approx(2.9, abs=0.1)


# ---------------------------------------------------------------- bad input


def test_missing_file() -> None:
    with pytest.raises(FormatError, match=r"nope\.png: got no such file") as info:
        read_depth(DATA / "nope.png", "mm")
    assert isinstance(info.value.__cause__, FileNotFoundError)


def test_eight_bit_png_as_mm_depth(tmp_path: Path) -> None:
    gray = cv2.cvtColor(read_color(O3D / "TUM_color.png"), cv2.COLOR_BGR2GRAY)
    cv2.imwrite(str(tmp_path / "depth8.png"), gray)
    with pytest.raises(ValidationError, match=r"8-bit uint8 samples.*uint16.*'mm'"):
        read_depth(tmp_path / "depth8.png", "mm")


def test_color_image_as_depth() -> None:
    with pytest.raises(ValidationError, match="3-channel image"):
        read_depth(O3D / "TUM_color.png", "tum")


def test_integer_depth_as_metres() -> None:
    with pytest.raises(ValidationError, match="use unit 'mm' or 'tum'"):
        read_depth(O3D / "TUM_depth.png", "m")


def test_depth_image_as_color() -> None:
    with pytest.raises(ValidationError, match=r"16-bit uint16"):
        read_color(O3D / "TUM_depth.png")


def test_non_kinect_values_as_nyu() -> None:
    with pytest.raises(ValidationError, match="above 2047"):
        read_depth(O3D / "TUM_depth.png", "nyu")


def test_unknown_unit() -> None:
    with pytest.raises(ValidationError, match=r"depth unit: got 'cm'.*'mm'"):
        read_depth(O3D / "TUM_depth.png", "cm")


def test_not_an_image(tmp_path: Path) -> None:
    (tmp_path / "junk.png").write_bytes(b"definitely not a PNG")
    with pytest.raises(FormatError, match="not an image"):
        read_color(tmp_path / "junk.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(FormatError, match="empty file"):
        read_depth(tmp_path / "empty.png", "mm")


def test_bad_npy(tmp_path: Path) -> None:
    (tmp_path / "d.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(FormatError, match=r"d\.npy: got not a valid \.npy"):
        read_depth(tmp_path / "d.npy", "m")


def test_size_mismatch(tmp_path: Path) -> None:
    raw = _imread_raw(CH7 / "1_depth.png")
    cv2.imwrite(str(tmp_path / "small.png"), raw[::2, ::2])
    with pytest.raises(ValidationError, match=r"size 320x240.*640x480.*registered"):
        load_frame(CH7 / "1.png", tmp_path / "small.png", unit="tum", intrinsics=TUM_FR2)


def test_intrinsics_of_other_size() -> None:
    with pytest.raises(ValidationError, match="size 320x240"):
        load_frame(CH7 / "1.png", CH7 / "1_depth.png", unit="tum",
                   intrinsics=TUM_FR2.scaled(320, 240))

