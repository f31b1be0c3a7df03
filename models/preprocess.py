"""Crop preprocessing shared by training and inference (numpy and OpenCV only).

One function, :func:`preprocess`, turns a batch of BGR uint8 crops of any size into the
float32 NCHW tensor a network takes: resize to the input side, reorder channels, scale
to [0, 1], subtract the mean and divide by the std.  Its two steps are public: each crop is
resized straight into one uint8 batch (:func:`square_batch`; :func:`crop_batch` cuts the
crops out of a frame at the input side directly, with the same pixels), and the batch is
normalised in one step (:func:`normalise`).  Training calls it on its augmented
crops and :class:`models.classifier.Classifier` on the service's crops, so the two can
never drift apart.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError, describe
from segmentation.frame import ChannelOrder
from segmentation.regions import crop_square

__all__ = ["as_bgr", "crop_batch", "normalise", "preprocess", "resize_square", "square_batch"]


def as_bgr(image: NDArray[Any], *, field: str = "crop") -> NDArray[np.uint8]:
    """``image`` as an (H, W, 3) uint8 BGR array: gray is replicated, an alpha channel dropped.

    16-bit images are scaled down to 8 bits; anything else raises ValidationError.
    """
    if not isinstance(image, np.ndarray):
        raise ValidationError(field, describe(image), "an (H, W) or (H, W, 1|3|4) uint8 image")
    img = image
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise ValidationError(field, describe(image), "a uint8 (or uint16) image")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 2:
        return np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    if img.ndim == 3 and img.shape[2] == 4:
        return np.ascontiguousarray(img[:, :, :3])
    if img.ndim == 3 and img.shape[2] == 3:
        return img
    raise ValidationError(field, describe(image), "an (H, W) or (H, W, 1|3|4) uint8 image")


def resize_square(image: NDArray[np.uint8], size: int, *,
                  out: NDArray[np.uint8] | None = None) -> NDArray[np.uint8]:
    """Resize to ``size`` x ``size``: area interpolation when shrinking, linear when growing.

    With ``out`` (a C-contiguous (size, size, channels) uint8 array) the pixels are written
    there and ``out`` is returned."""
    h, w = image.shape[:2]
    if (h, w) == (size, size):
        if out is None:
            return image
        out[...] = image
        return out
    interp = cv2.INTER_AREA if size < max(h, w) else cv2.INTER_LINEAR
    if out is None:
        return np.asarray(cv2.resize(image, (size, size), interpolation=interp), dtype=np.uint8)
    cv2.resize(image, (size, size), dst=out, interpolation=interp)
    return out


def _check_size(size: object) -> int:
    if isinstance(size, bool) or not isinstance(size, int) or size <= 0:
        raise ValidationError("size", describe(size), "an integer > 0")
    return size


def _affine(mean: Sequence[float], std: Sequence[float]) -> tuple[NDArray[np.float32],
                                                                  NDArray[np.float32]]:
    """Per-channel ``scale`` and ``offset`` with ``(x / 255 - mean) / std == x * scale - offset``."""
    m = np.asarray(mean, dtype=np.float32).reshape(-1)
    s = np.asarray(std, dtype=np.float32).reshape(-1)
    if m.shape != (3,) or s.shape != (3,) or not (s > 0).all():
        raise ValidationError("normalisation", f"mean {mean}, std {std}",
                              "three means and three positive stds")
    return (1.0 / (255.0 * s)).astype(np.float32), (m / s).astype(np.float32)


def square_batch(crops: Sequence[NDArray[Any]] | NDArray[np.uint8], *,
                 size: int) -> NDArray[np.uint8]:
    """BGR uint8 crops (any size; gray or BGRA accepted) as one (n, size, size, 3) uint8 BGR
    batch, each resized by :func:`resize_square` straight into its slot.  An (n, size, size, 3)
    uint8 array is already one and is returned as it is."""
    size = _check_size(size)
    if isinstance(crops, np.ndarray) and crops.dtype == np.uint8 and crops.ndim == 4 \
            and crops.shape[1:] == (size, size, 3):
        return crops
    n = len(crops)
    batch = np.empty((n, size, size, 3), dtype=np.uint8)
    for i in range(n):
        resize_square(as_bgr(crops[i], field=f"crops[{i}]"), size, out=batch[i])
    return batch


def crop_batch(image: NDArray[np.uint8], squares: NDArray[np.integer[Any]], *,
               size: int) -> NDArray[np.uint8]:
    """The crop ``squares`` (n, 3: x, y, side) of a BGR uint8 ``image``, cut at ``size`` x
    ``size`` into one (n, size, size, 3) batch: the same pixels as cutting each square whole
    (:func:`segmentation.regions.crop_square`, black past the borders) and resizing it with
    :func:`resize_square`, without the full-size copy."""
    size = _check_size(size)
    img = as_bgr(image, field="image")
    sq = np.asarray(squares).reshape(-1, 3)
    h, w = img.shape[:2]
    batch = np.empty((len(sq), size, size, 3), dtype=np.uint8)
    for i, (x, y, side) in enumerate(sq.tolist()):
        if side > 0 and x >= 0 and y >= 0 and x + side <= w and y + side <= h:
            resize_square(img[y:y + side, x:x + side], size, out=batch[i])
        else:  # past a border (or bad): crop_square pads it (or says what is wrong)
            batch[i] = crop_square(img, (x, y, side), size=size)
    return batch


def normalise(pixels: NDArray[np.uint8], *, channel_order: ChannelOrder = ChannelOrder.RGB,
              mean: Sequence[float] = (0.0, 0.0, 0.0), std: Sequence[float] = (1.0, 1.0, 1.0),
              out: NDArray[np.float32] | None = None) -> NDArray[np.float32]:
    """An (n, S, S, 3) uint8 BGR batch as the float32 (n, 3, S, S) network input, in one
    step over the whole batch: reorder channels, scale to [0, 1], subtract ``mean`` and
    divide by ``std`` (both in ``channel_order``).  Written into ``out`` when given."""
    scale, offset = _affine(mean, std)
    if not isinstance(pixels, np.ndarray) or pixels.dtype != np.uint8 or pixels.ndim != 4 \
            or pixels.shape[3] != 3:
        raise ValidationError("pixels", describe(pixels), "an (n, S, S, 3) uint8 BGR batch")
    n, sh, sw = pixels.shape[:3]
    if out is None:
        out = np.empty((n, 3, sh, sw), dtype=np.float32)
    elif out.shape != (n, 3, sh, sw) or out.dtype != np.float32:
        raise ValidationError("out", describe(out), f"a ({n}, 3, {sh}, {sw}) float32 array")
    src = pixels[..., ::-1] if ChannelOrder(channel_order) is ChannelOrder.RGB else pixels
    out[...] = src.transpose(0, 3, 1, 2)  # uint8 to float32 and NHWC to NCHW in one pass
    out *= scale[:, None, None]
    out -= offset[:, None, None]
    return out


def preprocess(
    crops: Sequence[NDArray[Any]] | NDArray[np.uint8], *, size: int,
    channel_order: ChannelOrder = ChannelOrder.RGB,
    mean: Sequence[float] = (0.0, 0.0, 0.0), std: Sequence[float] = (1.0, 1.0, 1.0),
    out: NDArray[np.float32] | None = None,
) -> NDArray[np.float32]:
    """BGR uint8 crops (any size; gray or BGRA accepted) to a float32 (n, 3, size, size) tensor.

    ``mean`` and ``std`` are given in ``channel_order`` and apply to pixels scaled to [0, 1].
    An (n, H, W, 3) uint8 array is taken as n crops.  Each crop is resized straight into one
    uint8 batch (:func:`square_batch`), then the batch is normalised at once
    (:func:`normalise`, into ``out`` when given).
    """
    _check_size(size)
    _affine(mean, std)  # bad normalisation fails before any pixel work
    ChannelOrder(channel_order)
    return normalise(square_batch(crops, size=size), channel_order=channel_order,
                     mean=mean, std=std, out=out)
