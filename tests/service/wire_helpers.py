"""Shared helpers of the wire-format tests (test_wire.py, test_wireheader.py): small frames,
and messages taken apart, changed and put back together."""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import numpy as np

from segmentation.frame import ChannelOrder, Frame, Intrinsics, depth_to_metres
from service.net.wire import (
    MAGIC,
    decode_frame,
    encode_frame,
)

PROTOCOL_MD = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"
W, H = 64, 48
POSE = np.array([[0.0, -1.0, 0.0, 0.5], [1.0, 0.0, 0.0, -0.25], [0.0, 0.0, 1.0, 1.5], [0, 0, 0, 1]])
DIST = (0.1, -0.05, 0.001, 0.002, 0.01)
JPEG_MEAN_TOLERANCE = 3.0  # mean absolute difference per channel, quality 90 on a smooth image


def smooth_color(w: int = W, h: int = H) -> np.ndarray:
    """A gradient with two flat blocks: exact for raw/PNG, close for JPEG."""
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    img = np.stack([u * 255 // max(w - 1, 1), v * 255 // max(h - 1, 1), (u + v) % 256], axis=-1)
    img[h // 4:h // 2, w // 4:w // 2] = (20, 200, 60)
    img[h // 2:, w // 2:] = (220, 40, 90)
    return img.astype(np.uint8)


def make_frame(*, w: int = W, h: int = H, order: ChannelOrder = ChannelOrder.BGR, seed: int = 0,
               pose: np.ndarray | None = POSE, distortion: tuple[float, ...] = DIST) -> Frame:
    """A frame whose depth is millimetre-exact (so 16UC1 and png16 round-trip exactly) with holes."""
    rng = np.random.default_rng(seed)
    raw = rng.integers(400, 4000, (h, w)).astype(np.uint16)
    raw[rng.random((h, w)) < 0.1] = 0  # holes: no reading
    color = smooth_color(w, h)
    if order is ChannelOrder.RGB:
        color = np.ascontiguousarray(color[:, :, ::-1])
    return Frame(color, depth_to_metres(raw, 0.001),
                 Intrinsics(0.9 * w, 0.9 * w, (w - 1) / 2, (h - 1) / 2, w, h, distortion),
                 order, timestamp_ns=1_700_000_000_123_456_789, sequence=42, source="robot1/head_cam",
                 pose=pose)


def split(msg: bytes) -> tuple[dict[str, Any], bytes, bytes]:
    """(header, color payload, depth payload) of a valid message."""
    n = struct.unpack_from("<I", msg, 6)[0]
    header = json.loads(msg[10:10 + n])
    c = header["color"]["bytes"]
    return header, msg[10 + n:10 + n + c], msg[10 + n + c:]


def build(header: dict[str, Any] | bytes, color: bytes, depth: bytes, *, version: int = 1,
          magic: bytes = MAGIC, header_length: int | None = None) -> bytes:
    text = header if isinstance(header, bytes) else json.dumps(header).encode()
    n = len(text) if header_length is None else header_length
    return magic + struct.pack("<HI", version, n) + text + color + depth


def mutated(**changes: Any) -> bytes:
    """A valid small message with header values replaced (dotted keys reach into objects)."""
    header, color, depth = split(encode_frame(make_frame()))
    for dotted, value in changes.items():
        *parents, last = dotted.split("__")
        obj = header
        for p in parents:
            obj = obj[p]
        if value is DELETE:
            del obj[last]
        else:
            obj[last] = value
    return build(header, color, depth)


DELETE = object()


def decode(msg: bytes | bytearray | memoryview, **kw: Any) -> Frame:
    return decode_frame(msg, source="robot1/head_cam", **kw)


def assert_same_depth(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_array_equal(np.nan_to_num(a), np.nan_to_num(b))
