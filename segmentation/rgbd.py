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
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.colorcues import color_markers
from segmentation.colorpath import color_regions
from segmentation.fragments import merge_fragments
from segmentation.frame import Frame, Intrinsics
from segmentation.objects3d import ObjectsSettings, objects_on_supports
from segmentation.pieces import merge_pieces
from segmentation.plane import Plane, find_backdrop, find_plane, height_map, plane_tolerance
from segmentation.regions import Regions, label_counts, label_lut
from segmentation.rgbdsettings import RgbdSettings
from segmentation.supports import find_supports, organized_points, up_from_pose

__all__ = ["Backdrop", "RgbdResult", "RgbdSettings", "segment_rgbd"]

logger = logging.getLogger(__name__)

_K3 = np.ones((3, 3), np.uint8)
_K5 = np.ones((5, 5), np.uint8)
_BRIDGE = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))  # hole gaps bridged inside objects
_SLOPE_RATIO = 2.0  # a step is this many times the depth change beside it (else a slope)
_SPECK_DIVISOR = 4  # 3D components under a quarter of the smallest object area are specks
_WINDOW_RING_PX = 2  # sure background kept around the watershed's window (its outer ring is lost)


@dataclass(frozen=True, slots=True)
class Backdrop:
    """The wall decision of a frame: the wall behind the table (None: there is none) and the
    frames since it was searched for (0: searched on this frame)."""

    wall: Plane | None
    age: int = 0


@dataclass(frozen=True, slots=True)
class RgbdResult:
    """The regions, the support plane used (None when no plane was in view) and the wall
    decision (None when there was no support plane to stand a wall on)."""

    regions: Regions
    plane: Plane | None
    backdrop: Backdrop | None = None
    note: str = ""
    """Why the regions came from the color path (depth says nothing), else empty."""


def _axis_steps(zz: NDArray[np.float32], ok: NDArray[np.bool_], jump: NDArray[np.float32],
                ratio: float, far_side_only: bool = False) -> NDArray[np.bool_]:
    """Steps along the last axis: the central difference over [x-1, x+1] exceeds ``jump`` and
    ``ratio`` times the differences beside it ([x-3, x-1], [x+1, x+3]) that run the same way
    (0 where those lack depth).  A surface seen at a grazing angle changes depth as fast, and
    the same way, beside a pixel as across it; a step (or a 2-px ramp of mixed pixels) does
    not, nor does a post 1-3 px wide, whose far side turns back."""
    out = np.zeros(zz.shape, bool)
    if zz.shape[-1] < 7:
        return out
    c = zz[..., 2:] - zz[..., :-2]  # c[x - 1] = z[x + 1] - z[x - 1]
    c_ok = ok[..., 2:] & ok[..., :-2]
    signed = c[..., 2:-2]  # for x in 3 .. w-4
    mid = np.abs(signed)
    side = np.zeros_like(mid)
    for lo, hi in ((0, -4), (4, None)):  # a slope goes on the same way; a thin post turns back
        d = np.where(c_ok[..., lo:hi], c[..., lo:hi] * np.sign(signed), np.float32(0))
        side = np.maximum(side, d)
    step = c_ok[..., 2:-2] & (mid > jump[..., 3:-3]) & (mid > np.float32(ratio) * side)
    if far_side_only:  # the pixel on the far side of the step only: the nearer object keeps
        # its outline (a chair's thin legs survive), the 1-px line still parts the surfaces
        centre = zz[..., 3:-3]
        step &= 2 * centre > zz[..., 2:-4] + zz[..., 4:-2]
    out[..., 3:-3] = step
    return out


def _depth_edges(z: NDArray[np.float32], valid: NDArray[np.bool_], s: RgbdSettings) -> NDArray[np.bool_]:
    """Pixels at a depth step larger than the noise-scaled jump.

    Along rows and columns, a step is a jump in depth across a pixel that the depth beside it
    does not show (:func:`_axis_steps`): a floor far away or a chair seat seen at a grazing
    angle changes depth fast from pixel to pixel but is one surface.  Pixels without depth
    compare the valid depths across a 5x5 window, so a 1-2 px band of holes along an
    occluding edge still separates the surfaces on either side (and is never bridged).
    """
    zz = np.where(valid, z, np.float32(0)).astype(np.float32)
    jump = (np.float32(s.edge_jump_m) + np.float32(s.plane.noise_k) * zz * zz).astype(np.float32)
    out = _axis_steps(zz, valid, jump, _SLOPE_RATIO)
    out |= _axis_steps(zz.T, valid.T, jump.T, _SLOPE_RATIO).T
    lo = np.where(valid, z, np.float32(np.inf)).astype(np.float32)
    zmin = np.asarray(cv2.erode(lo, _K5), np.float32)
    zmax = np.asarray(cv2.dilate(zz, _K5), np.float32)
    holes = np.float32(s.edge_jump_m) + np.float32(s.plane.noise_k) * zmax * zmax
    with np.errstate(invalid="ignore"):
        out |= ~valid & np.isfinite(zmin) & ((zmax - zmin) > holes)
    return out  # a step marks the pixel on either side of it


def _jump(z: NDArray[np.float32], s: RgbdSettings) -> NDArray[np.float32]:
    """The noise-scaled depth step that separates surfaces, per pixel (0 where depth is NaN)."""
    with np.errstate(invalid="ignore"):
        j = np.float32(s.edge_jump_m) + np.float32(s.plane.noise_k) * z * z
    return np.nan_to_num(j.astype(np.float32), nan=0.0)


def _enclosed(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Pixels outside ``mask`` that the border cannot reach (holes of ``mask``): a flood fill."""
    h, w = mask.shape
    canvas = np.zeros((h + 2, w + 2), np.uint8)
    canvas[1:-1, 1:-1] = mask
    flood = np.zeros((h + 4, w + 4), np.uint8)
    cv2.floodFill(canvas, flood, (0, 0), 2)
    return np.asarray(canvas[1:-1, 1:-1] == 0)


def _creases(z: NDArray[np.float32], valid: NDArray[np.bool_], s: RgbdSettings) -> NDArray[np.bool_]:
    """Concave creases: valid pixels farther than the mean of their valid neighbourhood.

    Objects are mostly convex; where two touch without a depth step the surface folds
    inwards, so creases cut markers apart (not the regions: the watershed still decides).
    """
    if s.crease_m <= 0:
        return np.zeros(z.shape, bool)
    w = valid.astype(np.float32)
    zz = np.where(valid, z, np.float32(0)).astype(np.float32)
    k = (s.crease_window_px, s.crease_window_px)
    num = np.asarray(cv2.boxFilter(zz, -1, k, normalize=False), np.float32)
    den = np.asarray(cv2.boxFilter(w, -1, k, normalize=False), np.float32)
    mean = num / np.maximum(den, np.float32(1))
    thr = np.float32(s.crease_m) + np.float32(s.plane.noise_k / 3.0) * zz * zz
    return np.asarray(valid & (den >= k[0] * k[1] // 2) & (zz - mean > thr))


def _markers_from_foreground(
    fg: NDArray[np.uint8], s: RgbdSettings, min_area: int
) -> tuple[NDArray[np.int32], int]:
    """Object markers 1..k: cores of local distance-transform peaks.

    A pixel is core when its distance to the blob edge reaches ``core_fraction`` of the
    largest distance within ``core_window_px`` (a local peak, so a small object touching a
    big one still gets its own core); cores whose peak is weak against their surroundings
    (dents of an irregular blob) are dropped and flooded from their neighbours.
    """
    n, comp, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=4)
    if n <= 1:
        return np.zeros(fg.shape, np.int32), 0
    small = stats[:, cv2.CC_STAT_AREA] < min_area
    small[0] = True
    dist = np.asarray(cv2.distanceTransform(fg, cv2.DIST_L2, 5), np.float32)
    window = np.ones((s.core_window_px, s.core_window_px), np.uint8)
    local = np.asarray(cv2.dilate(dist, window), np.float32)
    in_small = np.take(small, np.asarray(comp, np.int32))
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
    return label_lut(k, strong)[cm], int(strong.sum())


def _fallback_foreground(valid: NDArray[np.bool_], edges: NDArray[np.bool_],
                         s: RgbdSettings) -> NDArray[np.bool_]:
    """No plane: components of valid depth separated by depth steps, minus big surfaces."""
    body = (valid & ~edges).astype(np.uint8)
    _, comp, stats, _ = cv2.connectedComponentsWithStats(body, connectivity=4)
    h, w = valid.shape
    area = stats[:, cv2.CC_STAT_AREA].astype(np.float64)
    keep = area <= s.max_area_fraction * h * w
    keep[0] = False
    return np.asarray(keep[comp] & (body > 0))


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


def _up(mask: NDArray[np.uint8], shape: tuple[int, int]) -> NDArray[np.uint8]:
    if mask.shape == shape:
        return mask
    return np.asarray(cv2.resize(mask, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST))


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
    backdrop: Backdrop | None = None
    with np.errstate(invalid="ignore"):
        valid = (z >= s.min_depth_m) & (z <= s.max_depth_m)
    plane = find_plane(z, intr, valid, settings=s.plane, prior=prior)
    edges = _depth_edges(z, valid, s)
    min_area = max(1, round(s.min_area_fraction * h * w))
    height: NDArray[np.float32] | None = None
    groups: NDArray[np.int32] | None = None
    parts: NDArray[np.int32] | None = None
    if plane is not None:
        height = height_map(z, intr, plane)
        tol = plane_tolerance(z, s.plane)
        is_support = _is_support(plane, up_from_pose(frame.pose), s)
        top = np.float32(s.max_height_m if is_support else np.inf)
        with np.errstate(invalid="ignore"):
            support = valid & (np.abs(height) < tol)
            above = valid & (height > np.float32(s.min_height_m) + tol) & (height < top)
        if not is_support:
            height = None  # a backdrop (wall): objects need not stand on it
        else:  # a wall behind the table: its inliers are background too
            backdrop = _backdrop(z, intr, above, plane, prior_backdrop, s)
            on_wall = np.zeros(z.shape, bool)
            if backdrop.wall is not None:
                with np.errstate(invalid="ignore"):
                    on_wall = valid & (np.abs(height_map(z, intr, backdrop.wall)) < tol)
            supports = find_supports(z, valid, intr, plane, height, settings=s.supports,
                                     plane_settings=s.plane, jump=_jump(z, s))
            objs = objects_on_supports(organized_points(z, intr), np.asarray(plane.normal),
                                       height, valid, edges, on_wall, supports, tol,
                                       settings=ObjectsSettings(
                                           min_height_m=s.min_height_m, max_height_m=s.max_height_m,
                                           max_base_height_m=s.max_base_height_m,
                                           min_component_px=max(1, min_area // _SPECK_DIVISOR)))
            above = objs.foreground
            if debug is not None:
                debug.update(supports=supports, verdict=objs.verdict, groups=objs.components)
            for sup in supports[1:]:
                support = support | sup.mask
            height = objs.own_height
            groups = objs.components
            parts = objs.parts
    else:
        above = _fallback_foreground(valid, edges, s)
        support = valid & ~above
    bridged = (cv2.morphologyEx(above.astype(np.uint8), cv2.MORPH_CLOSE, _BRIDGE) > 0) & ~valid
    body = (above | bridged) & ~edges
    enclosed = _enclosed(body) & ~valid  # depth holes inside an object
    fg = np.asarray(cv2.morphologyEx((body | enclosed).astype(np.uint8), cv2.MORPH_OPEN, _K3), np.uint8)
    creases = _creases(z, valid, s)
    markers, k = _markers_from_foreground(np.where(creases, np.uint8(0), fg).astype(np.uint8), s, min_area)
    cmarks, kc, cue = color_markers(bgr, s.depth_step, support, ~valid, fg, min_area=min_area,
                                    color_distance=s.color_distance,
                                    ring_support=s.cue_ring_support)
    if kc:
        markers = np.where(cmarks > 0, cmarks + k, markers)
        k += kc
    if debug is not None:
        debug.update(grid_bgr=np.ascontiguousarray(bgr[:: s.depth_step, :: s.depth_step]),
                     valid=valid, edges=edges | creases, foreground=fg > 0, markers=markers)
    if k == 0:
        why = _no_depth_relief(valid, plane, s)
        if why:
            return _color_path(frame, bgr, plane, why, s)
        return RgbdResult(Regions.empty(frame.shape, "rgbd"), plane, backdrop)
    near_fg = cv2.dilate((fg | (markers > 0)).astype(np.uint8), _K3,
                         iterations=s.unknown_band_px) > 0
    # unknown (for the color watershed): a band around the depth foreground and color blobs, and
    # missing-depth pixels of a non-support color a little farther out (dark sides of objects)
    wide = cv2.dilate(near_fg.astype(np.uint8), _K3, iterations=s.cue_band_px) > 0
    sure_bg = ~(near_fg | (cue & wide))
    seeds = np.where(markers > 0, markers + 1, sure_bg.astype(np.int32)).astype(np.int32)
    (ys, xs), (wys, wxs) = _watershed_window(seeds, s.depth_step, bgr.shape[:2])
    win = seeds[ys, xs]
    if s.depth_step > 1:  # each depth-analysis pixel seeds its step x step block
        win = np.asarray(cv2.resize(win, (win.shape[1] * s.depth_step, win.shape[0] * s.depth_step),
                                    interpolation=cv2.INTER_NEAREST), np.int32)
    win = np.ascontiguousarray(win[: wys.stop - wys.start, : wxs.stop - wxs.start])
    bgr_win = np.ascontiguousarray(bgr[wys, wxs])
    ws = np.asarray(cv2.watershed(bgr_win, win), np.int32)
    # watershed labels: -1 boundary, 1 sure background, m + 1 for marker m; lookups map them
    # to objects (pieces of one 3D component merged) and then to the kept regions 1..n
    # (index -1 reads a table's last entry, a 0)
    ws_lut = np.zeros(k + 3, np.int32)
    ws_lut[2:k + 2] = np.arange(1, k + 1, dtype=np.int32)
    grid = np.take(ws_lut, ws[:: s.depth_step, :: s.depth_step])
    gh, gw = grid.shape
    hwin = None if height is None else height[ys, xs][:gh, :gw]
    if groups is not None and parts is not None and hwin is not None:
        if debug is not None:
            debug.update(pieces=grid, window_grid=(xs.start, ys.start))
        obj_lut = merge_pieces(grid, k, groups[ys, xs][:gh, :gw], parts[ys, xs][:gh, :gw], hwin,
                               (edges | creases)[ys, xs][:gh, :gw], bgr_win[:: s.depth_step, :: s.depth_step],
                               foot_height_m=s.foot_height_m, min_evidence=s.split_min_evidence,
                               min_color_lab=s.split_min_color_lab)
        ws_lut = np.take(obj_lut, ws_lut)
        grid = np.take(obj_lut, grid)
    n_obj = int(ws_lut.max(initial=0))
    vetted = None if groups is None else label_counts(grid, n_obj + 1, groups[ys, xs][:gh, :gw] > 0) > 0
    ws_lut = np.take(_supported(grid, n_obj, hwin, s, vetted), ws_lut)
    pieces = np.take(ws_lut, ws)
    labels = np.zeros((bgr.shape[0], bgr.shape[1]), np.int32)
    labels[wys, wxs] = merge_fragments(
        pieces, ws, bgr_win, max_area_ratio=s.merge_max_area_ratio,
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
    return RgbdResult(regions if bool(keep.all()) else regions.select(keep), plane, backdrop)


def _is_support(plane: Plane, up: NDArray[np.float64] | None, s: RgbdSettings) -> bool:
    """Whether objects stand on ``plane`` (a table, a floor) rather than before it (a wall):
    its normal is gravity's 'up' (from the frame's pose) within ``pose_up_max_deg``, or,
    without a pose, points up the image."""
    n = np.asarray(plane.normal, np.float64)
    if up is not None:
        return float(n @ up) >= math.cos(math.radians(s.pose_up_max_deg))
    return -float(n[1]) >= s.support_min_up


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


def _backdrop(z: NDArray[np.float32], intr: Intrinsics, above: NDArray[np.bool_], plane: Plane,
              prior: Backdrop | None, s: RgbdSettings) -> Backdrop:
    """The wall behind the table: the previous frame's decision while the camera holds still
    (the support plane was reused) and it is younger than ``backdrop_reuse_frames``, else a
    new search."""
    if plane.reused and prior is not None and prior.age < s.backdrop_reuse_frames:
        return Backdrop(prior.wall, prior.age + 1)
    wall = find_backdrop(z, intr, above, plane, settings=s.plane, min_points=s.backdrop_min_points,
                         min_extent_m=s.backdrop_min_extent_m, max_cos=s.backdrop_max_cos,
                         min_coverage=s.backdrop_min_coverage)
    return Backdrop(wall)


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
