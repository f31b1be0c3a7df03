"""Calibration report images drawn with OpenCV (no matplotlib at run time).

- :func:`error_chart`: reprojection RMS per view as bars (one bar per camera and view), outliers
  in red, the outlier threshold dashed and the overall RMS as a line.
- :func:`undistort_preview`: a view and its undistorted image side by side, corners marked.
- :func:`rectified_preview`: a stereo pair rectified side by side with guide rows, on which
  matching features must lie.
- :func:`pose_preview`: the world axes of a board pose drawn into its image (x red, y green, z blue).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.annotate import encode_png
from segmentation.calibration.errors import CalibrationError
from segmentation.calibration.mono import CameraCalibration
from segmentation.calibration.pose import BoardPose
from segmentation.calibration.stereo import StereoCalibration
from segmentation.core.settings import atomic_write_bytes
from segmentation.frame import Intrinsics

__all__ = ["error_chart", "pose_preview", "rectified_preview", "undistort_preview", "write_png"]

CHART_HEIGHT = 360
CHART_MIN_WIDTH = 640
MARGIN_LEFT, MARGIN_RIGHT, MARGIN_TOP, MARGIN_BOTTOM = 64, 20, 44, 46
BAR_GROUP_PX = 36  # horizontal room per view
Y_TICKS = 5
HEADROOM = 1.15  # the y axis runs to this times the largest value drawn
FONT = cv2.FONT_HERSHEY_SIMPLEX
WHITE, BLACK, GREY, RED = (255, 255, 255), (0, 0, 0), (150, 150, 150), (40, 40, 220)
SERIES_COLORS = ((190, 120, 40), (60, 160, 60))  # BGR of camera 1 and camera 2 bars
DASH_PX = 8
GUIDE_ROW_STEP_PX = 32  # rectified preview: a guide line every this many rows
MAX_LABELS = 30  # at most this many view numbers under the bars
AXIS_SQUARES = 3  # pose preview: axes this many squares long
AXIS_THICKNESS = 3
LABEL_SCALE = 0.6  # font scale of the image captions


def _dashed(img: NDArray[np.uint8], y: int, x0: int, x1: int, color: tuple[int, int, int]) -> None:
    for x in range(x0, x1, 2 * DASH_PX):
        cv2.line(img, (x, y), (min(x + DASH_PX, x1), y), color, 1, cv2.LINE_AA)


def error_chart(errors: NDArray[np.floating[Any]], *, title: str = "reprojection error per view",
                outliers: Sequence[int] = (), threshold_px: float | None = None, rms_px: float | None = None,
                series: Sequence[str] = ()) -> NDArray[np.uint8]:
    """A bar chart of (n,) or (n, cameras) per-view RMS values, as a BGR image."""
    e = np.asarray(errors, dtype=np.float64)
    e = e.reshape(-1, 1) if e.ndim == 1 else e
    n, cams = e.shape
    if n == 0:
        raise CalibrationError("error chart", "no views", "one or more per-view errors")
    width = max(CHART_MIN_WIDTH, MARGIN_LEFT + MARGIN_RIGHT + n * BAR_GROUP_PX)
    img = np.full((CHART_HEIGHT, width, 3), WHITE, dtype=np.uint8)
    x0, x1, y0, y1 = MARGIN_LEFT, width - MARGIN_RIGHT, CHART_HEIGHT - MARGIN_BOTTOM, MARGIN_TOP
    top = HEADROOM * max(float(np.nanmax(e)), threshold_px or 0.0, rms_px or 0.0, 1e-6)

    def y_of(v: float) -> int:
        return round(y0 - (y0 - y1) * v / top)

    for t in range(Y_TICKS + 1):
        v = top * t / Y_TICKS
        y = y_of(v)
        cv2.line(img, (x0, y), (x1, y), (230, 230, 230), 1)
        cv2.putText(img, f"{v:.2f}", (4, y + 4), FONT, 0.4, BLACK, 1, cv2.LINE_AA)
    group = (x1 - x0) / n
    bar = max(2, int(group * 0.8 / cams))
    bad = set(outliers)
    for i in range(n):
        gx = x0 + group * i + group * 0.1
        for c in range(cams):
            color = RED if i in bad else SERIES_COLORS[c % len(SERIES_COLORS)]
            bx = int(gx + c * bar)
            cv2.rectangle(img, (bx, y_of(float(e[i, c]))), (bx + bar - 1, y0), color, -1)
        if n <= MAX_LABELS or i % -(-n // MAX_LABELS) == 0:
            cv2.putText(img, str(i), (int(gx), y0 + 16), FONT, 0.38, BLACK, 1, cv2.LINE_AA)
    cv2.line(img, (x0, y0), (x1, y0), BLACK, 1)
    cv2.line(img, (x0, y0), (x0, y1), BLACK, 1)
    legend = []
    if rms_px is not None:
        cv2.line(img, (x0, y_of(rms_px)), (x1, y_of(rms_px)), GREY, 1, cv2.LINE_AA)
        legend.append((f"RMS {rms_px:.3f} px", GREY))
    if threshold_px is not None:
        _dashed(img, y_of(threshold_px), x0, x1, RED)
        legend.append((f"outlier > {threshold_px:.3f} px", RED))
    legend += [(name, SERIES_COLORS[c % len(SERIES_COLORS)]) for c, name in enumerate(series)]
    cv2.putText(img, title, (x0, 22), FONT, 0.55, BLACK, 1, cv2.LINE_AA)
    cv2.putText(img, "view", (x1 - 40, CHART_HEIGHT - 8), FONT, 0.4, BLACK, 1, cv2.LINE_AA)
    cv2.putText(img, "px", (4, y1 - 14), FONT, 0.4, BLACK, 1, cv2.LINE_AA)
    lx = x0 + 8
    for text, color in legend:
        cv2.rectangle(img, (lx, y1 + 4), (lx + 10, y1 + 14), color, -1)
        cv2.putText(img, text, (lx + 14, y1 + 14), FONT, 0.4, BLACK, 1, cv2.LINE_AA)
        lx += 24 + 8 * len(text)
    return img


def _label(img: NDArray[np.uint8], text: str) -> None:
    (tw, th), base = cv2.getTextSize(text, FONT, LABEL_SCALE, 1)
    cv2.rectangle(img, (0, 0), (tw + 16, th + base + 12), BLACK, -1)
    cv2.putText(img, text, (8, th + 6), FONT, LABEL_SCALE, WHITE, 1, cv2.LINE_AA)


def undistort_preview(gray: NDArray[np.uint8], calib: CameraCalibration,
                      corners: NDArray[np.floating[Any]] | None = None) -> NDArray[np.uint8]:
    """The view (corners marked) and its undistorted image (alpha 0) side by side, BGR."""
    k = np.array(calib.camera_matrix)
    d = np.array(calib.distortion)
    new_k, _ = cv2.getOptimalNewCameraMatrix(k, d, calib.image_size, 0.0)
    undist = cv2.undistort(gray, k, d, None, new_k)
    left = np.asarray(cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    right = np.asarray(cv2.cvtColor(undist, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    if corners is not None:
        pts = np.asarray(corners, dtype=np.float64).reshape(-1, 1, 2)
        for x, y in pts.reshape(-1, 2):
            cv2.circle(left, (round(float(x)), round(float(y))), 3, RED, -1, cv2.LINE_AA)
        moved = cv2.undistortPoints(pts, k, d, P=new_k).reshape(-1, 2)
        for x, y in moved:
            cv2.circle(right, (round(float(x)), round(float(y))), 3, RED, -1, cv2.LINE_AA)
    _label(left, "original")
    _label(right, "undistorted")
    return np.hstack([left, right])


def rectified_preview(gray1: NDArray[np.uint8], gray2: NDArray[np.uint8],
                      stereo: StereoCalibration) -> NDArray[np.uint8]:
    """Both images rectified side by side (stacked for a vertical pair) with guide lines, BGR."""
    rect = stereo.rectification
    out = []
    views = ((gray1, stereo.first, rect.r1, rect.p1), (gray2, stereo.second, rect.r2, rect.p2))
    size = stereo.first.image_size  # both rectified images share the first camera's image plane
    for gray, cam, r, p in views:
        mx, my = cv2.initUndistortRectifyMap(np.array(cam.camera_matrix), np.array(cam.distortion),
                                             np.array(r), np.array(p), size, cv2.CV_32FC1)
        out.append(cv2.cvtColor(cv2.remap(gray, mx, my, cv2.INTER_LINEAR), cv2.COLOR_GRAY2BGR))
    pair = np.vstack(out) if rect.vertical else np.hstack(out)
    if rect.vertical:
        for x in range(0, pair.shape[1], GUIDE_ROW_STEP_PX):
            cv2.line(pair, (x, 0), (x, pair.shape[0] - 1), SERIES_COLORS[1], 1)
    else:
        for y in range(0, pair.shape[0], GUIDE_ROW_STEP_PX):
            cv2.line(pair, (0, y), (pair.shape[1] - 1, y), SERIES_COLORS[1], 1)
    return np.asarray(pair, dtype=np.uint8)


def pose_preview(gray: NDArray[np.uint8], pose: BoardPose, intrinsics: Intrinsics) -> NDArray[np.uint8]:
    """The image with the world frame's axes drawn at its origin (x red, y green, z blue), BGR."""
    img = np.asarray(cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    w2c = pose.world_to_camera
    rvec = cv2.Rodrigues(np.ascontiguousarray(w2c[:3, :3]))[0]
    length = AXIS_SQUARES * pose.board.square_m
    cv2.drawFrameAxes(img, intrinsics.matrix, np.asarray(intrinsics.distortion, dtype=np.float64), rvec,
                      np.ascontiguousarray(w2c[:3, 3]), length, AXIS_THICKNESS)
    _label(img, f"camera at {pose.camera_position_m[2]:.3f} m above the board, RMS {pose.rms_px:.2f} px")
    return img


def write_png(path: str | Path, image: NDArray[np.uint8]) -> Path:
    """Write ``image`` as PNG (the folder is created)."""
    p = Path(path)
    if (png := encode_png(image)) is None:
        raise CalibrationError(f"plot {p}", "an image OpenCV cannot encode", "an 8-bit BGR image")
    atomic_write_bytes(p, png)
    return p
