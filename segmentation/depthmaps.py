"""Depth maps of the ``rgbd`` preset on the depth-analysis grid: steps, creases, holes, and
the distance-transform markers of a foreground.

All take the grid's depth ``z`` (metres, NaN where there is none) and its ``valid`` mask.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.regions import label_counts, label_lut, relabel
from segmentation.rgbdsettings import RgbdSettings

__all__ = ["creases", "depth_edges", "distance_markers", "enclosed", "fallback_foreground",
           "step_threshold"]

_K5 = np.ones((5, 5), np.uint8)
_SLOPE_RATIO = 2.0  # a step is this many times the depth change beside it (else a slope)


def _along(a: NDArray[Any], axis: int, start: int, stop: int | None) -> NDArray[Any]:
    """``a[start:stop]`` along ``axis`` (0: rows, contiguous slices; 1: columns)."""
    return a[start:stop] if axis == 0 else a[:, start:stop]


def _axis_steps(zz: NDArray[np.float32], ok: NDArray[np.bool_], jump: NDArray[np.float32],
                ratio: float, axis: int) -> NDArray[np.bool_]:
    """Steps along ``axis``: the central difference over [x-1, x+1] exceeds ``jump`` and
    ``ratio`` times the differences beside it ([x-3, x-1], [x+1, x+3]) that run the same way
    (0 where those lack depth).  A surface seen at a grazing angle changes depth as fast, and
    the same way, beside a pixel as across it; a step (or a 2-px ramp of mixed pixels) does
    not, nor does a post 1-3 px wide, whose far side turns back."""
    out = np.zeros(zz.shape, bool)
    if zz.shape[axis] < 7:
        return out
    # c[x - 1] = z[x + 1] - z[x - 1], 0 where either lacks depth
    c_ok = _along(ok, axis, 2, None) & _along(ok, axis, 0, -2)
    c = np.where(c_ok, _along(zz, axis, 2, None) - _along(zz, axis, 0, -2), np.float32(0))
    signed = _along(c, axis, 2, -2)  # for x in 3 .. n-4
    left, right = _along(c, axis, 0, -4), _along(c, axis, 4, None)
    # beside it, the largest change the same way as across it (a thin post turns back: 0)
    rising = signed >= 0
    side = np.where(rising, np.maximum(left, right), -np.minimum(left, right))
    mid = np.abs(signed)
    step = (mid > _along(jump, axis, 3, -3)) & (mid > np.float32(ratio) * side)
    if axis == 0:
        out[3:-3] = step
    else:
        out[:, 3:-3] = step
    return out


def depth_edges(z: NDArray[np.float32], valid: NDArray[np.bool_], s: RgbdSettings) -> NDArray[np.bool_]:
    """Pixels at a depth step larger than the noise-scaled jump.

    Along rows and columns, a step is a jump in depth across a pixel that the depth beside it
    does not show (:func:`_axis_steps`): a floor far away or a chair seat seen at a grazing
    angle changes depth fast from pixel to pixel but is one surface.  Pixels without depth
    compare the valid depths across a 5x5 window, so a 1-2 px band of holes along an
    occluding edge still separates the surfaces on either side (and is never bridged).
    """
    zz = np.where(valid, z, np.float32(0)).astype(np.float32, copy=False)
    jump = (np.float32(s.edge_jump_m) + np.float32(s.plane.noise_k) * zz * zz).astype(np.float32, copy=False)
    out = _axis_steps(zz, valid, jump, _SLOPE_RATIO, 1)
    out |= _axis_steps(zz, valid, jump, _SLOPE_RATIO, 0)
    lo = np.where(valid, z, np.float32(np.inf)).astype(np.float32, copy=False)
    zmin = np.asarray(cv2.erode(lo, _K5), np.float32)
    zmax = np.asarray(cv2.dilate(zz, _K5), np.float32)
    holes = np.float32(s.edge_jump_m) + np.float32(s.plane.noise_k) * zmax * zmax
    with np.errstate(invalid="ignore"):
        out |= ~valid & np.isfinite(zmin) & ((zmax - zmin) > holes)
    return out  # a step marks the pixel on either side of it


def step_threshold(z: NDArray[np.float32], s: RgbdSettings) -> NDArray[np.float32]:
    """The noise-scaled depth step that separates surfaces, per pixel (0 where depth is NaN)."""
    with np.errstate(invalid="ignore"):
        j = np.float32(s.edge_jump_m) + np.float32(s.plane.noise_k) * z * z
    return np.nan_to_num(j.astype(np.float32), nan=0.0)


def enclosed(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Pixels outside ``mask`` that the border cannot reach (holes of ``mask``): a flood fill."""
    h, w = mask.shape
    canvas = np.zeros((h + 2, w + 2), np.uint8)
    canvas[1:-1, 1:-1] = mask
    flood = np.zeros((h + 4, w + 4), np.uint8)
    cv2.floodFill(canvas, flood, (0, 0), 2)
    return np.asarray(canvas[1:-1, 1:-1] == 0)


def creases(z: NDArray[np.float32], valid: NDArray[np.bool_], s: RgbdSettings) -> NDArray[np.bool_]:
    """Concave creases: valid pixels farther than the mean of their valid neighbourhood.

    Objects are mostly convex; where two touch without a depth step the surface folds
    inwards, so creases cut markers apart (not the regions: the watershed still decides).
    """
    if s.crease_m <= 0:
        return np.zeros(z.shape, bool)
    w = valid.astype(np.float32)
    zz = np.where(valid, z, np.float32(0)).astype(np.float32, copy=False)
    k = (s.crease_window_px, s.crease_window_px)
    num = np.asarray(cv2.boxFilter(zz, -1, k, normalize=False), np.float32)
    den = np.asarray(cv2.boxFilter(w, -1, k, normalize=False), np.float32)
    mean = num / np.maximum(den, np.float32(1))
    thr = np.float32(s.crease_m) + np.float32(s.plane.noise_k / 3.0) * zz * zz
    return np.asarray(valid & (den >= k[0] * k[1] // 2) & (zz - mean > thr))


def distance_markers(
    fg: NDArray[np.uint8], s: RgbdSettings, min_area: int
) -> tuple[NDArray[np.int32], int]:
    """Object markers 1..k: cores of local distance-transform peaks.

    A pixel is core when its distance to the blob edge reaches ``core_fraction`` of the
    largest distance within ``core_window_px`` (a local peak, so a small object touching a
    big one still gets its own core); cores whose peak is weak against their surroundings
    (dents of an irregular blob) are dropped and flooded from their neighbours.
    """
    n, comp_any = cv2.connectedComponents(fg, connectivity=4)  # the areas alone: counted
    if n <= 1:
        return np.zeros(fg.shape, np.int32), 0
    comp = np.asarray(comp_any, np.int32)
    small = label_counts(comp, n) < min_area
    small[0] = True
    dist = np.asarray(cv2.distanceTransform(fg, cv2.DIST_L2, 5), np.float32)
    window = np.ones((s.core_window_px, s.core_window_px), np.uint8)
    local = np.asarray(cv2.dilate(dist, window), np.float32)
    in_small = np.take(small, comp)
    core = (dist >= np.float32(s.core_fraction) * local) & (dist >= 1.0) & ~in_small
    k, markers = cv2.connectedComponents(core.astype(np.uint8), connectivity=8)
    if k <= 1:
        return np.zeros(fg.shape, np.int32), 0
    cm = np.asarray(markers, np.intp)
    con = cm > 0
    core_peak = np.zeros(k, np.float32)
    np.maximum.at(core_peak, cm[con], dist[con])
    around = np.full(k, np.inf, np.float32)  # the smallest local peak seen from the core
    np.minimum.at(around, cm[con], local[con])
    strong = core_peak >= np.float32(s.strong_core_fraction) * around
    strong[0] = False
    return relabel(label_lut(k, strong), cm), int(strong.sum())


def fallback_foreground(valid: NDArray[np.bool_], edges: NDArray[np.bool_],
                         s: RgbdSettings) -> NDArray[np.bool_]:
    """No plane: components of valid depth separated by depth steps, minus big surfaces."""
    body = (valid & ~edges).astype(np.uint8)
    _, comp, stats, _ = cv2.connectedComponentsWithStats(body, connectivity=4)
    h, w = valid.shape
    area = stats[:, cv2.CC_STAT_AREA].astype(np.float64)
    keep = area <= s.max_area_fraction * h * w
    keep[0] = False
    return np.asarray(keep[comp] & (body > 0))
