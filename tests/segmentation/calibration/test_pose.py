"""Camera pose from one view of a board on the table: world = board frame, z up."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from segmentation.calibration import (
    Board,
    BoardViews,
    CalibrationError,
    CalibrationOptions,
    Origin,
    board_pose,
    calibrate_camera,
    pose_from_image,
    read_extrinsic,
    write_extrinsic,
)
from segmentation.frame import Intrinsics
from tests.segmentation.calibration.conftest import OPENCV_BOARD, OPENCV_DIR

K = Intrinsics(fx=600.0, fy=600.0, cx=320.0, cy=240.0, width=640, height=480,
               distortion=(-0.1, 0.02, 0, 0, 0))
BOARD = Board(cols=7, rows=5, square_m=0.04)


def _look_at(eye: np.ndarray, target: np.ndarray, down: np.ndarray) -> np.ndarray:
    """Camera-to-board 4x4 of a camera at ``eye`` looking at ``target`` (image y along ``down``)."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(down, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, :3] = np.column_stack([x, y, z])
    m[:3, 3] = eye
    return m


def _project(camera_to_board: np.ndarray) -> np.ndarray:
    b2c = np.linalg.inv(camera_to_board)
    rvec = cv2.Rodrigues(b2c[:3, :3])[0]
    return cv2.projectPoints(BOARD.object_points().astype(np.float64), rvec, b2c[:3, 3], K.matrix,
                             np.array(K.distortion))[0].reshape(-1, 2)


def test_pose_of_a_camera_above_the_table() -> None:
    centre = np.array([0.12, 0.08, 0.0])
    # the board's own z points into the table, away from the camera
    c2b = _look_at(np.array([0.2, 0.3, -0.6]), centre, np.array([0.0, 1.0, 0.0]))
    pose = board_pose(_project(c2b), K, BOARD)
    assert pose.rms_px < 1e-6
    assert pose.camera_position_m[2] == pytest.approx(0.6, abs=1e-6)  # z up: the camera 0.6 m above the board
    world = (pose.camera_to_world @ np.linalg.inv(c2b))  # board frame -> world frame
    pts = np.c_[BOARD.object_points(), np.ones(BOARD.corner_count)] @ world.T
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=1e-6)  # the board is the z = 0 plane
    assert pts[:, :2].min() > -1e-6  # ... at x, y >= 0
    assert np.linalg.det(pose.camera_to_world[:3, :3]) == pytest.approx(1.0)
    np.testing.assert_allclose(pose.world_to_camera @ pose.camera_to_world, np.eye(4), atol=1e-9)


def test_centre_origin() -> None:
    c2b = _look_at(np.array([0.12, 0.08, -0.5]), np.array([0.12, 0.08, 0.0]), np.array([0.0, 1.0, 0.0]))
    pose = board_pose(_project(c2b), K, BOARD, origin=Origin.CENTER)
    np.testing.assert_allclose(pose.camera_position_m, [0.0, 0.0, 0.5], atol=1e-6)  # right above the centre


def test_camera_already_on_the_board_z_side() -> None:
    c2b = _look_at(np.array([0.1, 0.05, 0.5]), np.array([0.12, 0.08, 0.0]), np.array([0.0, 1.0, 0.0]))
    pose = board_pose(_project(c2b), K, BOARD)
    np.testing.assert_allclose(pose.camera_to_world, c2b, atol=1e-6)  # the board's own frame is kept


def test_real_view_agrees_with_calibration_extrinsics(left_views: BoardViews, tmp_path: Path) -> None:
    cam = calibrate_camera(left_views, options=CalibrationOptions(fix_aspect_ratio=True))
    pose = pose_from_image(OPENCV_DIR / "left01.jpg", cam.intrinsics(), OPENCV_BOARD)
    b2c = np.eye(4)
    b2c[:3, :3] = cv2.Rodrigues(cam.rotations[0])[0]
    b2c[:3, 3] = cam.translations[0]
    distance = np.linalg.norm(np.linalg.inv(b2c)[:3, 3])
    assert np.linalg.norm(pose.camera_position_m) == pytest.approx(distance, abs=1e-3)
    assert pose.camera_position_m[2] > 0
    assert pose.rms_px < 0.3  # measured 0.19 px
    path = write_extrinsic(tmp_path / "pose.json", pose.extrinsic())
    doc = json.loads(path.read_text())
    assert np.array(doc["camera_to_world"]).shape == (4, 4)  # the tracker's extrinsic_file key
    back = read_extrinsic(path)
    assert (back.source, back.target) == ("camera", "world")
    np.testing.assert_allclose(back.matrix, pose.camera_to_world, atol=1e-12)


def test_pose_input_errors(tmp_path: Path) -> None:
    small = Intrinsics(fx=300.0, fy=300.0, cx=160.0, cy=120.0, width=320, height=240)
    with pytest.raises(CalibrationError, match=r"size 640x480; accepted: the intrinsics' image size 320x240"):
        pose_from_image(OPENCV_DIR / "left01.jpg", small, OPENCV_BOARD)
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((240, 320), 128, np.uint8))
    with pytest.raises(CalibrationError, match="9x6 board: got not found"):
        pose_from_image(blank, small, OPENCV_BOARD)
    with pytest.raises(CalibrationError, match="board corners: got 10 points"):
        board_pose(np.zeros((10, 2)), small, OPENCV_BOARD)
