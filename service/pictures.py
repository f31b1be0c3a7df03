"""Pictures of detections: each box with its track id, class and score, distance and state.

One drawing for every place that shows detections (``predict``, the demo, the service's
``annotated`` key), so they read alike: the label is ``#id class score distance`` and a dot
at its start gives the state (:data:`STATE_COLORS`), explained by a legend in the corner.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from models.metadata import UNKNOWN
from segmentation.annotate import annotate
from service.detections import Detections, MotionState

__all__ = ["STATE_COLORS", "detection_picture", "detection_texts"]

#: BGR color of each motion state's dot (green static, red dynamic, grey not yet decided)
STATE_COLORS: dict[str, tuple[int, int, int]] = {
    MotionState.STATIC.value: (60, 200, 60),
    MotionState.DYNAMIC.value: (40, 40, 230),
    MotionState.UNKNOWN.value: (170, 170, 170),
}
_UNTRACKED_COLORS = 7  # palette offset of untracked boxes (by index): apart from low track ids
_LEGEND_PAD = 4  # px around the legend's text
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_REFERENCE_WIDTH = 640.0  # font sizes are tuned at this width and scale with it


def detection_texts(det: Detections) -> list[str]:
    """``#id class score distance`` per detection (``#-`` untracked, no score for
    ``unknown``, ``-`` for no distance)."""
    out = []
    for tid, name, score, dist in zip(det.track_ids.tolist(), det.class_names, det.scores.tolist(),
                                      det.distances.tolist(), strict=True):
        ident = f"#{tid}" if tid >= 0 else "#-"
        what = name if name == UNKNOWN else f"{name} {score:.2f}"
        where = "-" if math.isnan(dist) else f"{dist:.2f} m"
        out.append(f"{ident} {what} {where}")
    return out


def detection_picture(bgr: NDArray[np.uint8], det: Detections, *, legend: bool = True,
                      ) -> NDArray[np.uint8]:
    """A copy of ``bgr`` with ``det`` drawn (labels never hide each other) and, with
    ``legend``, the state colors explained in the bottom-left corner."""
    marks = [STATE_COLORS.get(s, STATE_COLORS[MotionState.UNKNOWN.value]) for s in det.states]
    # a box's color follows its track; untracked boxes get colors of their own
    colors = [t if t >= 0 else _UNTRACKED_COLORS + i for i, t in enumerate(det.track_ids.tolist())]
    img = annotate(bgr, det.boxes, texts=detection_texts(det), color_ids=colors, marks=marks)
    if legend:
        _draw_legend(img)
    return img


def _draw_legend(img: NDArray[np.uint8]) -> None:
    """The state colors as dots with their names, on a white strip at the bottom left."""
    scale = img.shape[1] / _REFERENCE_WIDTH
    font = 0.4 * scale
    thick = max(1, round(scale))
    items = list(STATE_COLORS.items())
    (_, th), base = cv2.getTextSize("static", _FONT, font, thick)
    r = max(2, th // 2)
    widths = [cv2.getTextSize(name, _FONT, font, thick)[0][0] for name, _ in items]
    total = sum(w + 2 * r + 3 * _LEGEND_PAD for w in widths) + _LEGEND_PAD
    h = th + base + 2 * _LEGEND_PAD
    y0 = img.shape[0] - h
    cv2.rectangle(img, (0, y0), (min(img.shape[1] - 1, total), img.shape[0] - 1), (255, 255, 255),
                  cv2.FILLED)
    x = _LEGEND_PAD
    for (name, color), w in zip(items, widths, strict=True):
        cy = y0 + h // 2
        cv2.circle(img, (x + r, cy), r, color, cv2.FILLED)
        cv2.circle(img, (x + r, cy), r, (0, 0, 0), 1)
        x += 2 * r + _LEGEND_PAD
        cv2.putText(img, name, (x, y0 + _LEGEND_PAD + th), _FONT, font, (0, 0, 0), thick, cv2.LINE_AA)
        x += w + 2 * _LEGEND_PAD
