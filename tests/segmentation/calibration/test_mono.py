"""One camera against published results: OpenCV's left camera, iai_kinect2's Kinect v2 color camera."""

from __future__ import annotations

import numpy as np
import pytest

from segmentation.calibration import (
    BoardViews,
    CalibrationOptions,
    board_pose,
    calibrate_camera,
    find_corners,
    find_outliers,
    load_gray,
    read_corner_points,
)
from segmentation.core.errors import ValidationError
from segmentation.loaders import read_intrinsics
from tests.segmentation.calibration.conftest import (
    KINECT_BOARD,
    KINECT_DIR,
    KINECT_SIZE,
    OPENCV_DIR,
    read_opencv_matrix,
)

MONO_TOLERANCE = 0.005  # the issue: within 0.5% of OpenCV's published focal length and principal point
MONO_RMS_MAX_PX = 0.45
KINECT_TOLERANCE = 0.01  # the issue: within 1% of the published iai_kinect2 color intrinsics
KINECT_VIEWS = 12


def _relative(values: np.ndarray, published: np.ndarray) -> np.ndarray:
    return np.asarray(np.abs(values / published - 1.0))


def test_left_camera_matches_opencv_published(left_views: BoardViews) -> None:
    k_pub = read_opencv_matrix(OPENCV_DIR / "left_intrinsics.yml", "camera_matrix")
    cam = calibrate_camera(left_views, options=CalibrationOptions(fix_aspect_ratio=True))  # published flags=2
    assert len(cam.names) == 13
    assert cam.fx == cam.fy
    ours = np.array([cam.fx, cam.fy, cam.cx, cam.cy])
    published = np.array([k_pub[0, 0], k_pub[1, 1], k_pub[0, 2], k_pub[1, 2]])
    assert _relative(ours, published).max() <= MONO_TOLERANCE, (ours, published)
    assert cam.rms_px <= MONO_RMS_MAX_PX
    # measured: fx=fy=536.10 (+0.03%), c=(342.37, 235.59), RMS 0.408
    assert cam.per_view_rms_px.shape == (13,)
    assert cam.rotations.shape == cam.translations.shape == (13, 3)


def test_left_camera_default_model_also_within_tolerance(left_views: BoardViews) -> None:
    k_pub = read_opencv_matrix(OPENCV_DIR / "left_intrinsics.yml", "camera_matrix")
    cam = calibrate_camera(left_views)
    ours = np.array([cam.fx, cam.fy, cam.cx, cam.cy])
    published = np.array([k_pub[0, 0], k_pub[1, 1], k_pub[0, 2], k_pub[1, 2]])
    assert _relative(ours, published).max() <= MONO_TOLERANCE
    assert cam.rms_px <= MONO_RMS_MAX_PX


def test_outlier_view_reported_and_dropped(left_views: BoardViews) -> None:
    cam = calibrate_camera(left_views, options=CalibrationOptions(fix_aspect_ratio=True))
    worst = int(np.argmax(cam.per_view_rms_px))
    assert cam.names[worst].endswith("left02.jpg")  # OpenCV's published per-view error is worst there too
    assert cam.outliers == (worst,)
    opts = CalibrationOptions(fix_aspect_ratio=True, drop_outliers=True)
    dropped = calibrate_camera(left_views, options=opts)
    assert len(dropped.names) == 12
    assert dropped.dropped == (cam.names[worst],)
    assert dropped.rms_px < 0.6 * cam.rms_px
    assert dropped.outliers == ()


def test_find_outliers_rule() -> None:
    errs = np.array([0.2, 0.21, 0.19, 0.9, 0.22])
    idx, threshold = find_outliers(errs, factor=3.0, floor_px=0.25)
    assert idx == (3,)
    assert threshold == pytest.approx(0.63)
    assert find_outliers(np.array([0.01, 0.01, 0.2]), factor=3.0, floor_px=0.25)[0] == ()  # under the floor


def test_options_are_validated() -> None:
    with pytest.raises(ValidationError, match="radial"):
        CalibrationOptions(radial=4)
    with pytest.raises(ValidationError, match="outlier_factor"):
        CalibrationOptions(outlier_factor=1.0)


def test_rational_model_gives_eight_coefficients(left_views: BoardViews) -> None:
    cam = calibrate_camera(left_views, options=CalibrationOptions(radial=6))
    assert cam.distortion.shape == (8,)
    two = calibrate_camera(left_views, options=CalibrationOptions(radial=2))
    assert two.distortion.shape == (5,)
    assert two.distortion[4] == 0.0


def _kinect_points() -> BoardViews:
    corners = [read_corner_points(KINECT_DIR / f"{i:04d}_color_points.yaml") for i in range(KINECT_VIEWS)]
    return BoardViews.from_corners(corners, board=KINECT_BOARD, image_size=KINECT_SIZE)


def test_kinect_color_matches_iai_kinect2_from_its_corners() -> None:
    published = read_intrinsics(KINECT_DIR / "calib_color.yaml", width=KINECT_SIZE[0], height=KINECT_SIZE[1])
    cam = calibrate_camera(_kinect_points())
    ours = np.array([cam.fx, cam.fy, cam.cx, cam.cy])
    pub = np.array([published.fx, published.fy, published.cx, published.cy])
    assert _relative(ours, pub).max() <= KINECT_TOLERANCE, (ours, pub)
    # measured: 1052.81 1058.72 930.07 518.17 (all within 0.08%); RMS 3.5 px from the far views
    assert cam.image_size == KINECT_SIZE


def _same_corners(a: np.ndarray, b: np.ndarray) -> float:
    return float(min(np.abs(a - b).max(), np.abs(a - b[::-1]).max()))


def test_kinect_image_path_reproduces_iai_corners_on_a_near_view() -> None:
    """0002: corners 25 px apart, so the 11-px window is used and our corners equal iai_kinect2's
    (to 0.005 px: the file was written by an older OpenCV)."""
    gray = load_gray(KINECT_DIR / "0002_color.png")
    hit = find_corners(gray, KINECT_BOARD)
    assert hit is not None
    corners, window = hit
    assert window == 11
    assert _same_corners(corners, read_corner_points(KINECT_DIR / "0002_color_points.yaml")) < 0.01


def test_kinect_far_view_window_cap_beats_iai_corners() -> None:
    """0005: corners 10 px apart; iai_kinect2's 11-px window pulls its corners off by pixels."""
    intr = read_intrinsics(KINECT_DIR / "calib_color.yaml", width=KINECT_SIZE[0], height=KINECT_SIZE[1])
    hit = find_corners(load_gray(KINECT_DIR / "0005_color.png"), KINECT_BOARD)
    assert hit is not None
    corners, window = hit
    assert window < 11
    iai = read_corner_points(KINECT_DIR / "0005_color_points.yaml")
    ours_rms = board_pose(corners, intr, KINECT_BOARD).rms_px
    iai_rms = board_pose(iai, intr, KINECT_BOARD).rms_px
    assert ours_rms < 0.2 < 3.0 < iai_rms  # measured 0.06 px and 6.2 px
