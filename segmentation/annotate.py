"""Pictures of results: boxes, labels and distances drawn on a copy of the color image."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError, describe

__all__ = ["annotate", "colorize_depth", "encode_jpeg", "encode_png", "palette"]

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
) -> NDArray[np.uint8]:
    """A copy of ``bgr`` with each box (x, y, w, h) drawn, its text above it, masks tinted.

    ``labels`` (optional) is a label image (region i = i + 1) whose masks are tinted;
    ``color_ids`` picks each box's color (e.g. a track id) so colors stay stable over time.
    """
    if not isinstance(bgr, np.ndarray) or bgr.dtype != np.uint8 or bgr.ndim != 3:
        raise ValidationError("image", describe(bgr), "an (H, W, 3) uint8 BGR image")
    b = np.asarray(boxes, dtype=np.int64).reshape(-1, 4)
    n = len(b)
    if texts is not None and len(texts) != n:
        raise ValidationError("texts", f"{len(texts)} texts", f"one per box ({n})")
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
        if texts is not None and texts[i]:
            (tw, th), base = cv2.getTextSize(texts[i], _FONT, font, max(1, thick // 2))
            ty = max(y, th + base + 2)
            cv2.rectangle(out, (x, ty - th - base - 2), (x + tw + 4, ty), c, cv2.FILLED)
            cv2.putText(out, texts[i], (x + 2, ty - base), _FONT, font, (0, 0, 0),
                        max(1, thick // 2), cv2.LINE_AA)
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
