"""Shared calibration fixtures: the real board images copied into tests/data/calibration (see SOURCES.md)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from segmentation.calibration import Board, BoardViews, collect_images, detect_board

DATA = Path(__file__).resolve().parents[2] / "data" / "calibration"
OPENCV_DIR = DATA / "opencv_stereo_checkerboard"
KINECT_DIR = DATA / "kinect2_checkerboard_calib"
OPENCV_BOARD = Board(cols=9, rows=6, square_m=0.025)
KINECT_BOARD = Board(cols=5, rows=7, square_m=0.03)  # square not recorded; 0.03 is iai_kinect2's default
KINECT_SIZE = (1920, 1080)
SMALL_WINDOW = 5  # cornerSubPix half-window that suits the 24-35 px squares of the OpenCV set


def read_opencv_matrix(path: Path, key: str) -> np.ndarray:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        return np.asarray(fs.getNode(key).mat(), dtype=np.float64)
    finally:
        fs.release()


@pytest.fixture(scope="session")
def left_views() -> BoardViews:
    return detect_board(collect_images([OPENCV_DIR / "left*.jpg"]), OPENCV_BOARD)


@pytest.fixture(scope="session")
def right_views() -> BoardViews:
    return detect_board(collect_images([OPENCV_DIR / "right*.jpg"]), OPENCV_BOARD)


@pytest.fixture(scope="session")
def small_window_views() -> tuple[BoardViews, BoardViews]:
    left, right = (detect_board(collect_images([OPENCV_DIR / f"{side}*.jpg"]), OPENCV_BOARD,
                                subpix_window=SMALL_WINDOW) for side in ("left", "right"))
    return left, right
