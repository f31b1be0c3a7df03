"""Decode ROS image messages and camera info (as deserialised by ``rosbags``) into arrays.

Works on ROS 1 and ROS 2 message objects alike (ROS 1 ``CameraInfo`` spells ``K``/``D``, ROS 2
``k``/``d``).  Accepted:

- ``sensor_msgs/Image`` depth: ``16UC1``, ``mono16`` (raw units, usually millimetres),
  ``32FC1`` (metres); color: ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono8``.  ``step`` (row
  stride, may include padding) and ``is_bigendian`` are respected.
- ``sensor_msgs/CompressedImage``: ``jpeg``/``png`` color (any ``"<enc>; jpeg compressed <enc>"``
  format string), 16-bit PNG depth, and ``compressedDepth`` PNG (``16UC1`` raw, ``32FC1``
  quantised inverse depth).
- ``sensor_msgs/CameraInfo`` with ``plumb_bob``, ``rational_polynomial`` or RealSense's
  ``Brown Conrady`` distortion (OpenCV order); any model is accepted when all coefficients are 0.
"""

from __future__ import annotations

import struct
from enum import StrEnum
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import FormatError, ValidationError
from segmentation.frame import Intrinsics

__all__ = [
    "COLOR_ENCODINGS",
    "DEPTH_ENCODINGS",
    "ImageKind",
    "camera_info_intrinsics",
    "decode",
    "image_kind",
    "raw_pixels",
]

#: encoding -> (numpy dtype char, channels); depth samples are raw units or metres (32FC1)
DEPTH_ENCODINGS: dict[str, tuple[str, int]] = {"16UC1": ("u2", 1), "mono16": ("u2", 1), "32FC1": ("f4", 1)}
COLOR_ENCODINGS: dict[str, tuple[str, int]] = {
    "rgb8": ("u1", 3), "bgr8": ("u1", 3), "rgba8": ("u1", 4), "bgra8": ("u1", 4), "mono8": ("u1", 1)}
RGB_ORDER = frozenset({"rgb8", "rgba8"})  # encodings whose channels are reversed from OpenCV's BGR
COMPRESSED_DEPTH_MARK = "compresseddepth"  # lower-cased marker in CompressedImage.format
COMPRESSED_DEPTH_HEADER = struct.Struct("<iff")  # compressed_depth_image_transport ConfigHeader
DISTORTION_MODELS = frozenset({"", "plumb_bob", "rational_polynomial", "brown conrady", "brown_conrady"})
IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
IMAGE_TYPES = frozenset({IMAGE_TYPE, COMPRESSED_TYPE})
K_SIZE = 9  # entries of CameraInfo.K
P_SIZE = 12  # entries of CameraInfo.P
UINT16_DEPTH_DTYPE = np.dtype(np.uint16)
ACCEPTED_IMAGE = ("sensor_msgs/Image encodings " + ", ".join([*DEPTH_ENCODINGS, *COLOR_ENCODINGS])
                  + "; CompressedImage jpeg/png or compressedDepth png")


class ImageKind(StrEnum):
    """What an image topic carries."""

    COLOR = "color"
    DEPTH = "depth"


def _field(msg: object, *names: str) -> Any:
    """The first of ``names`` that ``msg`` has (ROS 1 and ROS 2 spell some fields differently)."""
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise FormatError(f"message {type(msg).__name__}: no field {' or '.join(names)}")


def _compressed_encoding(fmt: str) -> str:
    """The original encoding named in a CompressedImage format string ('' if none)."""
    head = fmt.split(";", 1)[0].strip()
    return head if ";" in fmt else ""


def image_kind(msg: object, msgtype: str, topic: str) -> ImageKind:
    """Whether an image message is color or depth, or a :class:`ValidationError` naming ``topic``."""
    if msgtype == COMPRESSED_TYPE:
        fmt = str(_field(msg, "format"))
        enc = _compressed_encoding(fmt)
        if COMPRESSED_DEPTH_MARK in fmt.lower().replace(" ", "") or enc in DEPTH_ENCODINGS:
            return ImageKind.DEPTH
        if enc in COLOR_ENCODINGS:
            return ImageKind.COLOR
        if any(k in fmt.lower() for k in ("jpeg", "jpg", "png")):
            return _decompress(msg, topic)[1]  # a bare "png" may hold 16-bit depth: look
        raise ValidationError(f"{topic} format", repr(fmt), "jpeg, png or '16UC1; compressedDepth png'")
    enc = str(_field(msg, "encoding"))
    if enc in DEPTH_ENCODINGS:
        return ImageKind.DEPTH
    if enc in COLOR_ENCODINGS:
        return ImageKind.COLOR
    raise ValidationError(f"{topic} encoding", repr(enc), ACCEPTED_IMAGE)


def raw_pixels(msg: object, topic: str) -> tuple[NDArray[Any], str]:
    """The (H, W[, C]) samples of a ``sensor_msgs/Image`` (ROS 1 or 2 field names), honouring
    ``step`` padding and ``is_bigendian``, in native byte order; and its encoding."""
    enc = str(_field(msg, "encoding"))
    spec = DEPTH_ENCODINGS.get(enc) or COLOR_ENCODINGS.get(enc)
    if spec is None:
        raise ValidationError(f"{topic} encoding", repr(enc), ACCEPTED_IMAGE)
    h, w, step = int(_field(msg, "height")), int(_field(msg, "width")), int(_field(msg, "step"))
    data = np.frombuffer(np.asarray(_field(msg, "data"), dtype=np.uint8), dtype=np.uint8)
    char, ch = spec
    dtype = np.dtype(char).newbyteorder(">" if int(_field(msg, "is_bigendian")) else "<")
    row = w * ch * dtype.itemsize
    if h <= 0 or w <= 0 or step < row or data.size < step * (h - 1) + row:
        raise ValidationError(f"{topic} image", f"{w}x{h} {enc}, step {step}, {data.size} bytes",
                              f"width, height > 0, step >= {row} and step * height bytes")
    padded = np.zeros(step * h, dtype=np.uint8)
    padded[: min(data.size, step * h)] = data[: step * h]
    rows = padded.reshape(h, step)[:, :row]
    arr = np.ascontiguousarray(rows).view(dtype).reshape(h, w, ch) if ch > 1 else \
        np.ascontiguousarray(rows).view(dtype).reshape(h, w)
    return arr.astype(dtype.newbyteorder("="), copy=False), enc


def _to_bgr(arr: NDArray[Any], enc: str) -> NDArray[np.uint8]:
    if arr.ndim == 2:
        return np.asarray(cv2.cvtColor(np.ascontiguousarray(arr), cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    if arr.shape[2] == 4:
        arr = arr[:, :, :3]
    if enc in RGB_ORDER:
        arr = arr[:, :, ::-1]
    return np.ascontiguousarray(arr, dtype=np.uint8)


def _decompress(msg: object, topic: str) -> tuple[NDArray[Any], ImageKind]:
    fmt = str(_field(msg, "format"))
    buf = np.frombuffer(np.asarray(_field(msg, "data"), dtype=np.uint8), dtype=np.uint8)
    if COMPRESSED_DEPTH_MARK in fmt.lower().replace(" ", ""):
        if buf.size <= COMPRESSED_DEPTH_HEADER.size:
            raise ValidationError(f"{topic} data", f"{buf.size} bytes", "a compressedDepth header and a PNG")
        _, quant_a, quant_b = COMPRESSED_DEPTH_HEADER.unpack(buf[:COMPRESSED_DEPTH_HEADER.size].tobytes())
        img = cv2.imdecode(buf[COMPRESSED_DEPTH_HEADER.size:], cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype != UINT16_DEPTH_DTYPE or img.ndim != 2:
            raise ValidationError(f"{topic} data", f"format {fmt!r}", "compressedDepth with a 16-bit PNG "
                                  "(RVL is not supported)")
        if _compressed_encoding(fmt) == "32FC1":  # quantised inverse depth: d = A / (v - B)
            v = img.astype(np.float32)
            with np.errstate(divide="ignore", invalid="ignore"):
                depth = np.where(img > 0, np.float32(quant_a) / (v - np.float32(quant_b)), np.nan)
            return depth.astype(np.float32), ImageKind.DEPTH
        return np.asarray(img, dtype=np.uint16), ImageKind.DEPTH
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValidationError(f"{topic} data", f"{buf.size} bytes of format {fmt!r}",
                              "a JPEG or PNG image OpenCV can decode")
    if img.dtype == UINT16_DEPTH_DTYPE and img.ndim == 2:
        return np.asarray(img), ImageKind.DEPTH
    if img.dtype != np.uint8:
        raise ValidationError(f"{topic} data", f"a {img.dtype} image", "8-bit color or 16-bit depth")
    if img.ndim == 2:
        return _to_bgr(img, "mono8"), ImageKind.COLOR
    return _to_bgr(img, "bgra8" if img.shape[2] == 4 else "bgr8"), ImageKind.COLOR  # imdecode gives BGR


def decode(msg: object, msgtype: str, topic: str) -> tuple[NDArray[Any], ImageKind]:
    """An image message as (BGR uint8 (H, W, 3), COLOR) or (raw depth (H, W) uint16/float32, DEPTH)."""
    if msgtype == COMPRESSED_TYPE:
        return _decompress(msg, topic)
    if msgtype != IMAGE_TYPE:
        raise ValidationError(f"{topic} type", msgtype, f"{IMAGE_TYPE} or {COMPRESSED_TYPE}")
    arr, enc = raw_pixels(msg, topic)
    if enc in DEPTH_ENCODINGS:
        return arr, ImageKind.DEPTH
    return _to_bgr(arr, enc), ImageKind.COLOR


def camera_info_intrinsics(msg: object, topic: str) -> Intrinsics:
    """Intrinsics (with OpenCV-ordered distortion) of a ``sensor_msgs/CameraInfo`` message."""
    k = np.asarray(_field(msg, "k", "K"), dtype=np.float64).ravel()
    d = np.asarray(_field(msg, "d", "D"), dtype=np.float64).ravel()
    model = str(_field(msg, "distortion_model")).strip()
    w, h = int(_field(msg, "width")), int(_field(msg, "height"))
    if k.size != K_SIZE or not (k[0] > 0 and k[4] > 0):
        p = np.asarray(_field(msg, "p", "P"), dtype=np.float64).ravel()
        if p.size == P_SIZE and p[0] > 0 and p[5] > 0:  # uncalibrated K but a projection matrix
            k = np.array([p[0], 0, p[2], 0, p[5], p[6], 0, 0, 1], dtype=np.float64)
        else:
            raise ValidationError(f"{topic} K", np.array2string(k, precision=3),
                                  "a calibrated 3x3 camera matrix (fx, fy > 0)")
    if w <= 0 or h <= 0:
        raise ValidationError(f"{topic} width/height", f"{w}x{h}", "the calibrated image size (> 0)")
    if not np.any(d):
        dist: tuple[float, ...] = ()
    elif model.lower() in DISTORTION_MODELS:
        dist = tuple(float(x) for x in d)
    else:
        raise ValidationError(f"{topic} distortion_model", repr(model),
                              "plumb_bob, rational_polynomial or Brown Conrady (or all-zero coefficients)")
    if dist and len(dist) not in (4, 5, 8, 12, 14):
        raise ValidationError(f"{topic} D", f"{len(dist)} coefficients", "4, 5, 8, 12 or 14 (OpenCV order)")
    return Intrinsics(float(k[0]), float(k[4]), float(k[2]), float(k[5]), w, h, dist)
