"""Objects drawn as dark outlines on white (the shipped fruit data): the object's mask.

A crop of an outline drawing has the object's outline, open where the object left the
original photo.  Within the bounding box of the dark strokes, white regions cut off by the
strokes are enclosed (the inside); of those reaching the box border, the one touching it
least for its area is the inside too (the outline is open only where the photo cut it).
Used by the augmentation to keep the inside when it replaces the background, and to tint
and shade it, as the synthetic tabletop scenes render such fruits.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["outline_mask", "shade_and_tint"]
_MIN_INSIDE = 0.2
"""An open region counts as the inside only when it fills this share of the strokes' box."""


def outline_mask(image: NDArray[np.uint8], *, threshold: int = 215) -> NDArray[np.bool_] | None:
    """The object (outline and inside) of an outline-drawing crop, or None if none is found.

    Strokes are pixels darker than ``threshold`` (thin strokes of a downscaled crop are light
    grey), thickened by one pixel so that diagonal steps do not leak.
    """
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    thin = gray < threshold
    dark = cv2.dilate(thin.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    ys, xs = np.nonzero(dark)
    if len(xs) < 8:
        return None
    y0, y1, x0, x1 = int(ys.min()), int(ys.max()) + 1, int(xs.min()), int(xs.max()) + 1
    if min(y1 - y0, x1 - x0) < 8:
        return None
    sub = dark[y0:y1, x0:x1]
    n, lab, stats, _ = cv2.connectedComponentsWithStats((~sub).astype(np.uint8), connectivity=4)
    border = np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])
    touch = np.bincount(border, minlength=n)
    inside = np.zeros(n, bool)
    inside[1:] = touch[1:] == 0
    open_ = [k for k in range(1, n) if touch[k] > 0
             and stats[k, cv2.CC_STAT_AREA] >= _MIN_INSIDE * sub.size]
    if open_:
        inside[min(open_, key=lambda k: touch[k] / stats[k, cv2.CC_STAT_AREA])] = True
    region = inside[lab] & ~sub
    if not _MIN_INSIDE * sub.size <= region.sum() <= 0.95 * sub.size:
        return None
    grown = cv2.dilate(region.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=2) > 0
    mask = np.zeros(dark.shape, bool)
    mask[y0:y1, x0:x1] = region | (grown & sub)
    return mask


def shade_and_tint(image: NDArray[np.uint8], mask: NDArray[np.bool_], rng: np.random.Generator,
                   *, tint: bool) -> NDArray[np.uint8]:
    """Light the object from a random side (and, with ``tint``, colour it), strokes kept dark."""
    h, w = mask.shape
    a = rng.uniform(0, 2 * np.pi)
    gx = np.linspace(-1.0, 1.0, w, dtype=np.float32)[None, :]
    gy = np.linspace(-1.0, 1.0, h, dtype=np.float32)[:, None]
    light = 1.0 - rng.uniform(0.1, 0.45) * (0.5 + 0.5 * (np.cos(a) * gx + np.sin(a) * gy))
    factor = light[..., None] * (rng.uniform(0.25, 1.0, 3).astype(np.float32) if tint
                                 else np.ones(3, np.float32))
    out = image.astype(np.float32)
    out[mask] *= factor[mask]
    return np.clip(out, 0, 255).astype(np.uint8)
