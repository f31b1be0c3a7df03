"""The single-frame folder format (one color + depth + intrinsics) and the stored-image
encoding the recording folder shares (:mod:`segmentation.folder_recording`)::

    frame/
      color.png (or color.jpg)   8-bit BGR
      depth.png (or depth.npy)   uint16 millimetres (.npy: float32 metres)
      intrinsics.json            rgbd-detect or Open3D camera JSON

Depth quantisation: depth is stored as whole millimetres, so a value read back differs from
the one written by at most 0.5 mm; NaN, 0, values below 0.5 mm and values beyond 65.535 m
are stored as 0 and read back as NaN ("no reading").
"""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError, describe
from segmentation.core.settings import atomic_write_bytes
from segmentation.frame import Frame
from segmentation.loaders import DepthFileEncoding, PathLike, format_error, load_frame

__all__ = [
    "ColorFormat",
    "depth_to_mm",
    "encode_image",
    "json_bytes",
    "load_frame_dir",
    "parse_color_format",
    "write_frame_dir",
]

MM_PER_M = 1000.0  # stored depth unit: millimetres
UINT16_MAX = 65535  # largest storable depth in mm (65.535 m)
JPEG_QUALITY = 95  # cv2.IMWRITE_JPEG_QUALITY for color_format="jpg"
FRAME_DIR_COLOR = ("color.png", "color.jpg")  # single-frame folder: color candidates, in order
FRAME_DIR_DEPTH = (("depth.png", DepthFileEncoding.MM), ("depth.npy", DepthFileEncoding.M))
FRAME_DIR_INTRINSICS = "intrinsics.json"  # single-frame folder: intrinsics file


class ColorFormat(StrEnum):
    """Image format of stored color frames."""

    PNG = "png"  # lossless
    JPG = "jpg"  # lossy, much smaller


def depth_to_mm(depth: NDArray[np.floating[Any]]) -> NDArray[np.uint16]:
    """Metres to uint16 millimetres (rounded); NaN, <= 0 and > 65.535 m become 0."""
    with np.errstate(invalid="ignore"):
        mm = np.rint(np.asarray(depth, dtype=np.float64) * MM_PER_M)
        ok = np.isfinite(mm) & (mm > 0) & (mm <= UINT16_MAX)
    return np.where(ok, mm, 0).astype(np.uint16)


def encode_image(image: NDArray[Any], ext: str, what: str) -> bytes:
    """``image`` encoded as ``ext`` (".png", ".jpg"); an error naming ``what`` if OpenCV cannot."""
    params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY] if ext == ".jpg" else []
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(image), params)
    if not ok:
        raise ValidationError(what, describe(image), f"an image OpenCV can encode as {ext}")
    return bytes(buf.tobytes())


def json_bytes(data: Any, what: str) -> bytes:
    """``data`` as indented UTF-8 JSON; an error naming ``what`` for NaN or non-JSON data."""
    try:
        return json.dumps(data, indent=2, allow_nan=False).encode("utf-8")
    except (TypeError, ValueError) as err:
        raise ValidationError(what, describe(data), "JSON-serialisable data without NaN") from err


def parse_color_format(value: ColorFormat | str) -> ColorFormat:
    """``value`` as a :class:`ColorFormat`; an error naming ``color_format`` otherwise."""
    try:
        return ColorFormat(value)
    except ValueError as err:
        raise ValidationError("color_format", repr(value),
                              " or ".join(repr(f.value) for f in ColorFormat)) from err


def write_frame_dir(path: PathLike, frame: Frame, *,
                    color_format: ColorFormat | str = ColorFormat.PNG) -> Path:
    """Write ``frame`` as a single-frame folder (color, depth.png in mm, intrinsics.json)."""
    fmt = parse_color_format(color_format)
    root = Path(path)
    atomic_write_bytes(root / f"color.{fmt.value}", encode_image(frame.bgr(), f".{fmt.value}", "color"))
    atomic_write_bytes(root / "depth.png", encode_image(depth_to_mm(frame.depth), ".png", "depth"))
    atomic_write_bytes(root / FRAME_DIR_INTRINSICS,
                       json_bytes(frame.intrinsics.to_dict(), "intrinsics"))
    return root


def load_frame_dir(path: PathLike, *, source: str = "default", timestamp_ns: int = 0,
                   sequence: int = 0) -> Frame:
    """Read a single-frame folder (see the module docstring) into a :class:`Frame`."""
    root = Path(path)
    if not root.is_dir():
        raise format_error(f"frame folder {root}", "no such folder",
                           "a folder with color.png, depth.png and intrinsics.json")
    color = next((root / n for n in FRAME_DIR_COLOR if (root / n).is_file()), None)
    depth = next(((root / n, u) for n, u in FRAME_DIR_DEPTH if (root / n).is_file()), None)
    if color is None or depth is None:
        names = sorted(p.name for p in root.iterdir())
        raise format_error(f"frame folder {root}", f"files {names}",
                           f"one of {FRAME_DIR_COLOR} and one of "
                           f"{tuple(n for n, _ in FRAME_DIR_DEPTH)}, and {FRAME_DIR_INTRINSICS}")
    return load_frame(color, depth[0], unit=depth[1], intrinsics=root / FRAME_DIR_INTRINSICS,
                      timestamp_ns=timestamp_ns, sequence=sequence, source=source)
