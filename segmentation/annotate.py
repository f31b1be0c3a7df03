"""Pictures of results: boxes, labels and distances drawn on a copy of the color image."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError, describe

__all__ = ["annotate", "colorize_depth", "encode_jpeg", "encode_png", "palette", "place_labels"]

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_MASK_ALPHA = 0.35  # mask tint opacity: visible without hiding the object
_PALETTE_SIZE = 64  # distinct box colors; ids (track ids, even -1) pick one modulo this
_REFERENCE_WIDTH = 640.0  # line widths and font sizes are tuned at this width and scale with it


def palette(n: int) -> NDArray[np.uint8]:
    """n distinct BGR colors (golden-angle hues), stable for a given index."""
    hues = (np.arange(n) * 137.508) % 180
    hsv = np.stack([hues, np.full(n, 200), np.full(n, 255)], axis=1).astype(np.uint8)
    return np.asarray(cv2.cvtColor(hsv[None], cv2.COLOR_HSV2BGR)[0], dtype=np.uint8)


def annotate(
    bgr: NDArray[np.uint8], boxes: NDArray[np.integer[Any]] | Sequence[Sequence[int]], *,
    texts: Sequence[str] | None = None, labels: NDArray[np.int32] | None = None,
    color_ids: Sequence[int] | None = None,
    marks: Sequence[tuple[int, int, int] | None] | None = None,
) -> NDArray[np.uint8]:
    """A copy of ``bgr`` with each box (x, y, w, h) drawn, its text beside it, masks tinted.

    ``labels`` (optional) is a label image (region i = i + 1) whose masks are tinted;
    ``color_ids`` picks each box's color (e.g. a track id) so colors stay stable over time;
    ``marks`` (one BGR color or None per box) draws a filled dot at the start of each label
    (e.g. static green, dynamic red).  Labels never cover one another: each goes above its box
    if there is room, else inside its top, else below it, else it is moved down past the
    labels already placed (see :func:`place_labels`).
    """
    if not isinstance(bgr, np.ndarray) or bgr.dtype != np.uint8 or bgr.ndim != 3:
        raise ValidationError("image", describe(bgr), "an (H, W, 3) uint8 BGR image")
    b = np.asarray(boxes, dtype=np.int64).reshape(-1, 4)
    n = len(b)
    if texts is not None and len(texts) != n:
        raise ValidationError("texts", f"{len(texts)} texts", f"one per box ({n})")
    if marks is not None and len(marks) != n:
        raise ValidationError("marks", f"{len(marks)} marks", f"one per box ({n})")
    ids = list(range(n)) if color_ids is None else [int(c) % _PALETTE_SIZE for c in color_ids]
    colors = palette(_PALETTE_SIZE)
    out = bgr.copy()
    if labels is not None and n:
        tint = out.copy()
        on = labels > 0
        lut = np.zeros((n + 1, 3), np.uint8)
        lut[1:] = colors[ids]
        tint[on] = lut[np.clip(labels[on], 0, n)]
        out = np.asarray(cv2.addWeighted(out, 1 - _MASK_ALPHA, tint, _MASK_ALPHA, 0), np.uint8)
    scale = out.shape[1] / _REFERENCE_WIDTH
    thick = max(1, round(2 * scale))
    font = 0.45 * scale
    for i, (x, y, w, h) in enumerate(b.tolist()):
        c = tuple(int(v) for v in colors[ids[i]])
        cv2.rectangle(out, (x, y), (x + w - 1, y + h - 1), c, thick)
    if texts is None:
        return out
    text_thick = max(1, thick // 2)
    sizes = []
    for i, t in enumerate(texts):
        (tw, th), base = cv2.getTextSize(t, _FONT, font, text_thick) if t else ((0, 0), 0)
        dot = th + 2 if marks is not None and marks[i] is not None and t else 0
        sizes.append((tw + 4 + dot, th + base + 2) if t else (0, 0))
    spots = place_labels(b, sizes, out.shape[:2])
    for i, t in enumerate(texts):
        if not t:
            continue
        lx, ly = spots[i]
        lw, lh = sizes[i]
        c = tuple(int(v) for v in colors[ids[i]])
        cv2.rectangle(out, (lx, ly), (lx + lw, ly + lh), c, cv2.FILLED)
        tx = lx + 2
        mark = marks[i] if marks is not None else None
        if mark is not None:
            r = max(2, (lh - 4) // 2)
            cv2.circle(out, (tx + r, ly + lh // 2), r, tuple(int(v) for v in mark), cv2.FILLED)
            cv2.circle(out, (tx + r, ly + lh // 2), r, (0, 0, 0), 1)
            tx += 2 * r + 3
        (_, th), base = cv2.getTextSize(t, _FONT, font, text_thick)
        cv2.putText(out, t, (tx, ly + lh - base - 1), _FONT, font, (0, 0, 0), text_thick, cv2.LINE_AA)
    return out


def _overlaps(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    return a[0] < b[0] + b[2] and b[0] < a[0] + a[2] and a[1] < b[1] + b[3] and b[1] < a[1] + a[3]


def place_labels(boxes: NDArray[np.int64], sizes: Sequence[tuple[int, int]],
                 shape: tuple[int, int]) -> list[tuple[int, int]]:
    """Top-left corners for labels of ``sizes`` (w, h) next to ``boxes`` (n, 4) x, y, w, h in
    an image of ``shape`` (H, W), such that no two labels overlap.

    Boxes are taken top to bottom; each label goes to the first free spot of: above its box,
    inside its top edge, below it; when all three are taken, it moves down from above its box
    in steps of its own height until it is free (the lowest spot inside the image otherwise).
    """
    height, width = shape
    placed: list[tuple[int, int, int, int]] = []
    out: list[tuple[int, int]] = [(0, 0)] * len(sizes)
    for i in sorted(range(len(sizes)), key=lambda k: (int(boxes[k][1]), int(boxes[k][0]))):
        lw, lh = sizes[i]
        if lw == 0:
            continue
        x, y, _, h = (int(v) for v in boxes[i])
        lx = min(max(0, x), max(0, width - lw - 1))
        tries = [y - lh - 1, y, y + h + 1]
        tries += [y - lh - 1 + k * (lh + 1) for k in range(1, max(1, height // max(1, lh + 1)) + 1)]
        spot = None
        for ty in tries:
            ty = min(max(0, ty), max(0, height - lh - 1))
            rect = (lx, ty, lw + 1, lh + 1)
            if not any(_overlaps(rect, p) for p in placed):
                spot = rect
                break
        if spot is None:
            spot = (lx, min(max(0, y - lh - 1), max(0, height - lh - 1)), lw + 1, lh + 1)
        placed.append(spot)
        out[i] = (spot[0], spot[1])
    return out


def colorize_depth(depth: NDArray[np.float32], *, max_m: float = 5.0) -> NDArray[np.uint8]:
    """Depth in metres as a TURBO-colored BGR image; no reading is black."""
    d = np.nan_to_num(np.asarray(depth, np.float32), nan=0.0)
    scaled = np.clip(d / max_m * 255.0, 0, 255).astype(np.uint8)
    out = np.asarray(cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO), np.uint8)
    out[~(d > 0)] = 0
    return out


def encode_jpeg(image: NDArray[np.uint8], *, quality: int) -> bytes | None:
    """``image`` (BGR) as JPEG bytes at ``quality`` (1-100), or None if OpenCV cannot encode it."""
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    return buf.tobytes() if ok else None


def encode_png(image: NDArray[Any]) -> bytes | None:
    """``image`` (8-bit BGR or gray, or 16-bit) as PNG bytes, or None if OpenCV cannot encode it."""
    ok, buf = cv2.imencode(".png", image)
    return buf.tobytes() if ok else None
