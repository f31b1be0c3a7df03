"""Merging fragments: small watershed regions that are pieces of the region around them.

Patchy depth (dark or shiny surfaces) and creases can seed a second marker inside one
object; the watershed then returns a small piece beside the object's main region.  A region
is such a fragment when it is much smaller than a neighbour that surrounds much of it and
has that neighbour's colour where they meet; it is merged into that neighbour (smallest
first) and the watershed line between them is closed.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from segmentation.regions import label_counts, label_lut, relabel

__all__ = ["merge_fragments"]

_K3 = np.ones((3, 3), np.uint8)
_RING_PX = 3  # outline examined around a candidate fragment (beyond the 1-px watershed line)
_GRID = 2  # region sizes and boxes are taken on every second pixel (only ratios depend on them)
_LAB_SCALE = np.array([100.0 / 255.0, 1.0, 1.0])  # 8-bit Lab to L in 0-100, a and b as they are


def merge_fragments(labels: NDArray[np.int32], watershed: NDArray[np.int32], bgr: NDArray[np.uint8], *,
                    max_area_ratio: float, min_shared: float, max_lab_distance: float,
                    n: int | None = None) -> NDArray[np.int32]:
    """``labels`` (regions 1..n, 0 elsewhere) with fragments merged, relabelled 1..m.

    ``watershed`` is the output ``labels`` came from (its -1 lines count as nobody's
    outline), ``bgr`` the image it ran on; ``n`` is the largest label, when the caller knows it.  The
    inputs are not modified (``labels`` itself is returned when nothing is merged).
    """
    n = int(labels.max(initial=0)) if n is None else n
    if n < 2 or max_area_ratio <= 0:
        return labels
    # sizes and boxes on every second pixel: only ratios and search windows depend on them
    grid = np.ascontiguousarray(labels[::_GRID, ::_GRID])
    areas = label_counts(grid, n + 1)
    areas[0] = 0
    candidates = [i for i in (np.argsort(areas[1:], kind="stable") + 1).tolist()
                  if 0 < areas[i] <= max_area_ratio * int(areas.max())]
    if not candidates:
        return labels
    slices = list(ndimage.find_objects(grid, max_label=n))
    out = labels
    merged: list[int] = []
    h, w = out.shape
    pad = _RING_PX + _GRID
    for i in candidates:
        sl = slices[i - 1]
        if sl is None or areas[i] == 0 or areas[i] > max_area_ratio * int(areas.max()):
            continue
        y0, y1 = max(sl[0].start * _GRID - pad, 0), min(sl[0].stop * _GRID + pad, h)
        x0, x1 = max(sl[1].start * _GRID - pad, 0), min(sl[1].stop * _GRID + pad, w)
        sub = out[y0:y1, x0:x1]
        mask = sub == i
        ring = (cv2.dilate(mask.view(np.uint8), _K3, iterations=_RING_PX) > 0) & ~mask
        line_px = watershed[y0:y1, x0:x1] == -1
        ring &= ~line_px
        around = sub[ring]
        if around.size == 0:
            continue
        counts = np.bincount(around, minlength=n + 1)  # background (0) counts against all
        j = int(np.argmax(counts[1:])) + 1
        if (counts[j] < min_shared * around.size
                or areas[i] > max_area_ratio * areas[j]
                or _lab_distance(bgr[y0:y1, x0:x1], mask, ring & (sub == j)) > max_lab_distance):
            continue
        if out is labels:  # the first merge: from here on, work on a copy
            out = labels.copy()
            sub = out[y0:y1, x0:x1]
        line = (line_px & (cv2.dilate(mask.view(np.uint8), _K3) > 0)
                & (cv2.dilate((sub == j).view(np.uint8), _K3) > 0))
        sub[mask | line] = j  # a view into ``out``
        merged.append(i)
        areas[j] += areas[i]
        areas[i] = 0
        sj = slices[j - 1]
        if sj is not None:
            slices[j - 1] = (slice(min(sj[0].start, sl[0].start), max(sj[0].stop, sl[0].stop)),
                             slice(min(sj[1].start, sl[1].start), max(sj[1].stop, sl[1].stop)))
    if out is labels:
        return labels
    alive = np.ones(n + 1, bool)
    alive[0] = False
    alive[merged] = False
    return relabel(label_lut(n + 1, alive), out)


def _lab_distance(bgr: NDArray[np.uint8], a: NDArray[np.bool_], b: NDArray[np.bool_]) -> float:
    """Euclidean Lab distance between the mean colours of two pixel sets of ``bgr``."""
    if not a.any() or not b.any():
        return float("inf")
    means = np.stack([bgr[a].mean(axis=0), bgr[b].mean(axis=0)])
    lab = cv2.cvtColor(np.round(means).astype(np.uint8).reshape(2, 1, 3), cv2.COLOR_BGR2Lab)
    lab_f = np.asarray(lab, np.float64).reshape(2, 3) * _LAB_SCALE  # OpenCV's 8-bit L is 0-255
    return float(np.linalg.norm(lab_f[0] - lab_f[1]))
