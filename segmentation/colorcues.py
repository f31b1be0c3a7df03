"""Color cues of the ``rgbd`` preset: objects where depth is missing (black, shiny, far).

The support surface's color is modelled robustly (median and MAD in Lab over a sample of its
pixels); missing-depth blobs far from it, ringed by the support, become object markers.
Colors are read on the depth-analysis grid as area means of the working image, computed only
for the pixels examined.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.regions import label_lut, relabel

__all__ = ["block_colors", "color_markers", "color_outliers"]

_K3 = np.ones((3, 3), np.uint8)
_COLOR_SAMPLES = 2000  # support pixels sampled for its color model
_MAD_TO_SIGMA = 1.4826  # median absolute deviation to standard deviation (normal data)
_RING = 4  # pixels of the ring examined around a color-cue blob
_COLOR_FLOOR = 2.0  # Lab units added to the spread so a flat-colored table is not oversensitive
_MIN_SUPPORT = 50  # support pixels needed for a color model


def color_markers(bgr: NDArray[np.uint8], step: int, support: NDArray[np.bool_],
                  holes: NDArray[np.bool_], fg: NDArray[np.uint8], *, min_area: int,
                  color_distance: float, ring_support: float,
                  ) -> tuple[NDArray[np.int32], int, NDArray[np.bool_]]:
    """Markers where depth is missing and the color is not the support's (black, shiny objects)."""
    # specks and 1-px bands of missing depth cannot seed an object (the opening below would
    # erase them) and lie inside the watershed's band anyway: skip their color test
    opened = np.asarray(cv2.morphologyEx(holes.view(np.uint8), cv2.MORPH_OPEN, _K3), np.uint8)
    # beside the depth foreground (not a new object) or touching the border (the world
    # beyond the sensor's range): never a cue, so not worth a color test
    opened[cv2.dilate(fg, _K3, iterations=2) > 0] = 0
    blobs = _off_border(opened)
    cue = color_outliers(bgr, step, support, blobs, color_distance=color_distance)
    if not cue.any():
        return np.zeros(cue.shape, np.int32), 0, cue
    cue_u8 = cv2.morphologyEx(cue.astype(np.uint8), cv2.MORPH_OPEN, _K3)
    cue_u8[cv2.dilate(fg, _K3, iterations=2) > 0] = 0  # beside depth foreground: not a new object
    nc, cmarks, stats, _ = cv2.connectedComponentsWithStats(cv2.erode(cue_u8, _K3), connectivity=8)
    big = stats[:, cv2.CC_STAT_AREA] >= max(1, min_area // 2)
    big[0] = False
    on_support = support | (fg > 0)
    h, w = cue.shape
    for i in np.flatnonzero(big):  # one pass per candidate blob, not per pixel
        x, y, bw, bh = (int(v) for v in stats[i, :4])
        if x == 0 or y == 0 or x + bw == w or y + bh == h:
            big[i] = False  # at the border: most likely the world beyond the sensor's range
            continue
        x0, y0 = max(x - _RING, 0), max(y - _RING, 0)
        x1, y1 = min(x + bw + _RING, w), min(y + bh + _RING, h)
        blob = (cmarks[y0:y1, x0:x1] == i).astype(np.uint8)
        ring = (cv2.dilate(blob, _K3, iterations=_RING) > 0) & (blob == 0) & ~cue[y0:y1, x0:x1]
        if ring.sum() == 0 or on_support[y0:y1, x0:x1][ring].mean() < ring_support:
            big[i] = False
    return relabel(label_lut(nc, big), np.asarray(cmarks, np.int32)), int(big.sum()), cue


def _off_border(mask: NDArray[np.uint8]) -> NDArray[np.bool_]:
    """The blobs of ``mask`` that do not touch the image border."""
    n, lab = cv2.connectedComponents(mask, connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    keep = np.ones(n, bool)
    keep[0] = False
    keep[np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])] = False
    return np.asarray(keep[lab])


def block_colors(bgr: NDArray[np.uint8], flat: NDArray[np.intp], grid_w: int,
                  step: int) -> NDArray[np.uint8]:
    """Mean color (1, N, 3) of the ``step`` x ``step`` blocks of ``bgr`` behind the given flat
    indices of the depth-analysis grid (an area downscale, computed only where it is needed).
    One row, not one column: OpenCV converts an (N, 1, 3) image row by row, 10x slower."""
    if step == 1:
        return np.ascontiguousarray(bgr.reshape(1, -1, 3)[:, flat])
    h, w = bgr.shape[:2]
    ys, xs = np.divmod(flat, grid_w)
    ys, xs = ys * step, xs * step
    pixels = bgr.reshape(-1, 3)
    total = np.zeros((len(flat), 3), np.int32)
    for dy in range(step):
        row = np.minimum(ys + dy, h - 1) * w
        for dx in range(step):
            total += np.take(pixels, row + np.minimum(xs + dx, w - 1), axis=0)
    n = step * step
    return ((total + n // 2) // n).astype(np.uint8).reshape(1, -1, 3)


def color_outliers(bgr: NDArray[np.uint8], step: int, support: NDArray[np.bool_],
                   candidates: NDArray[np.bool_], *, color_distance: float) -> NDArray[np.bool_]:
    """Candidate pixels (depth-analysis grid) whose Lab color is far (robustly) from the
    support surface's color; ``bgr`` is the working image, ``step`` the grid's stride.

    Only the sampled support pixels and the candidates are converted to Lab.
    """
    flat_support = np.flatnonzero(support)
    if len(flat_support) < _MIN_SUPPORT or not candidates.any():
        return np.zeros(candidates.shape, bool)
    flat_cand = np.flatnonzero(candidates)
    every = max(1, len(flat_support) // _COLOR_SAMPLES)
    picked = np.concatenate([flat_support[::every], flat_cand])
    pixels = block_colors(bgr, picked, support.shape[1], step)
    lab = np.asarray(cv2.cvtColor(pixels, cv2.COLOR_BGR2Lab), np.uint8).reshape(-1, 3).astype(np.float32)
    n_sample = len(picked) - len(flat_cand)
    sample, cand = lab[:n_sample], lab[n_sample:]
    med = np.median(sample, axis=0)
    mad = np.median(np.abs(sample - med), axis=0) * np.float32(_MAD_TO_SIGMA) + np.float32(_COLOR_FLOOR)
    dist = (np.abs(cand - med) / mad).max(axis=1)
    out = np.zeros(candidates.shape, bool)
    out.reshape(-1)[flat_cand[dist > color_distance]] = True
    return out
