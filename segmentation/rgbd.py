"""The ``rgbd`` preset: marker-based watershed helped by depth.

1. Valid depth inside the configured range; the dominant support plane (reused from the
   previous frame while it fits).
2. Foreground = valid points above the plane by more than the noise-scaled tolerance (and
   below a maximum object height).  With no plane in view, foreground = valid points in
   range, split by depth discontinuities, minus the large background surfaces.
3. Depth discontinuities cut the foreground, so touching objects at different depths part.
4. Object markers = cores of distance-transform peaks per foreground component (so two
   touching objects at one depth part at their neck), plus color markers where depth is
   missing and the color differs from the support surface (black or shiny objects).
5. Sure background = plane inliers and out-of-range points away from the foreground;
   everything else is unknown and ``cv2.watershed`` decides it on the color image.
6. Regions filtered by area (scaled with image size) and valid-depth fraction.

Steps 1-2 (the foreground and the wall decision) live in :mod:`segmentation.rgbdforeground`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from segmentation.colorcues import color_markers
from segmentation.colorpath import color_regions
from segmentation.depthmaps import creases, depth_edges, distance_markers, enclosed
from segmentation.fragments import merge_fragments
from segmentation.frame import Frame, Intrinsics
from segmentation.pieces import merge_by_color, merge_pieces
from segmentation.plane import Plane, find_plane
from segmentation.regions import Regions, label_counts, label_lut, relabel
from segmentation.rgbdforeground import Backdrop, Foreground, depth_foreground
from segmentation.rgbdsettings import RgbdSettings

__all__ = ["Backdrop", "RgbdResult", "RgbdSettings", "segment_rgbd"]

logger = logging.getLogger(__name__)

_K3 = np.ones((3, 3), np.uint8)
_BRIDGE = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))  # hole gaps bridged inside objects
_WINDOW_RING_PX = 2  # sure background kept around the watershed's window (its outer ring is lost)


@dataclass(frozen=True, slots=True)
class RgbdResult:
    """The regions, the support plane used (None when no plane was in view) and the wall
    decision (None when there was no support plane to stand a wall on)."""

    regions: Regions
    plane: Plane | None
    backdrop: Backdrop | None = None
    note: str = ""
    """Why the regions came from the color path (depth says nothing), else empty."""


def _working(frame: Frame, s: RgbdSettings) -> tuple[NDArray[np.uint8], NDArray[np.float32], Intrinsics]:
    """Color, depth and intrinsics at the watershed resolution (at most ``work_width`` wide)."""
    bgr = np.ascontiguousarray(frame.bgr())
    depth = np.asarray(frame.depth)
    h, w = frame.shape
    if w <= s.work_width:
        return bgr, depth, frame.intrinsics
    ww = s.work_width
    wh = max(1, round(h * ww / w))
    small_bgr = np.asarray(cv2.resize(bgr, (ww, wh), interpolation=cv2.INTER_AREA), np.uint8)
    small_depth = np.asarray(cv2.resize(depth, (ww, wh), interpolation=cv2.INTER_NEAREST), np.float32)
    return small_bgr, small_depth, frame.intrinsics.scaled(ww, wh)


def _subsample(z: NDArray[np.float32], intr: Intrinsics, step: int) -> tuple[NDArray[np.float32], Intrinsics]:
    """Every ``step``-th pixel of ``z`` and the matching intrinsics (pixel centres kept exact)."""
    if step == 1:
        return z, intr
    zs = np.ascontiguousarray(z[::step, ::step])
    h, w = zs.shape
    return zs, Intrinsics(intr.fx / step, intr.fy / step, intr.cx / step, intr.cy / step, w, h)


def segment_rgbd(frame: Frame, *, settings: RgbdSettings | None = None,
                 prior: Plane | None = None, prior_backdrop: Backdrop | None = None,
                 debug: dict[str, Any] | None = None) -> RgbdResult:
    """Segment ``frame`` with the ``rgbd`` preset; ``prior`` is the previous frame's plane and
    ``prior_backdrop`` its wall decision (reused while the plane is, see
    ``RgbdSettings.backdrop_reuse_frames``).

    Depth analysis (plane, foreground, markers) runs on every ``depth_step``-th pixel;
    the watershed runs on the color image at up to ``work_width``.  With ``debug`` (a dict),
    the intermediate arrays are stored in it by stage name (:mod:`segmentation.debugviews`
    draws them).
    """
    s = settings or RgbdSettings()
    bgr, z_work, intr_work = _working(frame, s)
    z, intr = _subsample(z_work, intr_work, s.depth_step)
    h, w = z.shape
    with np.errstate(invalid="ignore"):
        valid = (z >= s.min_depth_m) & (z <= s.max_depth_m)
    plane = find_plane(z, intr, valid, settings=s.plane, prior=prior)
    edges = depth_edges(z, valid, s)
    min_area = max(1, round(s.min_area_fraction * h * w))
    fgd = depth_foreground(frame, z, intr, valid, plane, edges, min_area, prior_backdrop, s, debug)
    fg = _object_mask(fgd.above, valid, edges)
    folds = creases(z, valid, s)
    markers, k, cue = _markers(bgr, fg, folds, fgd.support, valid, min_area, s)
    cuts = edges | folds  # where depth parts objects: its steps and creases
    if debug is not None:
        debug.update(grid_bgr=np.ascontiguousarray(bgr[:: s.depth_step, :: s.depth_step]),
                     valid=valid, edges=cuts, foreground=fg > 0, markers=markers)
    if k == 0:
        why = _no_depth_relief(valid, plane, s)
        if why:
            return _color_path(frame, bgr, plane, why, s)
        return RgbdResult(Regions.empty(frame.shape, "rgbd"), plane, fgd.backdrop)
    shed = _watershed(bgr, markers, fg, cue, s)
    pieces = _objects(shed, k, fgd, z, intr.fx, cuts, s, debug)
    return RgbdResult(_regions(frame, shed, pieces, s), plane, fgd.backdrop)


def _object_mask(above: NDArray[np.bool_], valid: NDArray[np.bool_], edges: NDArray[np.bool_],
                 ) -> NDArray[np.uint8]:
    """The foreground of the markers and the watershed: ``above`` with the depth holes inside
    an object filled (small gaps bridged), cut at the depth steps, then opened."""
    bridged = (cv2.morphologyEx(above.astype(np.uint8), cv2.MORPH_CLOSE, _BRIDGE) > 0) & ~valid
    body = (above | bridged) & ~edges
    holes = enclosed(body) & ~valid  # depth holes inside an object
    return np.asarray(cv2.morphologyEx((body | holes).astype(np.uint8), cv2.MORPH_OPEN, _K3), np.uint8)


def _markers(bgr: NDArray[np.uint8], fg: NDArray[np.uint8], folds: NDArray[np.bool_],
             support: NDArray[np.bool_], valid: NDArray[np.bool_], min_area: int, s: RgbdSettings,
             ) -> tuple[NDArray[np.int32], int, NDArray[np.bool_]]:
    """Object markers 1..k on the depth-analysis grid, their number k and the color cue
    (missing-depth pixels of a non-support color): distance-transform cores of ``fg`` cut at
    the creases, then color markers where depth is missing."""
    markers, k = distance_markers(np.where(folds, np.uint8(0), fg).astype(np.uint8), s, min_area)
    cmarks, kc, cue = color_markers(bgr, s.depth_step, support, ~valid, fg, min_area=min_area,
                                    color_distance=s.color_distance,
                                    ring_support=s.cue_ring_support)
    if kc:
        markers = np.where(cmarks > 0, cmarks + k, markers)
        k += kc
    return markers, k, cue


@dataclass(frozen=True, slots=True)
class _Watershed:
    """The watershed's labels in its window (-1 boundary, 1 sure background, m + 1 for marker
    m), the window's color image, and the window as (rows, cols) on the depth-analysis grid
    and at working resolution."""

    labels: NDArray[np.int32]
    bgr: NDArray[np.uint8]
    grid: tuple[slice, slice]
    work: tuple[slice, slice]
    work_shape: tuple[int, int]


def _watershed(bgr: NDArray[np.uint8], markers: NDArray[np.int32], fg: NDArray[np.uint8],
               cue: NDArray[np.bool_], s: RgbdSettings) -> _Watershed:
    """The color watershed from ``markers`` inside its window (see :func:`_watershed_window`)."""
    near_fg = cv2.dilate((fg | (markers > 0)).astype(np.uint8), _K3,
                         iterations=s.unknown_band_px) > 0
    # unknown (for the color watershed): a band around the depth foreground and color blobs, and
    # missing-depth pixels of a non-support color a little farther out (dark sides of objects)
    wide = cv2.dilate(near_fg.astype(np.uint8), _K3, iterations=s.cue_band_px) > 0
    sure_bg = ~(near_fg | (cue & wide))
    seeds = np.where(markers > 0, markers + 1, sure_bg.astype(np.int32)).astype(np.int32, copy=False)
    (ys, xs), (wys, wxs) = _watershed_window(seeds, s.depth_step, bgr.shape[:2])
    win = seeds[ys, xs]
    if s.depth_step > 1:  # each depth-analysis pixel seeds its step x step block
        win = np.asarray(cv2.resize(win, (win.shape[1] * s.depth_step, win.shape[0] * s.depth_step),
                                    interpolation=cv2.INTER_NEAREST), np.int32)
    win = np.ascontiguousarray(win[: wys.stop - wys.start, : wxs.stop - wxs.start])
    bgr_win = np.ascontiguousarray(bgr[wys, wxs])
    ws = np.asarray(cv2.watershed(bgr_win, win), np.int32)
    return _Watershed(ws, bgr_win, (ys, xs), (wys, wxs), (bgr.shape[0], bgr.shape[1]))


def _objects(shed: _Watershed, k: int, fgd: Foreground, z: NDArray[np.float32], fx: float,
             cuts: NDArray[np.bool_], s: RgbdSettings, debug: dict[str, Any] | None,
             ) -> NDArray[np.int32]:
    """The watershed's window relabelled to objects: pieces of one 3D component merged (when
    depth grouped the foreground), oversized objects split again, unsupported ones dropped."""
    ws = shed.labels
    ys, xs = shed.grid
    # watershed labels: -1 boundary, 1 sure background, m + 1 for marker m; lookups map them
    # to objects (pieces of one 3D component merged) and then to the kept regions 1..n
    # (index -1 reads a table's last entry, a 0)
    ws_lut = np.zeros(k + 3, np.int32)
    ws_lut[2:k + 2] = np.arange(1, k + 1, dtype=np.int32)
    grid = relabel(ws_lut, ws[:: s.depth_step, :: s.depth_step])
    gh, gw = grid.shape
    cut = (slice(ys.start, ys.start + gh), slice(xs.start, xs.start + gw))  # the window's grid
    hwin = None if fgd.height is None else fgd.height[cut]
    gwin = None if fgd.groups is None else fgd.groups[cut]
    if gwin is not None and fgd.parts is not None and hwin is not None:
        if debug is not None:
            debug.update(pieces=grid, window_grid=(xs.start, ys.start))
        bgr_grid = shed.bgr[:: s.depth_step, :: s.depth_step]
        obj_lut = merge_pieces(grid, k, gwin, fgd.parts[cut], hwin, cuts[cut], bgr_grid,
                               foot_height_m=s.foot_height_m, min_evidence=s.split_min_evidence,
                               min_color_lab=s.split_min_color_lab)
        obj_lut = _unmerge_oversized(grid, obj_lut, z[cut], bgr_grid, fx,
                                     max_width_m=s.max_object_width_m,
                                     max_color_lab=s.split_min_color_lab, max_depth_m=s.max_depth_m)
        ws_lut = np.take(obj_lut, ws_lut)
        grid = relabel(obj_lut, grid)
    n_obj = int(ws_lut.max(initial=0))
    vetted = None if gwin is None else label_counts(grid, n_obj + 1, gwin > 0) > 0
    ws_lut = np.take(_supported(grid, n_obj, hwin, s, vetted), ws_lut)
    return relabel(ws_lut, ws)


def _regions(frame: Frame, shed: _Watershed, pieces: NDArray[np.int32], s: RgbdSettings,
             ) -> Regions:
    """The final regions at frame resolution: ``pieces`` with their fragments merged, filtered
    by area and valid-depth fraction."""
    wys, wxs = shed.work
    labels = np.zeros(shed.work_shape, np.int32)
    labels[wys, wxs] = merge_fragments(
        pieces, shed.labels, shed.bgr, max_area_ratio=s.merge_max_area_ratio,
        min_shared=s.merge_min_shared, max_lab_distance=s.merge_max_lab, n=int(pieces.max(initial=0)))
    window: tuple[int, int, int, int] | None = (
        wxs.start, wys.start, wxs.stop - wxs.start, wys.stop - wys.start)
    if labels.shape != frame.shape:
        window = None
        labels = np.asarray(cv2.resize(labels, (frame.shape[1], frame.shape[0]),
                                       interpolation=cv2.INTER_NEAREST), np.int32)
    full_h, full_w = frame.shape
    regions = Regions.from_labels(labels, valid=frame.valid_depth(), window=window,
                                  margin=round(s.margin_fraction * full_w), preset="rgbd")
    total = float(full_h * full_w)
    keep = ((regions.areas >= s.min_area_fraction * total)
            & (regions.areas <= s.max_area_fraction * total)
            & (regions.valid_depth >= s.min_valid_fraction))
    return regions if bool(keep.all()) else regions.select(keep)


def _unmerge_oversized(grid: NDArray[np.int32], obj_lut: NDArray[np.int32], z: NDArray[np.float32],
                       bgr: NDArray[np.uint8], fx: float, *, max_width_m: float,
                       max_color_lab: float, max_depth_m: float) -> NDArray[np.int32]:
    """``obj_lut`` (pieces 0..k to objects) with every object wider than ``max_width_m`` (its
    box width at its median depth) split back into its pieces: a body that wide is a room's
    wall with what touches it (a wardrobe, bins), not one object, and its pieces are better
    guesses than nothing."""
    objects = relabel(obj_lut, grid)
    n_obj = int(obj_lut.max(initial=0))
    if n_obj == 0:
        return obj_lut
    boxes = ndimage.find_objects(objects, max_label=n_obj)
    big = np.zeros(n_obj + 1, bool)
    for i, sl in enumerate(boxes):
        if sl is None or (sl[1].stop - sl[1].start) * max_depth_m / fx <= max_width_m:
            continue  # too narrow to be that wide even at the farthest depth read
        zs = z[sl][objects[sl] == i + 1]
        zs = zs[np.isfinite(zs)]
        big[i + 1] = len(zs) > 0 and (sl[1].stop - sl[1].start) * float(np.median(zs)) / fx \
            > max_width_m
    if not big.any():
        return obj_lut
    out = obj_lut.copy()
    split = np.flatnonzero(big[obj_lut])  # pieces of oversized objects, regrouped by color
    # alone: the wall's pieces one region, the wardrobe's another
    sub = np.zeros(len(obj_lut), np.int32)
    sub[split] = np.arange(1, len(split) + 1, dtype=np.int32)
    by_color = merge_by_color(relabel(sub, grid), len(split), bgr, max_color_lab=max_color_lab)
    out[split] = n_obj + by_color[1:]
    _, dense = np.unique(out[1:], return_inverse=True)
    out[1:] = (dense + 1).astype(np.int32)
    return out


def _no_depth_relief(valid: NDArray[np.bool_], plane: Plane | None, s: RgbdSettings) -> str:
    """Why the depth cannot show objects ("" when it can): too little of it, or one plane."""
    share = float(valid.mean())
    if share < s.color_path_min_valid:
        return f"{share:.0%} of the pixels have depth in range"
    if plane is not None and plane.inlier_fraction >= s.color_path_flat_fraction:
        return f"the depth is one plane ({plane.inlier_fraction:.0%} of the points)"
    return ""


def _color_path(frame: Frame, bgr: NDArray[np.uint8], plane: Plane | None, why: str,
                s: RgbdSettings) -> RgbdResult:
    """Regions from color alone (a flat scene, or no depth): the color-driven watershed."""
    labels, n = color_regions(bgr, settings=s.color)
    logger.info("%s: %s; %d regions from color", frame.source, why, n)
    if labels.shape != frame.shape:
        labels = np.asarray(cv2.resize(labels, (frame.shape[1], frame.shape[0]),
                                       interpolation=cv2.INTER_NEAREST), np.int32)
    regions = Regions.from_labels(labels, valid=frame.valid_depth(),
                                  margin=round(s.margin_fraction * frame.shape[1]), preset="rgbd")
    total = float(frame.shape[0] * frame.shape[1])
    keep = (regions.areas >= s.min_area_fraction * total) & (regions.areas <= s.max_area_fraction * total)
    return RgbdResult(regions if bool(keep.all()) else regions.select(keep), plane, None,
                      note=f"{why}: regions from color")


def _watershed_window(seeds: NDArray[np.int32], step: int, shape: tuple[int, int],
                      ) -> tuple[tuple[slice, slice], tuple[slice, slice]]:
    """The window of the watershed: every marker and undecided pixel, ringed by sure background.

    Outside it all is sure background, which the watershed would leave as it is; skipping it
    makes the cost follow the objects, not the frame.  The ring is at least ``_WINDOW_RING_PX``
    wide at working resolution, because ``cv2.watershed`` marks its image's outer ring as
    boundary.  Returns (rows, cols) at depth-analysis and at working resolution.
    """
    h, w = seeds.shape
    x, y, bw, bh = cv2.boundingRect((seeds != 1).astype(np.uint8))
    ring = -(-_WINDOW_RING_PX // step)
    y0, y1 = max(y - ring, 0), min(y + bh + ring, h)
    x0, x1 = max(x - ring, 0), min(x + bw + ring, w)
    small = (slice(y0, y1), slice(x0, x1))
    work = (slice(y0 * step, min(y1 * step, shape[0])), slice(x0 * step, min(x1 * step, shape[1])))
    return small, work


def _supported(grid: NDArray[np.int32], n: int, height: NDArray[np.float32] | None,
               s: RgbdSettings, vetted: NDArray[np.bool_] | None = None) -> NDArray[np.int32]:
    """Relabel LUT (over objects 0..n) keeping those that stand on their support (all of them
    without one) and are not mostly support-level spill; ``grid`` holds objects 1..n on the
    depth-analysis grid, ``height`` each pixel's height above its own support.  ``vetted``
    objects (made of 3D components already tied to a support) need no foot of their own."""
    if height is None:
        return np.arange(n + 1, dtype=np.int32)
    hh = height[: grid.shape[0], : grid.shape[1]]
    g = grid[: hh.shape[0], : hh.shape[1]]
    with np.errstate(invalid="ignore"):
        measured = np.isfinite(hh) & (g > 0)
        low = measured & (hh < s.max_base_height_m)
        high = measured & (hh > s.min_height_m)
    n_meas, n_low, n_high = (label_counts(g, n + 1, m) for m in (measured, low, high))
    based = n_low >= np.maximum(1, s.base_fraction * n_meas)
    if vetted is not None:
        based |= vetted
    keep = (n_meas == 0) | (based & (n_high >= s.above_fraction * n_meas))
    keep[0] = False
    return label_lut(n + 1, keep)
