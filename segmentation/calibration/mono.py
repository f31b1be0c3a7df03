"""Single-camera calibration (``cv2.calibrateCamera``) with per-view errors and outlier views.

A view is an *outlier* when its reprojection RMS exceeds ``outlier_factor`` times the median
per-view RMS (and ``outlier_floor_px``): a view whose corners were found wrongly, or a board
that moved or bent.  Outliers are always reported; with ``drop_outliers`` they are removed and
the camera is calibrated again once (views flagged by the second fit are reported, not dropped).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.calibration.corners import Board, BoardViews
from segmentation.calibration.errors import CalibrationError
from segmentation.core.errors import ValidationError
from segmentation.frame import Intrinsics

__all__ = [
    "DEFAULT_MIN_VIEWS",
    "CalibrationOptions",
    "CameraCalibration",
    "calibrate_camera",
    "find_outliers",
]

DEFAULT_MIN_VIEWS = 5  # fewer board views leave the distortion model poorly constrained
DEFAULT_OUTLIER_FACTOR = 3.0  # a view this many times the median per-view RMS is an outlier
DEFAULT_OUTLIER_FLOOR_PX = 0.25  # ... and only when above this many pixels (all-good sets stay clean)
TWO_RADIAL = 2  # k1, k2 only (k3 fixed at 0): ROS camera_calibration's default
THREE_RADIAL = 3  # k1, k2, k3: OpenCV's default
RATIONAL_RADIAL = 6  # k1..k6, the rational model (8 coefficients)
RADIAL_CHOICES = (TWO_RADIAL, THREE_RADIAL, RATIONAL_RADIAL)
PLUMB_BOB_COEFFICIENTS = 5  # distortion coefficients fitted without / with the rational model
RATIONAL_COEFFICIENTS = 8


@dataclass(frozen=True, slots=True, kw_only=True)
class CalibrationOptions:
    """The camera model and the view checks of one calibration."""

    fix_aspect_ratio: bool = False
    """Keep fx/fy = 1 (CALIB_FIX_ASPECT_RATIO; OpenCV's published left-camera result used it)."""
    zero_tangent: bool = False
    """Tangential distortion p1 = p2 = 0 (CALIB_ZERO_TANGENT_DIST)."""
    fix_principal_point: bool = False
    """Principal point at the image centre (CALIB_FIX_PRINCIPAL_POINT)."""
    radial: int = THREE_RADIAL
    """Radial terms: 2 (k1, k2), 3 (k1..k3, OpenCV's default) or 6 (rational model, 8 coefficients)."""
    min_views: int = DEFAULT_MIN_VIEWS
    """Fewest usable board views accepted (after dropping outliers)."""
    outlier_factor: float = DEFAULT_OUTLIER_FACTOR
    """A view's RMS above this times the median per-view RMS marks it an outlier."""
    outlier_floor_px: float = DEFAULT_OUTLIER_FLOOR_PX
    """Views at or below this RMS are never outliers."""
    drop_outliers: bool = False
    """Remove the outlier views and calibrate again (once)."""

    def __post_init__(self) -> None:
        if self.radial not in RADIAL_CHOICES:
            raise ValidationError("radial", self.radial, " or ".join(str(r) for r in RADIAL_CHOICES))
        if isinstance(self.min_views, bool) or not isinstance(self.min_views, int) or self.min_views < 1:
            raise ValidationError("min_views", self.min_views, "an integer >= 1")
        if not (math.isfinite(self.outlier_factor) and self.outlier_factor > 1):
            raise ValidationError("outlier_factor", self.outlier_factor, "a finite number > 1")
        if not (math.isfinite(self.outlier_floor_px) and self.outlier_floor_px >= 0):
            raise ValidationError("outlier_floor_px", self.outlier_floor_px, "a finite number >= 0")

    def flags(self) -> int:
        """The OpenCV calibration flags of this model."""
        f = 0
        if self.fix_aspect_ratio:
            f |= cv2.CALIB_FIX_ASPECT_RATIO
        if self.zero_tangent:
            f |= cv2.CALIB_ZERO_TANGENT_DIST
        if self.fix_principal_point:
            f |= cv2.CALIB_FIX_PRINCIPAL_POINT
        if self.radial == TWO_RADIAL:
            f |= cv2.CALIB_FIX_K3
        elif self.radial == RATIONAL_RADIAL:
            f |= cv2.CALIB_RATIONAL_MODEL
        return f


def _frozen(a: NDArray[Any]) -> NDArray[np.float64]:
    out = np.array(a, dtype=np.float64)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraCalibration:
    """One calibrated camera and the views it was fitted to (view index first)."""

    board: Board
    image_size: tuple[int, int]
    """(width, height) in pixels."""
    camera_matrix: NDArray[np.float64]
    """(3, 3) K."""
    distortion: NDArray[np.float64]
    """(5,) k1 k2 p1 p2 k3, or (8,) with the rational model (OpenCV order)."""
    rms_px: float
    """Reprojection RMS over all corners of the fitted views."""
    names: tuple[str, ...]
    """Images of the fitted views (n,)."""
    per_view_rms_px: NDArray[np.float64]
    """(n,) reprojection RMS of each fitted view."""
    rotations: NDArray[np.float64]
    """(n, 3) Rodrigues vectors board -> camera."""
    translations: NDArray[np.float64]
    """(n, 3) board origin in the camera frame, metres."""
    outliers: tuple[int, ...]
    """Positions (in ``names``) of views flagged as outliers by the final fit."""
    outlier_threshold_px: float
    """Per-view RMS above which a view is an outlier."""
    dropped: tuple[str, ...] = ()
    """Images dropped as outliers before the final fit."""
    flags: int = 0
    """OpenCV calibration flags used."""

    @property
    def fx(self) -> float:
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.camera_matrix[1, 1])

    @property
    def cx(self) -> float:
        return float(self.camera_matrix[0, 2])

    @property
    def cy(self) -> float:
        return float(self.camera_matrix[1, 2])

    def intrinsics(self) -> Intrinsics:
        """As the project's :class:`~segmentation.frame.Intrinsics`."""
        w, h = self.image_size
        return Intrinsics.from_matrix(self.camera_matrix, width=w, height=h,
                                      distortion=tuple(float(d) for d in self.distortion))

    def summary(self) -> dict[str, Any]:
        """A JSON-able summary: intrinsics, errors per view, outliers."""
        return {
            "image_width": self.image_size[0], "image_height": self.image_size[1],
            "board": self.board.label, "square_m": self.board.square_m,
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "distortion": [float(d) for d in self.distortion],
            "rms_px": self.rms_px, "outlier_threshold_px": self.outlier_threshold_px,
            "views": [{"image": n, "rms_px": float(e), "outlier": i in self.outliers}
                      for i, (n, e) in enumerate(zip(self.names, self.per_view_rms_px, strict=True))],
            "dropped": list(self.dropped), "flags": self.flags,
        }


def find_outliers(per_view_rms_px: NDArray[np.floating[Any]], *, factor: float = DEFAULT_OUTLIER_FACTOR,
                  floor_px: float = DEFAULT_OUTLIER_FLOOR_PX) -> tuple[tuple[int, ...], float]:
    """Positions of views whose RMS exceeds ``max(factor * median, floor_px)``, and that threshold."""
    errs = np.asarray(per_view_rms_px, dtype=np.float64).ravel()
    if errs.size == 0:
        return (), floor_px
    threshold = max(factor * float(np.median(errs)), floor_px)
    return tuple(int(i) for i in np.flatnonzero(errs > threshold)), threshold


def _too_few(views: BoardViews, n: int, min_views: int, why: str) -> CalibrationError:
    return CalibrationError(
        "usable board views", f"{n} {why} (board found in {len(views)} of "
        f"{len(views) + len(views.missing)} images, not found in "
        f"{len(views.missing)})", f"at least {min_views} views of the {views.board.label} board (min_views)")


def _fit(views: BoardViews, flags: int) -> tuple[float, NDArray[Any], NDArray[Any], NDArray[Any],
                                                  NDArray[Any], NDArray[Any]]:
    obj = views.board.object_points()
    n_coeffs = RATIONAL_COEFFICIENTS if flags & cv2.CALIB_RATIONAL_MODEL else PLUMB_BOB_COEFFICIENTS
    image_points = [c.reshape(-1, 1, 2) for c in views.corners]
    try:
        rms, k, d, rvecs, tvecs, _, _, per_view = cv2.calibrateCameraExtended(
            [obj] * len(views), image_points, views.image_size, np.eye(3), np.zeros((1, n_coeffs)),
            flags=flags)
    except cv2.error as err:
        raise CalibrationError("calibrateCamera", f"an OpenCV failure ({err.msg.strip()})",
                               "board views that constrain the camera (varied tilts and positions)") from err
    if not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise CalibrationError("calibrateCamera", "a degenerate camera matrix",
                               "board views that constrain the camera (varied tilts and positions)")
    # OpenCV 5 returns 14 coefficients for the rational model; those past the model's are unfitted zeros
    return (float(rms), k, np.asarray(d).ravel()[:n_coeffs], np.asarray(rvecs).reshape(-1, 3),
            np.asarray(tvecs).reshape(-1, 3), np.asarray(per_view).ravel())


def calibrate_camera(views: BoardViews, *, options: CalibrationOptions | None = None) -> CameraCalibration:
    """Calibrate one camera from its board views (see the module docstring for outliers)."""
    opts = options or CalibrationOptions()
    if len(views) < opts.min_views:
        raise _too_few(views, len(views), opts.min_views, "view" if len(views) == 1 else "views")
    flags = opts.flags()
    fit = _fit(views, flags)
    outliers, threshold = find_outliers(fit[5], factor=opts.outlier_factor, floor_px=opts.outlier_floor_px)
    dropped: tuple[str, ...] = ()
    if opts.drop_outliers and outliers:
        keep = [i for i in range(len(views)) if i not in outliers]
        if len(keep) < opts.min_views:
            raise _too_few(views, len(keep), opts.min_views, f"views left after dropping {len(outliers)} "
                           "outliers")
        dropped = tuple(views.names[i] for i in outliers)
        views = views.select(keep)
        fit = _fit(views, flags)
        outliers, threshold = find_outliers(fit[5], factor=opts.outlier_factor,
                                            floor_px=opts.outlier_floor_px)
    rms, k, d, rvecs, tvecs, per_view = fit
    return CameraCalibration(board=views.board, image_size=views.image_size, camera_matrix=_frozen(k),
                             distortion=_frozen(d), rms_px=rms, names=views.names,
                             per_view_rms_px=_frozen(per_view), rotations=_frozen(rvecs),
                             translations=_frozen(tvecs), outliers=outliers, outlier_threshold_px=threshold,
                             dropped=dropped, flags=flags)
