"""Crop preprocessing shared by training and inference (numpy and OpenCV only).

One function, :func:`preprocess`, turns a batch of BGR uint8 crops of any size into the
float32 NCHW tensor a network takes: resize to the input side, reorder channels, scale
to [0, 1], subtract the mean and divide by the std.  Training calls it on its augmented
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

__all__ = ["as_bgr", "preprocess", "resize_square"]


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


def resize_square(image: NDArray[np.uint8], size: int) -> NDArray[np.uint8]:
    """Resize to ``size`` x ``size``: area interpolation when shrinking, linear when growing."""
    h, w = image.shape[:2]
    if (h, w) == (size, size):
        return image
    interp = cv2.INTER_AREA if size < max(h, w) else cv2.INTER_LINEAR
    return np.asarray(cv2.resize(image, (size, size), interpolation=interp), dtype=np.uint8)


def preprocess(
    crops: Sequence[NDArray[Any]] | NDArray[np.uint8], *, size: int,
    channel_order: ChannelOrder = ChannelOrder.RGB,
    mean: Sequence[float] = (0.0, 0.0, 0.0), std: Sequence[float] = (1.0, 1.0, 1.0),
) -> NDArray[np.float32]:
    """BGR uint8 crops (any size; gray or BGRA accepted) to a float32 (n, 3, size, size) tensor.

    ``mean`` and ``std`` are given in ``channel_order`` and apply to pixels scaled to [0, 1].
    An (n, H, W, 3) uint8 array is taken as n crops.
    """
    if isinstance(size, bool) or not isinstance(size, int) or size <= 0:
        raise ValidationError("size", describe(size), "an integer > 0")
    m = np.asarray(mean, dtype=np.float32).reshape(-1)
    s = np.asarray(std, dtype=np.float32).reshape(-1)
    if m.shape != (3,) or s.shape != (3,) or not (s > 0).all():
        raise ValidationError("normalisation", f"mean {mean}, std {std}",
                              "three means and three positive stds")
    order = ChannelOrder(channel_order)
    n = len(crops)
    batch = np.empty((n, size, size, 3), dtype=np.uint8)
    for i in range(n):
        batch[i] = resize_square(as_bgr(crops[i], field=f"crops[{i}]"), size)
    if order is ChannelOrder.RGB:
        batch = batch[..., ::-1]
    scale = (1.0 / (255.0 * s)).astype(np.float32)
    offset = (m / s).astype(np.float32)
    out = batch.astype(np.float32) * scale - offset
    return np.ascontiguousarray(out.transpose(0, 3, 1, 2))
