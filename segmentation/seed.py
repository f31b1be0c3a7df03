"""The ``seed`` preset: the original student pipeline, step for step.

BGR to gray; ``THRESH_BINARY_INV + THRESH_OTSU``; opening 3x3 twice; sure background =
dilate 3 times; ``distanceTransform(L2, 5)``; sure foreground = threshold at 0.4 x max;
unknown = background - foreground; ``connectedComponents`` markers + 1 with unknown = 0;
``cv2.watershed``; contours (``RETR_TREE``, ``CHAIN_APPROX_SIMPLE``) of the watershed's
object labels; ``approxPolyDP(eps 3, closed)``; ``boundingRect``; square from the larger
side.  It works on dark objects on a bright table and on little else; it is kept to
reproduce old runs and as the baseline the ``rgbd`` preset is measured against.

Region masks are the outer (parentless) contours filled: inner contours of ``RETR_TREE``
are holes in an object, not objects, so they give no region of their own.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError, describe
from segmentation.regions import Regions, square_from_box

__all__ = ["SeedSettings", "seed_contours", "seed_markers", "seed_watershed"]

#: the original's crop margin: 75 px added around the square at 1920 px image width
ORIGINAL_MARGIN_FRACTION = 75.0 / 1920.0


@dataclass(frozen=True, slots=True, kw_only=True)
class SeedSettings:
    """Settings of the original pipeline (defaults are the original's values)."""

    foreground_fraction: float = 0.4
    """Sure foreground at this fraction of the distance-transform maximum; lower merges touching
    objects, higher loses thin ones."""
    opening_iterations: int = 2
    """Opening 3x3 iterations; more removes more speckle and more thin parts."""
    dilate_iterations: int = 3
    """Dilations giving sure background; more leaves a wider unknown band for watershed."""
    approx_epsilon: float = 3.0
    """approxPolyDP tolerance in pixels; larger gives coarser boxes."""
    margin_fraction: float = ORIGINAL_MARGIN_FRACTION
    """Crop-square margin as a fraction of image width (75 px at 1920); larger keeps more context."""

    def __post_init__(self) -> None:
        if not 0.0 < self.foreground_fraction < 1.0:
            raise ValidationError("foreground_fraction", self.foreground_fraction, "0 < f < 1")
        for name in ("opening_iterations", "dilate_iterations"):
            if getattr(self, name) < 0:
                raise ValidationError(name, getattr(self, name), "an integer >= 0")
        if self.approx_epsilon < 0:
            raise ValidationError("approx_epsilon", self.approx_epsilon, ">= 0 pixels")
        if not 0.0 <= self.margin_fraction < 0.5:
            raise ValidationError("margin_fraction", self.margin_fraction, "0 <= f < 0.5")


def _check_bgr(bgr: NDArray[Any]) -> NDArray[np.uint8]:
    if not isinstance(bgr, np.ndarray) or bgr.dtype != np.uint8 or bgr.ndim != 3 or bgr.shape[2] != 3:
        raise ValidationError("image", describe(bgr), "an (H, W, 3) uint8 BGR image")
    return np.ascontiguousarray(bgr)


def seed_markers(bgr: NDArray[np.uint8], settings: SeedSettings | None = None) -> NDArray[np.int32]:
    """The original's watershed result: int32 markers, -1 boundaries, 1 background, >1 objects."""
    s = settings or SeedSettings()
    image = _check_bgr(bgr)
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    _, thresh = cv2.threshold(gray, 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    kernel = np.ones((3, 3), np.uint8)
    opening = cv2.morphologyEx(thresh, cv2.MORPH_OPEN, kernel, iterations=s.opening_iterations)
    sure_bg = cv2.dilate(opening, kernel, iterations=s.dilate_iterations)
    dist = cv2.distanceTransform(opening, cv2.DIST_L2, 5)
    _, sure_fg_f = cv2.threshold(dist, s.foreground_fraction * float(dist.max()), 255, 0)
    sure_fg = sure_fg_f.astype(np.uint8)
    unknown = cv2.subtract(sure_bg, sure_fg)
    _, markers = cv2.connectedComponents(sure_fg)
    markers = markers + 1
    markers[unknown == 255] = 0
    return np.asarray(cv2.watershed(image.copy(), markers.astype(np.int32)), dtype=np.int32)


def seed_contours(
    markers: NDArray[np.int32], settings: SeedSettings | None = None
) -> tuple[list[NDArray[np.int32]], NDArray[np.int32]]:
    """Contours (RETR_TREE, CHAIN_APPROX_SIMPLE) of the objects, approximated, with the hierarchy.

    Returns the approximated polygons and an (n, 4) hierarchy array (next, prev, child, parent).
    """
    s = settings or SeedSettings()
    objects = (markers > 1).astype(np.uint8) * 255
    contours, hierarchy = cv2.findContours(objects, cv2.RETR_TREE, cv2.CHAIN_APPROX_SIMPLE)
    approx = [np.asarray(cv2.approxPolyDP(c, s.approx_epsilon, True), dtype=np.int32)
              for c in contours]
    hier = (np.zeros((0, 4), np.int32) if hierarchy is None
            else np.asarray(hierarchy, dtype=np.int32).reshape(-1, 4))
    return approx, hier


def seed_watershed(
    bgr: NDArray[np.uint8], *, settings: SeedSettings | None = None,
    valid_depth: NDArray[np.bool_] | None = None,
) -> Regions:
    """Segment a BGR image (no depth needed) with the original pipeline.

    One region per outer contour, in contour order; boxes are ``boundingRect`` of the
    approximated contour, squares the larger side grown by the scaled margin.
    ``valid_depth`` (optional) fills the regions' valid-depth fractions.
    """
    s = settings or SeedSettings()
    image = _check_bgr(bgr)
    h, w = image.shape[:2]
    markers = seed_markers(image, s)
    polys, hier = seed_contours(markers, s)
    outer = [p for p, hrow in zip(polys, hier, strict=True) if hrow[3] < 0]
    labels = np.zeros((h, w), np.int32)
    boxes = []
    for p in outer:
        x, y, bw, bh = cv2.boundingRect(p)
        if bw == 0 or bh == 0:
            continue
        boxes.append((x, y, bw, bh))
        cv2.drawContours(labels, [p], -1, len(boxes), thickness=cv2.FILLED)
    margin = round(s.margin_fraction * w)
    box_arr = np.asarray(boxes, np.int32).reshape(-1, 4)
    flat = labels.ravel()
    areas = np.bincount(flat, minlength=len(boxes) + 1)[1:].astype(np.int64)
    if valid_depth is None:
        vd = np.zeros(len(boxes), np.float32)
    else:
        vcount = np.bincount(flat, weights=np.asarray(valid_depth, bool).ravel(),
                             minlength=len(boxes) + 1)[1:]
        vd = (vcount / np.maximum(areas, 1)).astype(np.float32)
    regions = Regions(labels, box_arr, square_from_box(box_arr, margin=margin), areas, vd, "seed")
    keep = areas > 0  # a later polygon can cover an earlier one entirely
    return regions if bool(keep.all()) else regions.select(keep)
