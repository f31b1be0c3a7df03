"""Class reuse for crops that have not changed: a still object is not classified again.

A robot looking at a table sends the same objects frame after frame.  Per source, the
memory keeps the last frame's classified crops with their boxes; a new region whose box
overlaps a remembered one at ``min_box_iou`` or more and whose crop differs from it by at
most ``max_mean_abs_diff`` grey levels (mean over the crop's pixels and channels) takes the
remembered class and score instead of a network call.  A reused answer is re-checked by the
network at the latest after ``max_age_frames`` frames, so a slow change (lighting, an object
swapped by an identical-looking one in the same place) is caught within a bounded time.  The
label of a still object is therefore stable across frames as well as cheaper.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError

__all__ = ["CropMemory", "CropMemorySettings", "Recalled"]


@dataclass(frozen=True, slots=True, kw_only=True)
class CropMemorySettings:
    """When a crop counts as unchanged (see the module docstring)."""

    enabled: bool = True
    """Reuse the class of unchanged crops; off classifies every crop of every frame."""
    min_box_iou: float = 0.9
    """Box overlap with a remembered crop's box; lower reuses more across small box jitter
    and risks reusing a neighbour's class when objects move."""
    max_mean_abs_diff: float = 4.0
    """Mean absolute difference (grey levels, 0-255) between the crops; higher reuses more
    under sensor noise and flicker, and may keep a class through a real change."""
    max_age_frames: int = 30
    """Frames after which a reused answer is classified again; higher saves more calls and
    takes longer to notice a slow change (one second at 30 Hz)."""

    def __post_init__(self) -> None:
        if not 0.0 < self.min_box_iou <= 1.0:
            raise ValidationError("min_box_iou", self.min_box_iou, "0 < iou <= 1")
        if not 0.0 <= self.max_mean_abs_diff <= 255.0:
            raise ValidationError("max_mean_abs_diff", self.max_mean_abs_diff, "0 to 255 grey levels")
        if self.max_age_frames < 1:
            raise ValidationError("max_age_frames", self.max_age_frames, "an integer >= 1")


@dataclass(frozen=True, slots=True)
class _Entry:
    """One source's remembered crops: boxes (m, 4) x, y, w, h; crops (m, S, S, 3) uint8;
    class ids (m,), names, scores (m,) and the age (m,) in frames since each was classified."""

    boxes: NDArray[np.int32]
    crops: NDArray[np.uint8]
    class_ids: NDArray[np.int32]
    names: tuple[str, ...]
    scores: NDArray[np.float32]
    ages: NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class Recalled:
    """What the memory knows of a frame's n crops: ``source`` (n,) int64, the remembered
    crop each takes its class from, -1 where it must be classified; and that crop's class
    id, name, score, age and pixels ``reference`` (n, S, S, 3), meaningful where
    ``source >= 0``.  Later frames are compared with the crop that was classified, so a slow
    drift does not creep past the threshold one small step at a time."""

    source: NDArray[np.int64]
    class_ids: NDArray[np.int32]
    names: tuple[str, ...]
    scores: NDArray[np.float32]
    ages: NDArray[np.int64]
    reference: NDArray[np.uint8]

    @property
    def missing(self) -> NDArray[np.int64]:
        """Indices of the crops that need the network."""
        return np.flatnonzero(self.source < 0)


def box_iou_matrix(a: NDArray[np.int32], b: NDArray[np.int32]) -> NDArray[np.float64]:
    """IoU of every box of ``a`` (n, 4) with every box of ``b`` (m, 4), boxes x, y, w, h."""
    a = a.astype(np.float64)
    b = b.astype(np.float64)
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 0] + a[:, None, 2], b[None, :, 0] + b[None, :, 2])
    y1 = np.minimum(a[:, None, 1] + a[:, None, 3], b[None, :, 1] + b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    union = (a[:, 2] * a[:, 3])[:, None] + (b[:, 2] * b[:, 3])[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


class CropMemory:
    """Per-source memory of classified crops.  Thread-safe across sources."""

    def __init__(self, settings: CropMemorySettings | None = None) -> None:
        self.settings = settings or CropMemorySettings()
        self._entries: dict[str, _Entry] = {}
        self._lock = threading.Lock()

    def recall(self, source: str, boxes: NDArray[np.int32], crops: NDArray[np.uint8]) -> Recalled:
        """Which of ``crops`` (n, S, S, 3) with ``boxes`` (n, 4) are unchanged since the
        source's last frame, and the class each of those had."""
        n = len(boxes)
        none = Recalled(np.full(n, -1, np.int64), np.full(n, -1, np.int32), ("",) * n,
                        np.zeros(n, np.float32), np.zeros(n, np.int64), crops)
        with self._lock:
            entry = self._entries.get(source)
        s = self.settings
        if not s.enabled or entry is None or n == 0 or len(entry.boxes) == 0 \
                or entry.crops.shape[1:] != crops.shape[1:]:
            return none
        iou = box_iou_matrix(boxes, entry.boxes)
        best = np.argmax(iou, axis=1)
        cand = (iou[np.arange(n), best] >= s.min_box_iou) & (entry.ages[best] + 1 < s.max_age_frames)
        idx = np.flatnonzero(cand)
        if len(idx):
            diff = np.abs(crops[idx].astype(np.int16) - entry.crops[best[idx]].astype(np.int16))
            same = diff.reshape(len(idx), -1).mean(axis=1) <= s.max_mean_abs_diff
            cand[idx[~same]] = False
        # two new crops may not take one remembered answer: the better overlap keeps it
        src = np.where(cand, best, -1).astype(np.int64)
        taken: dict[int, int] = {}
        for i in np.flatnonzero(cand).tolist():
            j = int(src[i])
            if j in taken and iou[taken[j], j] >= iou[i, j]:
                src[i] = -1
                continue
            if j in taken:
                src[taken[j]] = -1
            taken[j] = i
        ok = src >= 0
        at = np.where(ok, src, 0)
        return Recalled(src, np.where(ok, entry.class_ids[at], -1).astype(np.int32),
                        tuple(entry.names[k] if k >= 0 else "" for k in src.tolist()),
                        np.where(ok, entry.scores[at], 0).astype(np.float32),
                        np.where(ok, entry.ages[at] + 1, 0).astype(np.int64),
                        np.where(ok[:, None, None, None], entry.crops[at], crops))

    def remember(self, source: str, boxes: NDArray[np.int32], recalled: Recalled,
                 class_ids: NDArray[np.int32], names: tuple[str, ...],
                 scores: NDArray[np.float32]) -> None:
        """Keep this frame's boxes and answers, with the crops they were classified from
        (``recalled.reference``) and their ages (0 where the network answered now)."""
        if not self.settings.enabled:
            return
        entry = _Entry(np.array(boxes, np.int32), np.array(recalled.reference, np.uint8),
                       np.array(class_ids, np.int32), tuple(names), np.array(scores, np.float32),
                       np.array(recalled.ages, np.int64))
        with self._lock:
            self._entries[source] = entry

    def forget(self, source: str) -> None:
        """Drop what is remembered of ``source``."""
        with self._lock:
            self._entries.pop(source, None)
