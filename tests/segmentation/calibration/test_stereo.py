"""Joint calibration: OpenCV's left/right pair against stereo_intrinsics.yml, and a synthetic rig."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from segmentation.calibration import (
    Board,
    BoardViews,
    CalibrationError,
    CalibrationOptions,
    StereoCalibration,
    StereoOptions,
    calibrate_stereo,
)
from segmentation.calibration.stereo import pair_views
from tests.segmentation.calibration.conftest import OPENCV_DIR, read_opencv_matrix

STEREO_TOLERANCE = 0.01  # the issue: both focal lengths within 1% of stereo_intrinsics.yml
ROW_TOLERANCE_PX = 1.0  # the issue: rectified matching corners on the same row within 1 px
PRINCIPAL_TOLERANCE_PX = 1.0  # same-focal-length model vs the published principal points


def _published() -> tuple[np.ndarray, np.ndarray]:
    path = OPENCV_DIR / "stereo_intrinsics.yml"
    return read_opencv_matrix(path, "M1"), read_opencv_matrix(path, "M2")


def _check_focal(st: StereoCalibration) -> None:
    m1, m2 = _published()
    for cam, m in ((st.first, m1), (st.second, m2)):
        assert abs(cam.fx / m[0, 0] - 1) <= STEREO_TOLERANCE, (cam.fx, m[0, 0])
        assert abs(cam.fy / m[1, 1] - 1) <= STEREO_TOLERANCE, (cam.fy, m[1, 1])


def test_joint_calibration_default_corners(left_views: BoardViews, right_views: BoardViews) -> None:
    """Default 11-px window: focal lengths within 1%; pairs 02 and 05, whose corners that window pulls
    off, are reported misaligned; --drop-outliers removes them and the rest rectify within 1 px."""
    opts = CalibrationOptions(fix_aspect_ratio=True)
    st = calibrate_stereo(left_views, right_views, options=opts)
    _check_focal(st)  # measured 535.26 (+0.09%) and 538.67 (+0.72%) vs 534.80
    assert [st.pairs[i][0][-10:] for i in st.misaligned] == ["left02.jpg", "left05.jpg"]
    assert st.per_view_rms_px.shape == (13, 2)
    assert st.row_error_px.shape == (13,)
    dropped = calibrate_stereo(left_views, right_views, options=replace(opts, drop_outliers=True))
    _check_focal(dropped)  # measured 535.05 (+0.05%) and 538.54 (+0.70%)
    assert len(dropped.pairs) == 11
    assert [p[0][-10:] for p in dropped.dropped] == ["left02.jpg", "left05.jpg"]
    assert dropped.row_error_px.max() <= ROW_TOLERANCE_PX  # measured 0.88 px
    assert dropped.misaligned == ()


def test_joint_calibration_small_window_all_pairs(small_window_views: tuple[BoardViews, BoardViews]) -> None:
    """A 5-px window suits the 24-35 px squares: all 13 pairs rectify within 1 px, focal within 1%."""
    left, right = small_window_views
    st = calibrate_stereo(left, right, options=CalibrationOptions(fix_aspect_ratio=True))
    _check_focal(st)  # measured 533.37 (-0.27%) and 536.77 (+0.37%)
    assert len(st.pairs) == 13
    assert st.row_error_px.max() <= ROW_TOLERANCE_PX  # measured 0.65 px
    assert not st.rectification.vertical
    assert st.translation[0] < 0  # the right camera sits at +x of the left one: p_right = R p_left + T
    assert st.baseline_m == pytest.approx(0.083, abs=0.002)


def test_same_focal_length_reproduces_stereo_calib(left_views: BoardViews, right_views: BoardViews) -> None:
    """OpenCV's stereo_calib sample forces one focal length; so modelled, the principal points match too."""
    m1, m2 = _published()
    st = calibrate_stereo(left_views, right_views, options=CalibrationOptions(fix_aspect_ratio=True),
                          stereo=StereoOptions(same_focal_length=True))
    _check_focal(st)  # measured 534.55 (-0.05%)
    assert st.first.fx == pytest.approx(st.second.fx)
    for cam, m in ((st.first, m1), (st.second, m2)):
        assert abs(cam.cx - m[0, 2]) <= PRINCIPAL_TOLERANCE_PX
        assert abs(cam.cy - m[1, 2]) <= PRINCIPAL_TOLERANCE_PX


def _synthetic_rig(*, n: int = 8, flip_second: bool = False) -> tuple[BoardViews, BoardViews, np.ndarray,
                                                                        np.ndarray]:
    board = Board(cols=8, rows=5, square_m=0.03)
    k = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    dist = np.array([-0.1, 0.02, 0, 0, 0])
    k2 = np.array([[365.0, 0, 256], [0, 365.0, 212], [0, 0, 1]])  # a 512x424 second camera, as a Kinect's IR
    dist2 = np.array([0.1, -0.3, 0, 0, 0.1])
    r_rig = cv2.Rodrigues(np.array([0.01, -0.05, 0.02]))[0]
    t_rig = np.array([-0.1, 0.005, 0.01])
    rng = np.random.default_rng(3)
    obj = board.object_points().astype(np.float64) - np.array([0.105, 0.06, 0.0])
    c1, c2 = [], []
    for _ in range(n):
        rvec = rng.uniform(-0.4, 0.4, 3)
        tvec = np.array([0.05 + rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04), rng.uniform(0.5, 0.8)])
        p1 = cv2.projectPoints(obj, rvec, tvec, k, dist)[0].reshape(-1, 2)
        r2 = r_rig @ cv2.Rodrigues(rvec)[0]
        p2 = cv2.projectPoints(obj, cv2.Rodrigues(r2)[0], r_rig @ tvec + t_rig, k2, dist2)[0].reshape(-1, 2)
        c1.append(p1)
        c2.append(p2[::-1] if flip_second else p2)
    a = BoardViews.from_corners(c1, board=board, image_size=(640, 480))
    b = BoardViews.from_corners(c2, board=board, image_size=(512, 424))
    return a, b, r_rig, t_rig


@pytest.mark.parametrize("flip_second", [False, True])
def test_synthetic_rig_recovers_extrinsic(flip_second: bool) -> None:
    """Noise-free projections: R, T come back; a board numbered backwards in one camera is re-paired."""
    a, b, r_rig, t_rig = _synthetic_rig(flip_second=flip_second)
    st = calibrate_stereo(a, b, frames=("color", "ir"))
    assert st.rms_px < 1e-3
    assert st.second.fx == pytest.approx(365.0, abs=0.01)
    assert st.second.image_size == (512, 424)
    np.testing.assert_allclose(st.rotation, r_rig, atol=1e-5)
    np.testing.assert_allclose(st.translation, t_rig, atol=1e-5)
    assert st.first_to_second.shape == (4, 4)
    assert st.summary()["color_to_ir"][0][3] == pytest.approx(t_rig[0], abs=1e-5)


def test_pair_views_keeps_common_positions() -> None:
    a, b, _, _ = _synthetic_rig(n=6)
    b_missing = b.select([0, 2, 3, 5])
    pa, pb = pair_views(a, b_missing)
    assert pa.indices.tolist() == pb.indices.tolist() == [0, 2, 3, 5]


def test_too_few_pairs_is_an_error() -> None:
    """Each camera has 6 views, but only 3 positions are shared (the second list starts 3 later)."""
    a, b, _, _ = _synthetic_rig(n=6)
    shifted = replace(b, indices=np.arange(3, 9, dtype=np.int64))
    with pytest.raises(CalibrationError, match=r"stereo pairs: got 3 image pairs.*accepted: at least 5"):
        calibrate_stereo(a, shifted)
