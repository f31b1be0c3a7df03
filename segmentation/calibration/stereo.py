"""Joint calibration of two cameras from simultaneous board views (``cv2.stereoCalibrate``).

Each camera is first calibrated on its own (all its views, :func:`calibrate_camera`); the
joint fit then starts from those intrinsics and refines them with the pose between the cameras
(or keeps them, ``fix_intrinsics``).  View ``i`` of the first camera pairs with view ``i`` of the
second (the same position in the two image lists); pairs where either image lacks the board,
or either view was dropped as a mono outlier, are left out.

The result maps first-camera coordinates to the second: ``p2 = R p1 + T`` (metres), i.e. the
4x4 ``first_to_second``.  ``cv2.stereoRectify`` is run on it and every pair is checked: after
rectification the two images of a board corner must lie on the same row (the same column for
a vertical pair); ``row_error_px`` is the worst disagreement per pair.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.calibration.corners import BoardViews
from segmentation.calibration.errors import CalibrationError
from segmentation.calibration.mono import (
    CalibrationOptions,
    CameraCalibration,
    calibrate_camera,
    find_outliers,
)
from segmentation.core.errors import ValidationError

__all__ = ["Rectification", "StereoCalibration", "StereoOptions", "calibrate_stereo", "pair_views"]

ROW_TOLERANCE_PX = 1.0  # rectified corner pairs further apart than this (across the baseline) are misaligned
STEREO_ITERATIONS = 100  # stereoCalibrate's LM iterations (OpenCV's stereo_calib sample) ...
STEREO_EPS = 1e-5  # ... and its convergence threshold


@dataclass(frozen=True, slots=True, kw_only=True)
class StereoOptions:
    """How the joint fit treats the two cameras' intrinsics, and the rectification check."""

    same_focal_length: bool = False
    """Force fx, fy equal in both cameras (CALIB_SAME_FOCAL_LENGTH; OpenCV's stereo_calib sample)."""
    fix_intrinsics: bool = False
    """Keep each camera's own calibration; fit only R, T (CALIB_FIX_INTRINSIC)."""
    rectify_alpha: float = 0.0
    """stereoRectify's free scaling: 0 keeps valid pixels only, 1 keeps every source pixel."""
    row_tolerance_px: float = ROW_TOLERANCE_PX
    """Rectified corner pairs further apart than this across the baseline are reported misaligned."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rectify_alpha) and 0.0 <= self.rectify_alpha <= 1.0):
            raise ValidationError("rectify_alpha", self.rectify_alpha, "a number in [0, 1]")
        if not (math.isfinite(self.row_tolerance_px) and self.row_tolerance_px > 0):
            raise ValidationError("row_tolerance_px", self.row_tolerance_px, "a finite number > 0")


@dataclass(frozen=True, slots=True, kw_only=True)
class Rectification:
    """``cv2.stereoRectify`` output: rotations R1, R2, projections P1, P2 and disparity-to-depth Q."""

    r1: NDArray[np.float64]
    r2: NDArray[np.float64]
    p1: NDArray[np.float64]
    p2: NDArray[np.float64]
    q: NDArray[np.float64]
    vertical: bool
    """True when the baseline is vertical (corners then share a column, not a row)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class StereoCalibration:
    """Two jointly calibrated cameras and the pose between them (pair index first)."""

    frames: tuple[str, str]
    """Names of the two camera frames (e.g. ``("left", "right")``, ``("color", "ir")``)."""
    first: CameraCalibration
    """First camera, intrinsics of the joint fit; per-view values are the joint fit's."""
    second: CameraCalibration
    mono_first: CameraCalibration
    """The first camera's own calibration, the joint fit's starting point."""
    mono_second: CameraCalibration
    rotation: NDArray[np.float64]
    """(3, 3) R: p2 = R p1 + T."""
    translation: NDArray[np.float64]
    """(3,) T in metres."""
    essential: NDArray[np.float64]
    fundamental: NDArray[np.float64]
    rms_px: float
    """Joint reprojection RMS over both cameras."""
    pairs: tuple[tuple[str, str], ...]
    """(n,) image pairs of the fit."""
    per_view_rms_px: NDArray[np.float64]
    """(n, 2) reprojection RMS of each pair in each camera."""
    outliers: tuple[int, ...]
    """Positions (in ``pairs``) flagged as outliers by the final fit."""
    outlier_threshold_px: float
    dropped: tuple[tuple[str, str], ...]
    """Pairs dropped before the final fit (mono outliers and, with drop_outliers, stereo outliers)."""
    rectification: Rectification
    row_error_px: NDArray[np.float64]
    """(n,) largest across-baseline distance of rectified matching corners, per pair."""
    row_tolerance_px: float
    flags: int

    @property
    def first_to_second(self) -> NDArray[np.float64]:
        """The 4x4 rigid transform of first-camera coordinates into the second camera's."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation
        return m

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.translation))

    @property
    def misaligned(self) -> tuple[int, ...]:
        """Pairs whose rectified corners disagree by more than ``row_tolerance_px``."""
        return tuple(int(i) for i in np.flatnonzero(self.row_error_px > self.row_tolerance_px))

    def summary(self) -> dict[str, Any]:
        """A JSON-able summary of the joint fit."""
        return {
            "frames": list(self.frames), "rms_px": self.rms_px, "baseline_m": self.baseline_m,
            f"{self.frames[0]}_to_{self.frames[1]}": self.first_to_second.tolist(),
            "cameras": {name: cam.summary() for name, cam in zip(self.frames, (self.first, self.second),
                                                                   strict=True)},
            "pairs": [{"images": list(p), "rms_px": [float(e) for e in self.per_view_rms_px[i]],
                       "row_error_px": float(self.row_error_px[i]), "outlier": i in self.outliers}
                      for i, p in enumerate(self.pairs)],
            "max_row_error_px": float(self.row_error_px.max()), "misaligned": list(self.misaligned),
            "outlier_threshold_px": self.outlier_threshold_px,
            "dropped": [list(p) for p in self.dropped], "flags": self.flags,
        }


def _frozen(a: NDArray[Any]) -> NDArray[np.float64]:
    out = np.array(a, dtype=np.float64)
    out.flags.writeable = False
    return out


def pair_views(first: BoardViews, second: BoardViews) -> tuple[BoardViews, BoardViews]:
    """The views present in both (same input position), the second's corners in the first's order."""
    if first.board != second.board:
        raise CalibrationError("stereo boards", f"{first.board.label} and {second.board.label}",
                               "the same board for both cameras")
    pos2 = {int(ix): j for j, ix in enumerate(second.indices)}
    keep1 = [i for i, ix in enumerate(first.indices) if int(ix) in pos2]
    keep2 = [pos2[int(first.indices[i])] for i in keep1]
    a, b = first.select(keep1), second.select(keep2)
    corners = b.corners.copy()
    for i in range(len(a)):  # a 180-degree renumbering in one camera only would wreck R, T
        d1 = a.corners[i, -1] - a.corners[i, 0]
        d2 = corners[i, -1] - corners[i, 0]
        if float(d1 @ d2) < 0:
            corners[i] = corners[i, ::-1]
    return a, replace(b, corners=corners)


def _stereo_fit(a: BoardViews, b: BoardViews, m1: CameraCalibration, m2: CameraCalibration,
                flags: int) -> tuple[Any, ...]:
    obj = a.board.object_points()
    try:
        out = cv2.stereoCalibrateExtended(
            [obj] * len(a), [c.reshape(-1, 1, 2) for c in a.corners],
            [c.reshape(-1, 1, 2) for c in b.corners], np.array(m1.camera_matrix), np.array(m1.distortion),
            np.array(m2.camera_matrix), np.array(m2.distortion), a.image_size, np.eye(3), np.zeros(3),
            flags=flags,
            criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, STEREO_ITERATIONS, STEREO_EPS))
    except cv2.error as err:
        raise CalibrationError("stereoCalibrate", f"an OpenCV failure ({err.msg.strip()})",
                               "simultaneous views of one board by both cameras") from err
    return tuple(out)


def _rectify(k1: NDArray[Any], d1: NDArray[Any], k2: NDArray[Any], d2: NDArray[Any], size: tuple[int, int],
             r: NDArray[Any], t: NDArray[Any], alpha: float) -> Rectification:
    r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(k1, d1, k2, d2, size, r, t, alpha=alpha)
    vertical = abs(float(p2[1, 3])) > abs(float(p2[0, 3]))
    return Rectification(r1=_frozen(r1), r2=_frozen(r2), p1=_frozen(p1), p2=_frozen(p2), q=_frozen(q),
                         vertical=vertical)


def _row_errors(a: BoardViews, b: BoardViews, k1: NDArray[Any], d1: NDArray[Any], k2: NDArray[Any],
                d2: NDArray[Any], rect: Rectification) -> NDArray[np.float64]:
    axis = 0 if rect.vertical else 1
    errs = []
    for c1, c2 in zip(a.corners, b.corners, strict=True):
        u1 = cv2.undistortPoints(c1.reshape(-1, 1, 2), k1, d1, R=rect.r1, P=rect.p1).reshape(-1, 2)
        u2 = cv2.undistortPoints(c2.reshape(-1, 1, 2), k2, d2, R=rect.r2, P=rect.p2).reshape(-1, 2)
        errs.append(float(np.abs(u1[:, axis] - u2[:, axis]).max()))
    return np.asarray(errs, dtype=np.float64)


@dataclass(frozen=True, slots=True)
class _Fit:
    out: tuple[Any, ...]
    per_view: NDArray[np.float64]
    rect: Rectification
    row_error: NDArray[np.float64]


def _solve(a: BoardViews, b: BoardViews, m1: CameraCalibration, m2: CameraCalibration, flags: int,
           sopts: StereoOptions) -> _Fit:
    out = _stereo_fit(a, b, m1, m2, flags)
    k1, d1, k2, d2, r, t = out[1:7]
    rect = _rectify(k1, d1, k2, d2, a.image_size, r, t, sopts.rectify_alpha)
    return _Fit(out=out, per_view=np.asarray(out[-1], dtype=np.float64).reshape(-1, 2), rect=rect,
                row_error=_row_errors(a, b, k1, d1, k2, d2, rect))


def _camera(mono: CameraCalibration, views: BoardViews, k: NDArray[Any], d: NDArray[Any],
            per_view: NDArray[Any], rvecs: NDArray[Any], tvecs: NDArray[Any]) -> CameraCalibration:
    coeffs = np.asarray(d).ravel()[:mono.distortion.size]  # OpenCV 5 may pad the rational model to 14
    return replace(mono, camera_matrix=_frozen(k), distortion=_frozen(coeffs),
                   rms_px=float(np.sqrt(np.mean(np.square(per_view)))), names=views.names,
                   per_view_rms_px=_frozen(per_view), rotations=_frozen(rvecs), translations=_frozen(tvecs),
                   outliers=(), dropped=())


def calibrate_stereo(first: BoardViews, second: BoardViews, *, frames: tuple[str, str] = ("left", "right"),
                     options: CalibrationOptions | None = None,
                     stereo: StereoOptions | None = None) -> StereoCalibration:
    """Calibrate two cameras jointly from simultaneous board views (see the module docstring)."""
    opts = options or CalibrationOptions()
    sopts = stereo or StereoOptions()
    if first.image_size != second.image_size and sopts.same_focal_length:
        raise ValidationError("same_focal_length", f"image sizes {first.image_size} and "
                              f"{second.image_size}", "two cameras of one resolution")
    m1 = calibrate_camera(first, options=opts)
    m2 = calibrate_camera(second, options=opts)
    a, b = pair_views(first, second)
    mono_bad = set(m1.dropped) | set(m2.dropped)
    good = [i for i in range(len(a)) if a.names[i] not in mono_bad and b.names[i] not in mono_bad]
    dropped = tuple((a.names[i], b.names[i]) for i in range(len(a)) if i not in good)
    a, b = a.select(good), b.select(good)
    if len(a) < opts.min_views:
        raise CalibrationError("stereo pairs", f"{len(a)} image pairs with the board in both cameras "
                               f"({len(first)} and {len(second)} views on their own)",
                               f"at least {opts.min_views} pairs (min_views); pair i is image i of each list")
    flags = cv2.CALIB_FIX_INTRINSIC if sopts.fix_intrinsics else cv2.CALIB_USE_INTRINSIC_GUESS | opts.flags()
    if sopts.same_focal_length and not sopts.fix_intrinsics:
        flags |= cv2.CALIB_SAME_FOCAL_LENGTH
    fit = _solve(a, b, m1, m2, flags, sopts)
    outliers, threshold = find_outliers(fit.per_view.max(axis=1), factor=opts.outlier_factor,
                                        floor_px=opts.outlier_floor_px)
    bad = sorted(set(outliers) | set(np.flatnonzero(fit.row_error > sopts.row_tolerance_px).tolist()))
    if opts.drop_outliers and bad:
        keep = [i for i in range(len(a)) if i not in bad]
        if len(keep) < opts.min_views:
            raise CalibrationError("stereo pairs", f"{len(keep)} pairs left after dropping "
                                   f"{len(bad)} outlier or misaligned pairs",
                                   f"at least {opts.min_views} pairs (min_views)")
        dropped += tuple((a.names[i], b.names[i]) for i in bad)
        a, b = a.select(keep), b.select(keep)
        fit = _solve(a, b, m1, m2, flags, sopts)
        outliers, threshold = find_outliers(fit.per_view.max(axis=1), factor=opts.outlier_factor,
                                            floor_px=opts.outlier_floor_px)
    rms, k1, d1, k2, d2, r, t, e, f, rvecs, tvecs = fit.out[:11]
    per_view, rect = fit.per_view, fit.rect
    rv1 = np.asarray(rvecs).reshape(-1, 3)
    tv1 = np.asarray(tvecs).reshape(-1, 3)
    rv2 = np.array([cv2.Rodrigues(r @ cv2.Rodrigues(v)[0])[0].ravel() for v in rv1]).reshape(-1, 3)
    tv2 = (tv1 @ np.asarray(r).T) + np.asarray(t).ravel()
    return StereoCalibration(
        frames=frames, first=_camera(m1, a, k1, d1, per_view[:, 0], rv1, tv1),
        second=_camera(m2, b, k2, d2, per_view[:, 1], rv2, tv2), mono_first=m1, mono_second=m2,
        rotation=_frozen(r), translation=_frozen(np.asarray(t).ravel()), essential=_frozen(e),
        fundamental=_frozen(f), rms_px=float(rms), pairs=tuple(zip(a.names, b.names, strict=True)),
        per_view_rms_px=_frozen(per_view), outliers=outliers, outlier_threshold_px=threshold, dropped=dropped,
        rectification=rect, row_error_px=_frozen(fit.row_error),
        row_tolerance_px=sopts.row_tolerance_px, flags=flags)
