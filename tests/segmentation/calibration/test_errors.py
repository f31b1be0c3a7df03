"""Bad calibration input gives clear errors: what arrived and what is accepted."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from segmentation.calibration import (
    Board,
    CalibrationError,
    calibrate_camera,
    collect_images,
    detect_board,
    load_gray,
)
from segmentation.core.errors import RgbdDetectError, ValidationError
from tests.segmentation.calibration.conftest import OPENCV_BOARD, OPENCV_DIR


def test_errors_derive_from_the_project_root() -> None:
    assert issubclass(CalibrationError, RgbdDetectError)


def test_no_images(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="no image arguments"):
        collect_images([])
    with pytest.raises(CalibrationError, match=r"images '.*nothing\*\.png': got no such file.*accepted"):
        collect_images([str(tmp_path / "nothing*.png")])
    (tmp_path / "notes.txt").write_text("no images here")
    with pytest.raises(CalibrationError, match="no image files in the folder"):
        collect_images([tmp_path])
    with pytest.raises(CalibrationError, match="an empty list"):
        detect_board([], OPENCV_BOARD)


def test_folder_and_glob_inputs(tmp_path: Path) -> None:
    for name in ("left01.jpg", "left03.jpg"):
        shutil.copy(OPENCV_DIR / name, tmp_path / name)
    (tmp_path / "readme.txt").write_text("skipped")
    assert [p.name for p in collect_images([tmp_path])] == ["left01.jpg", "left03.jpg"]
    both = collect_images([str(tmp_path / "left03.jpg"), str(tmp_path / "*.jpg")])
    assert [p.name for p in both] == ["left03.jpg", "left01.jpg"]  # given order, no duplicates


def test_unreadable_image(tmp_path: Path) -> None:
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"\x89PNG but not really")
    with pytest.raises(CalibrationError, match=r"image .*broken\.png: got 19 bytes OpenCV cannot decode"):
        detect_board([bad], OPENCV_BOARD)
    with pytest.raises(CalibrationError, match="unreadable file"):
        load_gray(tmp_path / "missing.png")


def test_board_not_found(tmp_path: Path) -> None:
    paths = []
    for i in range(2):
        paths.append(tmp_path / f"blank{i}.png")
        cv2.imwrite(str(paths[-1]), np.full((120, 160), 200, np.uint8))
    with pytest.raises(CalibrationError, match=r"9x6 board: got not found in any of the 2 images.*inner"):
        detect_board(paths, OPENCV_BOARD)


def test_wrong_board_counts_is_board_not_found() -> None:
    with pytest.raises(CalibrationError, match="10x7 board: got not found"):
        detect_board([OPENCV_DIR / "left01.jpg"], Board(cols=10, rows=7, square_m=0.025))


def test_too_few_views(tmp_path: Path) -> None:
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 200, np.uint8))
    views = detect_board([OPENCV_DIR / "left01.jpg", OPENCV_DIR / "left03.jpg", blank], OPENCV_BOARD)
    assert views.missing == (str(blank),)
    with pytest.raises(CalibrationError, match=r"usable board views: got 2 views \(board found in 2 of 3 "
                       r"images, not found in 1\); accepted: at least 5 views"):
        calibrate_camera(views)


def test_inconsistent_image_sizes(tmp_path: Path) -> None:
    small = tmp_path / "small.png"
    gray = load_gray(OPENCV_DIR / "left01.jpg")
    cv2.imwrite(str(small), cv2.resize(gray, (320, 240)))
    with pytest.raises(CalibrationError, match=r"image sizes: got 640x480 \(2 images.*\) and 320x240 "
                       r"\(1 image, e\.g\. .*small\.png\); accepted: images of one size"):
        detect_board([OPENCV_DIR / "left01.jpg", OPENCV_DIR / "left03.jpg", small], OPENCV_BOARD)


def test_board_spec_errors() -> None:
    with pytest.raises(ValidationError, match=r"board: got '9by6'; accepted: COLSxROWS"):
        Board.parse("9by6", square_m=0.025)
    with pytest.raises(ValidationError, match="board.rows"):
        Board.parse("9x2", square_m=0.025)
    with pytest.raises(ValidationError, match="square_m"):
        Board.parse("9x6", square_m=0.0)
    with pytest.raises(ValidationError, match="subpix_window"):
        detect_board([OPENCV_DIR / "left01.jpg"], OPENCV_BOARD, subpix_window=0)


def test_sixteen_bit_and_color_images_load_as_gray(tmp_path: Path) -> None:
    gray = load_gray(OPENCV_DIR / "left01.jpg")
    cv2.imwrite(str(tmp_path / "ir.png"), gray.astype(np.uint16) * 200)
    cv2.imwrite(str(tmp_path / "color.png"), cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR))
    views = detect_board([tmp_path / "ir.png", tmp_path / "color.png"], OPENCV_BOARD)
    assert len(views) == 2
    assert np.abs(views.corners[0] - views.corners[1]).max() < 0.1
