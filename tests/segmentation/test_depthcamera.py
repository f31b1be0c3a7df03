"""Unregistered color + depth pairs registered on loading (segmentation.depthcamera)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from segmentation.calibration.camera_io import Extrinsic, write_extrinsic
from segmentation.core.errors import ValidationError
from segmentation.depthcamera import DepthCamera, load_unregistered_frame, read_depth_camera
from segmentation.frame import Intrinsics
from segmentation.loaders import load_frame, read_intrinsics
from segmentation.registration import edge_alignment
from tests.conftest import DATA

O3D = DATA / "open3d_rgbd"
NYU_PAIR = (O3D / "NYU_color.ppm", O3D / "NYU_depth.pgm")


def nyu_camera() -> DepthCamera:
    return read_depth_camera(O3D / "nyu_depth_intrinsics.json", O3D / "nyu_depth_to_color.json")


def test_nyu_raw_depth_lines_up_with_color_once_registered() -> None:
    color_k = read_intrinsics(O3D / "nyu_color_intrinsics.json")
    raw = load_frame(*NYU_PAIR, unit="nyu", intrinsics=color_k)
    reg = load_unregistered_frame(*NYU_PAIR, unit="nyu", intrinsics=color_k, depth_camera=nyu_camera())
    before = edge_alignment(raw.depth, raw.bgr())
    after = edge_alignment(reg.depth, reg.bgr())
    # measured: 0.39 -> 0.68 of the depth edges within 2 px of a color edge, 4.9 -> 2.4 px chamfer
    assert after.score > before.score + 0.2
    assert after.chamfer_px < 0.6 * before.chamfer_px
    assert 0.7 < np.isfinite(reg.depth).mean() < 0.9  # the shadows beside near objects have none
    assert reg.intrinsics == color_k and reg.depth.shape == (480, 640)


def _small_pair(tmp_path: Path) -> tuple[Path, Path, Intrinsics]:
    color = np.full((60, 80, 3), 128, np.uint8)
    depth = np.full((60, 80), 1500, np.uint16)
    depth[20:40, 30:50] = 1000
    cv2.imwrite(str(tmp_path / "c.png"), color)
    cv2.imwrite(str(tmp_path / "d.png"), depth)
    return tmp_path / "c.png", tmp_path / "d.png", Intrinsics(70.0, 70.0, 39.5, 29.5, 80, 60)


def test_the_identity_camera_gives_the_registered_frame(tmp_path: Path) -> None:
    c, d, k = _small_pair(tmp_path)
    same = load_unregistered_frame(c, d, unit="mm", intrinsics=k,
                                   depth_camera=DepthCamera(intrinsics=k, depth_to_color=np.eye(4)))
    plain = load_frame(c, d, unit="mm", intrinsics=k)
    np.testing.assert_allclose(same.depth, plain.depth, atol=1e-6)


def test_a_shifted_depth_camera_moves_the_box(tmp_path: Path) -> None:
    c, d, k = _small_pair(tmp_path)
    t = np.eye(4)
    t[0, 3] = 0.1  # the color camera sees the scene 10 cm to the left: the box moves right by f*x/z
    reg = load_unregistered_frame(c, d, unit="mm", intrinsics=k,
                                  depth_camera=DepthCamera(intrinsics=k, depth_to_color=t))
    cols = np.flatnonzero((np.nan_to_num(reg.depth, nan=9.0) < 1.1).any(axis=0))
    assert cols.min() == 30 + 7  # 70 px * 0.1 m / 1.0 m


def test_the_inverse_key_is_read_as_its_inverse(tmp_path: Path) -> None:
    m = nyu_camera().depth_to_color
    inverse = np.asarray(np.linalg.inv(m), np.float64)
    write_extrinsic(tmp_path / "x.json", Extrinsic(source="color", target="depth", matrix=inverse))
    back = read_depth_camera(O3D / "nyu_depth_intrinsics.json", tmp_path / "x.json")
    np.testing.assert_allclose(back.depth_to_color, m, atol=1e-12)


def test_a_depth_image_of_another_size_is_refused(tmp_path: Path) -> None:
    c, d, k = _small_pair(tmp_path)
    big = Intrinsics(70.0, 70.0, 39.5, 29.5, 160, 120)
    with pytest.raises(ValidationError, match=r"depth file .*d\.png: got size 80x60; accepted: "
                                              r"the depth camera's size 160x120"):
        load_unregistered_frame(c, d, unit="mm", intrinsics=k,
                                depth_camera=DepthCamera(intrinsics=big, depth_to_color=np.eye(4)))


def test_a_bad_transform_is_refused() -> None:
    k = Intrinsics(70.0, 70.0, 39.5, 29.5, 80, 60)
    with pytest.raises(ValidationError, match="depth_to_color"):
        DepthCamera(intrinsics=k, depth_to_color=np.eye(3))
    with pytest.raises(ValidationError, match="depth_camera.intrinsics: got dict"):
        DepthCamera(intrinsics=json.loads("{}"), depth_to_color=np.eye(4))


def test_a_transform_in_millimetres_is_warned_of(caplog: pytest.LogCaptureFixture) -> None:
    color_k = read_intrinsics(O3D / "nyu_color_intrinsics.json")
    right = nyu_camera()
    mm = right.depth_to_color.copy()
    mm[:3, 3] *= 1000  # millimetres where metres belong: the depth lands beside the image
    with caplog.at_level("WARNING", logger="segmentation.depthcamera"):
        load_unregistered_frame(*NYU_PAIR, unit="nyu", intrinsics=color_k, depth_camera=right)
        assert not caplog.records
        load_unregistered_frame(*NYU_PAIR, unit="nyu", intrinsics=color_k,
                                depth_camera=DepthCamera(intrinsics=right.intrinsics, depth_to_color=mm))
    (rec,) = caplog.records
    message = rec.getMessage()
    assert "the registered depth covers 0% of the color image, the raw depth had 93% valid" in message
