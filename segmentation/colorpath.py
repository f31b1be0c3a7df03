"""The color path: the items of a flat scene (coins, cards, papers) found from color alone.

Used where depth says nothing.  Sizes are fractions of the image size ``sqrt(H * W)`` (areas of
``H * W``), so one set of settings serves 384x303 and 1920x1080 alike; the analysis runs at an
integer downscale to about ``work_size`` pixels.

1. Light blur, Lab.  2. Table model: the table holds the border of the image (or of ``within``);
   on a coarse grid, from the border ring inwards, each pass fits a quadratic lighting surface
   plus a masked Gaussian mean of its residual to the table cells and keeps the cells within
   ``contrast`` robust deviations, the Gaussian narrowing pass by pass: it follows ramps,
   vignetting and soft shading, never an item (cells straddling an edge never join it).
3. Foreground = pixels farther (Lab) from the model than the table's own pixels allow (darker,
   lighter or another hue), cut halfway up strong edges, holes filled, opened.
4. Markers = cores of local distance-transform peaks (touching coins part at their neck), grown
   to their nearest-core share of the blob; sure background = outside the dilated foreground;
   ``cv2.watershed`` on the blurred color image decides the band between.
5. Regions are kept when their area fits and they stand out from the table right around them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError, describe
from segmentation.regions import label_counts, label_lut

__all__ = ["ColorPathSettings", "color_regions"]

_GRID = 48  # long side (cells) of the background model's grid
_START_SCALE = 0.3  # Gaussian of the first background pass (fraction of the grid's long side)
_STACK_PER_SIGMA = 4.8  # stack-blur kernel side per Gaussian sigma
_PRIOR = 1e-4  # weight of the previous pass's model where no table cell is near
_MAD_TO_SIGMA = 1.4826  # median absolute deviation to standard deviation (normal data)
_EDGE_WINDOW = 4.0  # an item's contrast is read this many blur sigmas (+3 px) around a pixel
_K3 = np.ones((3, 3), np.uint8)
_K5 = np.ones((5, 5), np.uint8)
_ONES3 = np.ones((1, 3), np.float32)


@dataclass(frozen=True, slots=True, kw_only=True)
class ColorPathSettings:
    """Settings of the color path (defaults suit items of 1/30 to 1/3 of the image across)."""

    blur_fraction: float = 0.005
    """Pre-blur sigma (fraction of image size); more smooths table texture, merges nearly touching items."""
    background_scale: float = 0.015
    """Last pass's Gaussian (fraction of the grid); smaller follows shading closer, swallows faint items."""
    background_passes: int = 4
    """Passes of the table model; more converge on harsher shading, each costs ~0.2 ms."""
    contrast: float = 3.0
    """Items differ from the table by this many robust deviations (+ floor); lower finds fainter ones."""
    contrast_floor: float = 4.0
    """Lab units added to that threshold; lower makes a uniform table oversensitive to noise."""
    mixed_spread: float = 2.0
    """Cells spreading this times the border's stay out of the model; lower guards faint items."""
    edge_fraction: float = 0.5
    """Item edges sit at this fraction of the nearby contrast; higher thins necks and pits items; 0 off."""
    opening_fraction: float = 0.01
    """Opening diameter (fraction of image size); larger removes more specks and thin parts."""
    core_fraction: float = 0.6
    """Cores reach this part of the local peak distance; higher parts touching items, splits odd shapes."""
    core_window_fraction: float = 0.15
    """Local-peak window (fraction of size), about an item; larger merges small items into big neighbours."""
    marker_growth: float = 0.5
    """Cores grow by this times their peak distance; more parts same-colored items by shape, less by color."""
    band_fraction: float = 0.015
    """Band the watershed decides (fraction of size); wider recovers faint edges and leaks more."""
    edge_contrast: float = 0.7
    """Least ratio of a region's contrast to its surroundings over that to the model; lower keeps shading."""
    min_area_fraction: float = 1e-3
    """Regions smaller than this fraction of the image are dropped (noise vs small items)."""
    max_area_fraction: float = 0.25
    """Regions larger than this fraction of the image (or of ``within``) are background."""
    work_size: int = 320
    """Size (px) the analysis is downscaled to, in integer steps; smaller is faster, misses small items."""

    def __post_init__(self) -> None:
        for name, (lo, hi) in _RANGES.items():
            v = getattr(self, name)
            integer = name in ("background_passes", "work_size")
            if isinstance(v, bool) or not isinstance(v, int if integer else int | float) or not lo <= v <= hi:
                raise ValidationError(name, v, f"{'an integer' if integer else 'a number'} {lo} <= x <= {hi}")
        if self.min_area_fraction >= self.max_area_fraction:
            raise ValidationError("min_area_fraction/max_area_fraction",
                                  (self.min_area_fraction, self.max_area_fraction), "min < max")


_RANGES: dict[str, tuple[float, float]] = {  # accepted values of each setting (inclusive)
    "blur_fraction": (0, 0.05), "background_scale": (0.001, _START_SCALE), "background_passes": (1, 20),
    "contrast": (0.1, 20), "contrast_floor": (0, 100), "mixed_spread": (1, 100), "edge_fraction": (0, 0.95),
    "opening_fraction": (0, 0.1), "core_fraction": (0.05, 0.95), "core_window_fraction": (0.01, 1),
    "marker_growth": (0, 2), "band_fraction": (0, 0.1), "edge_contrast": (0, 0.95),
    "min_area_fraction": (0, 0.5), "max_area_fraction": (0, 1), "work_size": (64, 4096)}


def _odd(size: float) -> int:
    return max(1, round(size) | 1)


def _dist2(a: NDArray[np.float32], b: NDArray[np.float32]) -> NDArray[np.float32]:
    """Squared Euclidean distance (H, W) between two (H, W, 3) float32 images."""
    return np.asarray(cv2.transform(cv2.pow(cv2.subtract(a, b), 2), _ONES3), np.float32)


def _table(lab: NDArray[np.float32], inside: NDArray[np.uint8],
           s: ColorPathSettings) -> tuple[NDArray[np.float32], NDArray[np.bool_]] | None:
    """The table model on the grid (gh, gw, 3) and its table cells; None without a border ring."""
    h, w = inside.shape
    f = min(1.0, _GRID / max(h, w))
    size = (max(1, round(w * f)), max(1, round(h * f)))
    full = bool(inside.all())
    inw = inside.astype(np.float32)[..., None]

    def cells(a: NDArray[Any]) -> NDArray[np.float32]:  # means of the pixels inside only
        return np.asarray(cv2.resize(a if full else a * inw, size, interpolation=cv2.INTER_AREA), np.float32)

    share = np.ones((size[1], size[0], 1), np.float32) if full else np.maximum(cells(inw), 1e-3)[..., None]
    small, squares, win = cells(lab) / share, cells(lab * lab) / share, share[..., 0] > 0.5
    spread2 = np.sum(squares - small * small, axis=2)
    ring = win & (cv2.erode(win.view(np.uint8), _K3, borderType=cv2.BORDER_CONSTANT, borderValue=0) == 0)
    if not ring.any():
        return None
    # cells straddling an item's edge spread widely: kept out, the model cannot creep into it
    plain = win & (spread2 <= s.mixed_spread ** 2 * float(np.median(spread2[ring])) + 1.0)
    gh, gw = ring.shape
    yy, xx = np.mgrid[-1:1:gh * 1j, -1:1:gw * 1j]
    terms = np.stack([np.ones_like(xx), xx, yy, xx * xx, xx * yy, yy * yy], axis=2).reshape(-1, 6)
    mask, model = ring, np.zeros(small.shape, np.float32)
    stack = np.empty((gh, gw, 4), np.float32)
    for scale in np.geomspace(_START_SCALE, s.background_scale, s.background_passes):
        # a quadratic lighting surface (it follows a ramp to the border, where a local mean is
        # biased inwards) plus a masked Gaussian mean (a stack blur) of what it leaves
        weighted = terms * mask.reshape(-1, 1)
        coef = np.linalg.solve(weighted.T @ terms + 1e-3 * np.eye(6), weighted.T @ small.reshape(-1, 3))
        trend = np.asarray((terms @ coef).reshape(small.shape), np.float32)
        stack[..., 3] = mask
        stack[..., :3] = (small - trend) * stack[..., 3:]
        k = _odd(_STACK_PER_SIGMA * float(scale) * max(gh, gw))
        blurred = np.asarray(cv2.stackBlur(stack, (k, k)), np.float32)
        model = np.asarray(trend + (blurred[..., :3] + _PRIOR * (model - trend))
                           / (blurred[..., 3:] + _PRIOR), np.float32)
        dist2 = _dist2(small, model)
        # the table cells' spread, capped by the border ring's so items let in cannot inflate it
        spread = np.sqrt(min(float(np.median(dist2[ring])), float(np.median(dist2[mask]))))
        mask = (dist2 < (s.contrast * _MAD_TO_SIGMA * spread + s.contrast_floor) ** 2) & plain
    return model, mask


def _foreground(lab: NDArray[np.float32], model: NDArray[np.float32], table: NDArray[np.bool_],
                inside: NDArray[np.uint8], sigma: float, s: ColorPathSettings) -> NDArray[np.uint8]:
    """Pixels (H, W) farther from ``model`` (H, W, 3) than the table's own pixels allow."""
    h, w = inside.shape
    dist2 = _dist2(lab, model)
    on_table = cv2.resize(table.view(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
    sample = dist2[::2, ::2][on_table[::2, ::2]]
    spread = float(np.sqrt(np.median(sample))) if sample.size else 0.0
    thr = s.contrast * _MAD_TO_SIGMA * spread + s.contrast_floor
    fg = (dist2 > np.float32(thr * thr)) & (inside > 0)
    if s.edge_fraction > 0:  # not in the blurred tail of a strong item: it fattens their necks
        near = cv2.dilate(dist2, np.ones((_odd(_EDGE_WINDOW * sigma + 3),) * 2, np.uint8))
        fg &= dist2 >= np.float32(s.edge_fraction ** 2) * near
    return fg.view(np.uint8)


def _fill_holes(fg: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """``fg`` with every hole the image border cannot reach filled (a flood fill)."""
    h, w = fg.shape
    canvas = np.zeros((h + 2, w + 2), np.uint8)
    canvas[1:-1, 1:-1] = fg
    cv2.floodFill(canvas, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 2)
    return np.asarray(canvas[1:-1, 1:-1] != 2, np.uint8)


def _markers(fg: NDArray[np.uint8], window: int, s: ColorPathSettings) -> tuple[NDArray[np.int32], int]:
    """Markers 1..k: pixels whose distance to the blob edge reaches ``core_fraction`` of the
    largest in the window (capped at their blob's peak, so a small item beside a big one keeps a
    core), then grown to the nearest-core pixels within ``marker_growth`` times the core's peak:
    the watershed has no gradient to follow between same-colored touching items."""
    nb, blobs = cv2.connectedComponents(fg, connectivity=8)
    dist = np.asarray(cv2.distanceTransform(fg, cv2.DIST_L2, 5), np.float32)
    on = fg > 0
    peak = np.zeros(nb, np.float32)
    np.maximum.at(peak, np.asarray(blobs, np.intp)[on], dist[on])
    ref = np.minimum(cv2.dilate(dist, np.ones((window, window), np.uint8)),
                     np.take(peak, np.asarray(blobs, np.intp)))
    core = ((dist >= np.float32(s.core_fraction) * ref) & (dist >= 1.0)).view(np.uint8)
    # the opening cuts the 1-px chains that digitisation leaves across a neck
    k, cores = cv2.connectedComponents(cv2.morphologyEx(core, cv2.MORPH_OPEN, _K3), connectivity=4)
    markers = np.asarray(cores, np.int32)
    if k <= 1 or s.marker_growth <= 0:
        return markers, k - 1
    flat = markers.ravel()
    seeds = np.flatnonzero(flat)
    blob_of = np.zeros(k, np.intp)
    blob_of[flat[seeds]] = np.asarray(blobs, np.intp).ravel()[seeds]
    if np.bincount(blob_of[1:]).max() < 2:  # no blob holds two items: nothing to split
        return markers, k - 1
    reach = np.zeros(k, np.float32)
    np.maximum.at(reach, flat[seeds], dist.ravel()[seeds])
    gap, nearest = cv2.distanceTransformWithLabels((markers == 0).view(np.uint8), cv2.DIST_L2, 5,
                                                   labelType=cv2.DIST_LABEL_PIXEL)
    owner = np.take(np.concatenate([[0], flat[seeds]]).astype(np.int32), nearest)  # raster order
    grown = on & (gap <= np.take(reach * np.float32(s.marker_growth), owner))
    return np.where(grown, owner, 0).astype(np.int32), k - 1


def _stand_out(ws: NDArray[np.int32], n: int, lab: NDArray[np.float32], model: NDArray[np.float32],
               band: int, inside: NDArray[np.uint8]) -> NDArray[np.float64]:
    """Per label 0..n-1 of ``ws``: its mean color's distance from the table's just around it over
    that from the model's under it (every other pixel): ~1 for items, low for shading patches."""
    labels = ws.astype(np.float32)
    owner = cv2.dilate(labels, np.ones((band, band), np.uint8))[::2, ::2].astype(np.intp)
    ring = ((cv2.dilate(labels, _K5)[::2, ::2] == 0) & (owner > 0) & (inside[::2, ::2] > 0)).ravel()
    sub, px = ws[::2, ::2].ravel().astype(np.intp), lab[::2, ::2].reshape(-1, 3)

    def mean(lbl: NDArray[np.intp], values: NDArray[np.float32]) -> NDArray[np.float64]:
        count = np.maximum(np.bincount(lbl, minlength=n), 1)
        return np.stack([np.bincount(lbl, values[:, c], n) / count for c in range(3)], axis=1)

    inner = mean(sub, px)
    around = mean(owner.ravel()[ring], px[ring])
    under = mean(sub, model[::2, ::2].reshape(-1, 3))
    return np.asarray(np.linalg.norm(inner - around, axis=1)
                      / np.maximum(np.linalg.norm(inner - under, axis=1), 1e-6), np.float64)


def color_regions(bgr: NDArray[np.uint8], *, settings: ColorPathSettings | None = None,
                  within: NDArray[np.bool_] | None = None) -> tuple[NDArray[np.int32], int]:
    """The items of a flat scene from color: a label image and their number.

    Parameters
    ----------
    bgr : (H, W, 3) uint8 BGR image.
    settings : the thresholds (default :class:`ColorPathSettings`).
    within : optional (H, W) bool mask (a table's extent); outside it all is background.

    Returns
    -------
    labels : (H, W) int32, 0 background and 1..n the items (all 0 when nothing is found).
    n : the number of items (0 when nothing is found: never an error).
    """
    if not (isinstance(bgr, np.ndarray) and bgr.dtype == np.uint8 and bgr.ndim == 3
            and bgr.shape[2] == 3 and bgr.shape[0] > 0 and bgr.shape[1] > 0):
        raise ValidationError("bgr", describe(bgr), "an (H, W, 3) uint8 BGR image")
    if within is not None and not (isinstance(within, np.ndarray) and within.dtype == np.bool_
                                   and within.shape == bgr.shape[:2]):
        raise ValidationError("within", describe(within), f"a bool mask of shape {bgr.shape[:2]}")
    s = settings or ColorPathSettings()
    image, inside = np.ascontiguousarray(bgr), None if within is None else np.ascontiguousarray(within)
    h, w = image.shape[:2]
    none = np.zeros((h, w), np.int32), 0
    step = max(1, round(float(np.sqrt(h * w)) / s.work_size))  # integer: OpenCV's fast area path
    ww, wh = max(1, w // step), max(1, h // step)
    work = image if step == 1 else cv2.resize(image[:wh * step, :ww * step], (ww, wh),
                                              interpolation=cv2.INTER_AREA)
    win = (np.ones((wh, ww), np.uint8) if inside is None
           else np.ascontiguousarray(inside[:wh * step:step, :ww * step:step]).view(np.uint8))
    size = float(np.sqrt(ww * wh))
    sigma = s.blur_fraction * size
    work = cv2.GaussianBlur(work, (0, 0), sigma) if sigma >= 0.3 else work
    lab = np.asarray(cv2.cvtColor(work, cv2.COLOR_BGR2LAB), np.float32)
    fit = _table(lab, win, s)
    if fit is None:
        return none
    model = np.asarray(cv2.resize(fit[0], (ww, wh), interpolation=cv2.INTER_LINEAR), np.float32)
    fg = _foreground(lab, model, fit[1], win, sigma, s)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (_odd(s.opening_fraction * size),) * 2)
    fg = np.asarray(cv2.morphologyEx(_fill_holes(fg) & win, cv2.MORPH_OPEN, disc), np.uint8)
    markers, k = _markers(fg, _odd(s.core_window_fraction * size), s)
    if k == 0:
        return none
    band = _odd(2 * s.band_fraction * size)
    sure_bg = (cv2.dilate(fg, np.ones((band, band), np.uint8)) == 0) | (win == 0)
    seeds = np.where(markers > 0, markers + 1, sure_bg.view(np.uint8)).astype(np.int32)
    ws = np.maximum(np.asarray(cv2.watershed(work, seeds), np.int32) - 1, 0)  # boundaries -> 0
    areas = label_counts(ws, k + 1) * float(step * step)
    area_ref = h * w if inside is None else max(1, int(np.count_nonzero(inside)))
    keep = (areas >= s.min_area_fraction * h * w) & (areas <= s.max_area_fraction * area_ref)
    keep[0] = False
    if s.edge_contrast > 0 and keep.any():
        keep &= _stand_out(ws, k + 1, lab, model, band, win) >= s.edge_contrast
    n = int(keep.sum())
    if n == 0:
        return none
    labels = np.take(label_lut(k + 1, keep), ws)
    if labels.shape != (h, w):
        labels = np.asarray(cv2.resize(labels, (w, h), interpolation=cv2.INTER_NEAREST), np.int32)
    if inside is not None:
        labels[~inside] = 0
    return labels, n
