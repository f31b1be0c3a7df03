"""Object regions found in a frame: a column data model, n regions first.

Region ``i`` (0-based) is the set of pixels where ``labels == i + 1``; 0 is background.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from segmentation.core.arrays import read_only_view
from segmentation.core.errors import ValidationError, describe

__all__ = ["Regions", "crop_square", "label_counts", "label_lut", "relabel", "square_from_box"]

IntArray = NDArray[np.int32]


def square_from_box(
    boxes: NDArray[np.integer[Any]], *, margin: int = 0
) -> NDArray[np.int32]:
    """Squares (x, y, side) from boxes (x, y, w, h): the larger side, centred, grown by ``margin``.

    ``margin`` pixels are added on every side (the original added 75 px at 1920x1080).
    The square may extend past the image border; :func:`crop_square` pads it.
    """
    b = np.asarray(boxes, dtype=np.int64).reshape(-1, 4)
    side = np.maximum(b[:, 2], b[:, 3])
    x = b[:, 0] - (side - b[:, 2]) // 2 - margin
    y = b[:, 1] - (side - b[:, 3]) // 2 - margin
    return np.stack([x, y, side + 2 * margin], axis=1).astype(np.int32)


def crop_square(image: NDArray[np.uint8], square: NDArray[np.integer[Any]] | tuple[int, int, int],
                *, size: int | None = None, pad_value: int = 0) -> NDArray[np.uint8]:
    """Cut ``square`` (x, y, side) out of ``image``, padding past the borders with ``pad_value``.

    With ``size``, the crop is resized to ``size`` x ``size`` (area interpolation when shrinking).
    """
    x, y, side = (int(v) for v in square)
    if side <= 0:
        raise ValidationError("square.side", side, "a positive side in pixels")
    h, w = image.shape[:2]
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + side, w), min(y + side, h)
    if x0 >= x1 or y0 >= y1:
        raise ValidationError("square", (x, y, side), f"a square overlapping the {w}x{h} image")
    crop = image[y0:y1, x0:x1]
    if (x0, y0, x1, y1) != (x, y, x + side, y + side):
        crop = np.asarray(cv2.copyMakeBorder(crop, y0 - y, y + side - y1, x0 - x, x + side - x1,
                                             cv2.BORDER_CONSTANT, value=(pad_value,) * 3), np.uint8)
    if size is not None and size != side:
        interp = cv2.INTER_AREA if size < side else cv2.INTER_LINEAR
        crop = np.asarray(cv2.resize(crop, (size, size), interpolation=interp), np.uint8)
    return np.ascontiguousarray(crop)


@dataclass(frozen=True, slots=True)
class Regions:
    """n object regions of one (H, W) image.

    labels: (H, W) int32, 0 = background, i + 1 = region i.
    boxes: (n, 4) int32 bounding boxes x, y, w, h.
    squares: (n, 3) int32 crop squares x, y, side (larger side + margin; may pass the border).
    areas: (n,) int64 pixel counts.
    valid_depth: (n,) float32 fraction of the region's pixels with a depth reading.
    preset: the segmentation preset that produced them.
    """

    labels: IntArray
    boxes: IntArray
    squares: IntArray
    areas: NDArray[np.int64]
    valid_depth: NDArray[np.float32]
    preset: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.labels, np.ndarray) or self.labels.ndim != 2 \
                or self.labels.dtype != np.int32:
            raise ValidationError("labels", describe(self.labels), "an (H, W) int32 label image")
        n = len(self.boxes)
        for name, arr, shape, dtype in (
            ("boxes", self.boxes, (n, 4), np.int32),
            ("squares", self.squares, (n, 3), np.int32),
            ("areas", self.areas, (n,), np.int64),
            ("valid_depth", self.valid_depth, (n,), np.float32),
        ):
            if not isinstance(arr, np.ndarray) or arr.shape != shape or arr.dtype != dtype:
                raise ValidationError(name, describe(arr), f"shape {shape} and dtype {np.dtype(dtype)}")
            object.__setattr__(self, name, read_only_view(arr))
        object.__setattr__(self, "labels", read_only_view(self.labels))

    def __len__(self) -> int:
        return len(self.boxes)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.labels.shape[0]), int(self.labels.shape[1]))

    def mask(self, i: int) -> NDArray[np.bool_]:
        """Boolean (H, W) mask of region ``i``."""
        if not 0 <= i < len(self):
            raise IndexError(f"region {i} of {len(self)}")
        return np.asarray(self.labels == i + 1)

    @classmethod
    def empty(cls, shape: tuple[int, int], preset: str = "") -> Regions:
        return cls(np.zeros(shape, np.int32), np.zeros((0, 4), np.int32), np.zeros((0, 3), np.int32),
                   np.zeros(0, np.int64), np.zeros(0, np.float32), preset)

    @classmethod
    def from_labels(cls, labels: NDArray[np.integer[Any]], *, valid: NDArray[np.bool_] | None,
                    margin: int, preset: str, window: tuple[int, int, int, int] | None = None,
                    ) -> Regions:
        """Build from a label image whose labels are 1..n (0 background), computing the columns.

        ``window`` (x, y, w, h), when given, promises that every label lies inside it, so only
        the window is searched for the boxes.
        """
        lab = np.ascontiguousarray(labels, dtype=np.int32)
        if window is not None:
            wx, wy, ww, wh = window
            if not (min(wx, wy, ww, wh) >= 0
                    and wx + ww <= lab.shape[1] and wy + wh <= lab.shape[0]):
                raise ValidationError("window", window, f"(x, y, w, h) inside the {lab.shape[1]}x"
                                      f"{lab.shape[0]} label image")
        else:
            wx, wy, wh, ww = 0, 0, lab.shape[0], lab.shape[1]
        inner = lab[wy:wy + wh, wx:wx + ww]
        n = int(inner.max(initial=0))
        if n == 0:
            return cls.empty(lab.shape, preset)
        boxes = _label_boxes(inner, n)
        boxes[:, 0] += np.int32(wx)
        boxes[:, 1] += np.int32(wy)
        boxes[boxes[:, 2] == 0, :2] = 0  # absent labels stay all zeros
        areas = np.zeros(n, np.int64)
        vcount = np.zeros(n, np.int64)
        ok = None if valid is None else np.asarray(valid, bool).view(np.uint8)
        for i, (x, y, w, h) in enumerate(boxes.tolist()):  # per region, inside its box only
            if w == 0:
                continue
            eq = (lab[y:y + h, x:x + w] == i + 1).view(np.uint8)
            areas[i] = cv2.countNonZero(eq)
            if ok is not None:
                vcount[i] = cv2.countNonZero(cv2.bitwise_and(eq, ok[y:y + h, x:x + w]))
        vd = (vcount / np.maximum(areas, 1)).astype(np.float32)
        return cls(lab, boxes, square_from_box(boxes, margin=margin), areas, vd, preset)

    def select(self, keep: NDArray[np.bool_]) -> Regions:
        """A new Regions with only the regions where ``keep`` is True, relabelled 1..m."""
        keep = np.asarray(keep, dtype=bool)
        if keep.shape != (len(self),):
            raise ValidationError("keep", describe(keep), f"a boolean array of shape ({len(self)},)")
        lut = label_lut(len(self) + 1, np.concatenate([[False], keep]))
        return Regions(relabel(lut, self.labels), self.boxes[keep].copy(), self.squares[keep].copy(),
                       self.areas[keep].copy(), self.valid_depth[keep].copy(), self.preset)

    def crops(self, image: NDArray[np.uint8], *, size: int | None = None) -> list[NDArray[np.uint8]]:
        """The crop square of every region cut from ``image`` (padded at borders)."""
        return [crop_square(image, sq, size=size) for sq in self.squares]


_U8_LABELS = 255  # up to this many labels are counted as an 8-bit image: several times faster


def label_lut(n: int, keep: NDArray[np.bool_]) -> NDArray[np.int32]:
    """Lookup table over labels 0..n-1 renumbering the ``keep`` ones 1..m (the rest to 0)."""
    lut = np.zeros(n, np.int32)
    lut[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
    return lut


def relabel(lut: NDArray[np.int32], labels: NDArray[np.integer[Any]]) -> NDArray[np.int32]:
    """``np.take(lut, labels)`` for labels in -1..len(lut)-1 (-1 reads the last entry), as an
    (H, W) int32 image; up to ``_U8_LABELS + 1`` entries, as OpenCV's 8-bit table lookup,
    several times faster."""
    if len(lut) > _U8_LABELS + 1 or labels.ndim != 2:
        return np.asarray(np.take(lut, labels), np.int32)
    table = np.zeros(_U8_LABELS + 1, np.int32)
    table[: len(lut)] = lut
    table[_U8_LABELS] = lut[-1]  # -1 wraps to 255 as an 8-bit number
    return np.asarray(cv2.LUT(labels.astype(np.uint8), table), np.int32)


def label_counts(labels: NDArray[np.integer[Any]], n: int,
                 mask: NDArray[np.bool_] | None = None) -> NDArray[np.int64]:
    """Pixels of each label 0..n-1 in ``labels`` (inside ``mask`` if given); labels outside
    0..n-1 are not counted."""
    if n <= _U8_LABELS:  # OpenCV's histogram of an 8-bit image, masked
        # out-of-range labels become 255, which lies outside the histogram's 0..n-1
        lab8 = np.ascontiguousarray(np.clip(labels, -1, _U8_LABELS)).astype(np.uint8)
        m = None if mask is None else np.ascontiguousarray(mask).view(np.uint8)
        hist = cv2.calcHist([lab8], [0], m, [n], [0, n])
        return np.asarray(hist, np.float64).ravel().astype(np.int64)
    sel = np.asarray(labels).ravel() if mask is None else np.asarray(labels)[mask]
    sel = sel[(sel >= 0) & (sel < n)]
    return np.bincount(sel, minlength=n)[:n].astype(np.int64)


def _label_boxes(lab: IntArray, n: int) -> IntArray:
    """Bounding boxes (x, y, w, h) of labels 1..n (absent labels get zeros)."""
    out = np.zeros((n, 4), np.int32)
    for i, sl in enumerate(ndimage.find_objects(lab, max_label=n)):
        if sl is not None:
            ys, xs = sl
            out[i] = (xs.start, ys.start, xs.stop - xs.start, ys.stop - ys.start)
    return out
