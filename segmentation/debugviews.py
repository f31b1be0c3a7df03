"""Pictures of the ``rgbd`` preset's stages, to see why an object was missed.

:func:`stage_pictures` runs the preset with a debug collector and draws each stage on the
frame's color image (depth-analysis grid, scaled up for viewing):

- ``1_supports``: each support surface in its own color (the dominant plane red);
- ``2_components``: what became of each 3D component: objects (green), a support's
  structure such as table legs (blue), standing on no support (magenta), not rising above
  its support (yellow); depth steps and creases in white;
- ``3_foreground``: the object foreground, each object group in its own color;
- ``4_markers``: the watershed's markers (distance-transform cores and color cues);
- ``5_pieces``: the watershed's regions before pieces are merged into objects;
- ``6_labels``: the final regions, with their boxes.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.frame import Frame
from segmentation.objects3d import Verdict
from segmentation.regions import Regions

__all__ = ["stage_pictures"]

_SUPPORT_COLORS = np.array([(0, 0, 230), (0, 200, 0), (230, 120, 0), (0, 220, 220),
                            (220, 0, 220), (220, 220, 0)], np.uint8)  # BGR
_VERDICT_COLORS = {Verdict.OBJECT: (0, 200, 0), Verdict.STRUCTURE: (230, 120, 0),
                   Verdict.UNSUPPORTED: (220, 0, 220), Verdict.FLAT: (0, 220, 220)}
_ALPHA = 0.55  # weight of a stage's color over the image
_MIN_VIEW_WIDTH = 640  # pictures narrower than this are scaled up


def _palette(n: int) -> NDArray[np.uint8]:
    rng = np.random.default_rng(7)  # the same colors for the same labels in every picture
    pal = rng.integers(60, 256, (n + 1, 3)).astype(np.uint8)
    pal[0] = 0
    return pal


def _tint(base: NDArray[np.uint8], mask: NDArray[np.bool_], color: NDArray[np.uint8] | tuple[int, ...],
          ) -> None:
    base[mask] = (base[mask] * (1 - _ALPHA) + np.asarray(color, np.float64) * _ALPHA).astype(np.uint8)


def _labels_view(base: NDArray[np.uint8], labels: NDArray[Any]) -> NDArray[np.uint8]:
    out = (base * (1 - _ALPHA)).astype(np.uint8)
    lab = np.asarray(labels, np.int64)
    pal = _palette(int(lab.max(initial=0)))
    on = lab > 0
    out[on] = (base[on] * (1 - _ALPHA) + pal[lab[on]] * _ALPHA).astype(np.uint8)
    return out


def _scaled(img: NDArray[np.uint8], width: int) -> NDArray[np.uint8]:
    h, w = img.shape[:2]
    if w == width:
        return img
    return np.asarray(cv2.resize(img, (width, round(h * width / w)), interpolation=cv2.INTER_NEAREST),
                      np.uint8)


def stage_pictures(frame: Frame, regions: Regions, stages: dict[str, Any]) -> dict[str, NDArray[np.uint8]]:
    """BGR pictures by name (see the module docstring) from the ``stages`` a debug run of
    :func:`segmentation.rgbd.segment_rgbd` collected, and its final ``regions``."""
    out: dict[str, NDArray[np.uint8]] = {}
    width = max(frame.shape[1], _MIN_VIEW_WIDTH)
    grid = stages.get("grid_bgr")
    if grid is not None:
        base = np.ascontiguousarray(grid)
        if "supports" in stages:
            view = base.copy()
            for i, sup in enumerate(stages["supports"]):
                _tint(view, sup.mask, _SUPPORT_COLORS[i % len(_SUPPORT_COLORS)])
                ys, xs = np.nonzero(sup.mask)
                if len(ys):
                    cv2.putText(view, f"{sup.level:+.2f} m", (int(np.median(xs)), int(np.median(ys))),
                                cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
            out["1_supports"] = view
        if "verdict" in stages:
            view = base.copy()
            for v, color in _VERDICT_COLORS.items():
                _tint(view, stages["verdict"] == v, color)
            view[stages["edges"]] = 255
            out["2_components"] = view
        out["3_foreground"] = _labels_view(
            base, np.where(stages["foreground"], stages.get("groups", stages["foreground"]), 0))
        out["4_markers"] = _labels_view(base, stages["markers"])
        if "pieces" in stages:
            pieces = stages["pieces"]
            canvas = np.zeros(base.shape[:2], np.int64)
            gh, gw = pieces.shape
            win = stages.get("window_grid", (0, 0))
            canvas[win[1]:win[1] + gh, win[0]:win[0] + gw] = pieces[: base.shape[0] - win[1],
                                                                    : base.shape[1] - win[0]]
            out["5_pieces"] = _labels_view(base, canvas)
    final = _labels_view(frame.bgr(), regions.labels)
    for x, y, w, h in regions.boxes.tolist():
        cv2.rectangle(final, (x, y), (x + w - 1, y + h - 1), (255, 255, 255), 1)
    out["6_labels"] = final
    return {name: _scaled(img, width) for name, img in out.items()}
