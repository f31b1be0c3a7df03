"""Looking at generated frames: colourised depth, label overlays and a PNG dump."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.settings import make_dirs
from segmentation.synthetic.config import SceneConfig
from segmentation.synthetic.sequence import generate_sequence

__all__ = ["colorize_depth", "dump_preview", "overlay_labels"]

HOLE_BGR = (0, 0, 0)
"""Colour of depth holes (NaN) in the colourised depth."""
OVERLAY_ALPHA = 0.45
"""Opacity of label colours over the colour image."""
GOLDEN_HUE_STEP = 0.618033988749895
"""Hue step between consecutive labels (well spread for any count)."""


def colorize_depth(depth: NDArray[np.float32], *, near: float | None = None,
                   far: float | None = None) -> NDArray[np.uint8]:
    """BGR visualisation of metric depth (TURBO colormap, near = red), holes black."""
    valid = np.isfinite(depth) & (depth > 0)
    lo = near if near is not None else (float(np.percentile(depth[valid], 1)) if valid.any()
                                        else 0.0)
    hi = far if far is not None else (float(np.percentile(depth[valid], 99)) if valid.any()
                                      else 1.0)
    scaled = np.clip((np.where(valid, depth, hi) - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
    img = cv2.applyColorMap((255 - scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[~valid] = HOLE_BGR
    return np.asarray(img, dtype=np.uint8)


def overlay_labels(color: NDArray[np.uint8], labels: NDArray[np.int32]) -> NDArray[np.uint8]:
    """``color`` with each label tinted in its own hue and outlined."""
    out = color.astype(np.float32)
    n = int(labels.max()) if labels.size else 0
    for k in range(1, n + 1):
        sel = labels == k
        hue = int(((k * GOLDEN_HUE_STEP) % 1.0) * 179)
        hsv = np.array([[[hue, 255, 255]]], dtype=np.uint8)
        tint = np.asarray(cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR), dtype=np.uint8)[0, 0]
        out[sel] = (1 - OVERLAY_ALPHA) * out[sel] + OVERLAY_ALPHA * tint.astype(np.float32)
        contours, _ = cv2.findContours(sel.astype(np.uint8), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, tuple(float(c) for c in tint), 1)
    return np.clip(out, 0, 255).astype(np.uint8)


def dump_preview(out_dir: str | Path, *, seed: int, config: SceneConfig | None = None,
                 every: int = 1) -> list[Path]:
    """Write color / depth / labels PNGs and truth JSON of every ``every``-th frame."""
    out = make_dirs(out_dir)
    written: list[Path] = []
    for frame, truth in generate_sequence(config, seed=seed):
        if truth.frame_index % max(every, 1):
            continue
        stem = out / f"seed{seed:04d}_f{truth.frame_index:03d}"
        color = frame.bgr()
        panel = np.hstack([color, colorize_depth(frame.depth),
                           overlay_labels(color, truth.labels)])
        paths = [stem.with_name(stem.name + "_color.png"), stem.with_name(stem.name + "_panel.png"),
                 stem.with_name(stem.name + "_truth.json")]
        cv2.imwrite(str(paths[0]), color)
        cv2.imwrite(str(paths[1]), panel)
        paths[2].write_text(json.dumps(truth.to_json_dict(), indent=1))
        written.extend(paths)
    return written
