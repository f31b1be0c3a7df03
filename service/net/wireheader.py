"""The frame message's preamble and JSON header: limits, errors and every key, checked.

:mod:`service.net.wire` decodes and encodes whole messages on top of this (docs/protocol.md is
the normative description).  Nothing here allocates more than the header itself.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import FormatError, ValidationError, describe
from segmentation.frame import Intrinsics

__all__ = ["COLOR_ENCODINGS", "DEPTH_ENCODINGS", "MAGIC", "MAX_MESSAGE_BYTES", "PIXELS_1080P", "PREAMBLE",
           "PREAMBLE_SIZE", "SCALED_DEPTH", "SUPPORTED_VERSIONS", "VERSION", "ColorEncoding", "ImageSpec",
           "Payload", "WireDepthEncoding", "WireError", "WireLimits", "bad", "bytes_view", "check_size",
           "get_int", "get_key", "get_number", "peek_header", "read_header", "read_image_spec",
           "read_intrinsics", "read_pose"]

MAGIC = b"RGBD"
VERSION = 1
SUPPORTED_VERSIONS: tuple[int, ...] = (1,)
PREAMBLE = struct.Struct("<4sHI")  # magic, version, header length
PREAMBLE_SIZE = PREAMBLE.size  # 10 bytes

Payload = bytes | bytearray | memoryview
ColorEncoding = Literal["bgr8", "rgb8", "jpeg", "png"]
WireDepthEncoding = Literal["16UC1", "32FC1", "png16"]  # on the wire; files: loaders.DepthFileEncoding
COLOR_ENCODINGS: tuple[str, ...] = ("bgr8", "rgb8", "jpeg", "png")
DEPTH_ENCODINGS: tuple[str, ...] = ("16UC1", "32FC1", "png16")
#: bytes per pixel of the raw encodings
_RAW_BYTES_PER_PIXEL = {"bgr8": 3, "rgb8": 3, "16UC1": 2, "32FC1": 4}
SCALED_DEPTH = ("16UC1", "png16")
_UINT64_MAX = 2**64 - 1
_POSE_VALUES = 16
#: bytes of a whole frame message at most by default (WireLimits.max_bytes; Zenoh's rx limit follows it)
MAX_MESSAGE_BYTES = 64 * 2**20
#: pixels of a 1080p frame (1920 x 1080): the unit the bounds on a frame's work are stated in
PIXELS_1080P = 1920 * 1080

@dataclass(frozen=True, slots=True, kw_only=True)
class WireLimits:
    """What a decoder accepts at most, so that a hostile message cannot exhaust memory."""

    max_pixels: int = 4 * PIXELS_1080P
    """Pixels per image, 4 x 1080p (= 4K UHD): larger allows bigger cameras, but a frame costs ~20 B/pixel
    decoded and, with ``max_aspect``, up to ~6x a 1080p frame's time (docs/protocol.md §2.3)."""
    max_aspect: float = 4.0
    """Longer side / shorter side of an image: segmentation works at a fixed width, so a tall frame's
    work grows with its height (1 x 8294400: 190x a 1080p frame's time); 4 admits 16:9 to 32:9, portrait."""
    max_bytes: int = MAX_MESSAGE_BYTES
    """Bytes of a whole message: larger allows uncompressed 4K RGB-D, but bounds each buffered frame."""
    max_header_bytes: int = 64 * 1024
    """Bytes of the JSON header: real headers are < 1 KiB; larger only lets a peer waste parse time."""

    def __post_init__(self) -> None:
        for name in ("max_pixels", "max_bytes", "max_header_bytes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValidationError(f"WireLimits.{name}", describe(v), "an integer > 0")
        a = self.max_aspect
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not 1.0 <= a < math.inf:
            raise ValidationError("WireLimits.max_aspect", describe(a), "a finite number >= 1")


class WireError(FormatError):
    """A frame message could not be encoded or decoded.

    ``field`` names the offending part (``"depth.bytes"``, ``"version"``, ``"payload"``...),
    ``problem`` says what arrived and what is accepted, and ``sequence`` is the message's
    sequence number when the header was readable that far (for error replies).
    """

    def __init__(self, field: str, problem: str, *, sequence: int | None = None) -> None:
        super().__init__(field, problem)
        self.field = field
        self.problem = problem
        self.sequence = sequence

    def __str__(self) -> str:
        return f"{self.field}: {self.problem}"


def bad(field: str, got: object, accepted: str) -> WireError:
    return WireError(field, f"got {got}; accepted: {accepted}")


@dataclass(frozen=True, slots=True)
class ImageSpec:
    """One image's declaration in the header, checked."""
    key: str
    encoding: str
    width: int
    height: int
    nbytes: int
    scale: float


# --------------------------------------------------------------------------- header


def bytes_view(payload: Payload) -> memoryview:
    view = memoryview(payload)
    return view if view.format == "B" and view.ndim == 1 else view.cast("B")


def check_size(nbytes: int, limits: WireLimits) -> None:
    """:class:`WireError` for a message longer than ``limits`` allow (before it is copied)."""
    if nbytes > limits.max_bytes:
        raise bad("payload", f"{nbytes} bytes", f"at most max_bytes = {limits.max_bytes} (WireLimits)")


def read_header(view: memoryview, limits: WireLimits) -> tuple[dict[str, Any], int]:
    """The parsed header and the offset of the color payload."""
    check_size(len(view), limits)
    if len(view) < PREAMBLE_SIZE:
        raise bad("magic", f"a message of {len(view)} bytes",
                  f"at least {PREAMBLE_SIZE} bytes starting with {MAGIC!r} (message truncated)")
    magic, version, header_len = PREAMBLE.unpack_from(view, 0)
    if magic != MAGIC:
        raise bad("magic", repr(bytes(magic)), f"{MAGIC!r} (not an rgbd-detect frame message)")
    if version not in SUPPORTED_VERSIONS:
        raise bad("version", version, "versions " + ", ".join(map(str, SUPPORTED_VERSIONS)))
    if header_len > limits.max_header_bytes:
        raise bad("header_length", header_len,
                  f"at most max_header_bytes = {limits.max_header_bytes} (WireLimits)")
    available = len(view) - PREAMBLE_SIZE
    if header_len > available:
        raise bad("header_length", f"{header_len} but only {available} bytes follow",
                  "a length within the message (message truncated)")
    raw = view[PREAMBLE_SIZE:PREAMBLE_SIZE + header_len]
    try:
        header = json.loads(bytes(raw).decode("utf-8"))
    except (ValueError, RecursionError) as err:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise bad("header", f"{header_len} bytes that are not UTF-8 JSON ({err})",
                  "a UTF-8 JSON object") from err
    if not isinstance(header, dict):
        raise bad("header", f"a JSON {type(header).__name__}", "a JSON object")
    return header, PREAMBLE_SIZE + header_len


def peek_header(payload: Payload, *, limits: WireLimits | None = None) -> dict[str, Any]:
    """The parsed JSON header of a frame message, without checking keys or decoding images.

    Checks magic, version, header length and JSON syntax only; for cheap routing, metrics
    and error replies (``header.get("sequence")``).  Raises :class:`WireError`.
    """
    return read_header(bytes_view(payload), limits or WireLimits())[0]


def get_key(obj: dict[str, Any], key: str, path: str, *, kind: type | None = None) -> Any:
    if key not in obj:
        raise bad(path, "no such key", f"a required key of {path.rpartition('.')[0] or 'the header'}")
    if kind is dict and not isinstance(obj[key], dict):
        raise bad(path, describe(obj[key]), "a JSON object")
    return obj[key]


def get_int(obj: dict[str, Any], key: str, path: str, *, minimum: int, maximum: int = _UINT64_MAX) -> int:
    v = get_key(obj, key, path)
    if isinstance(v, bool) or not isinstance(v, int) or not minimum <= v <= maximum:
        raise bad(path, describe(v), f"a JSON integer in [{minimum}, {maximum}]")
    return v


def get_number(v: object, path: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise bad(path, describe(v), "a finite JSON number")
    try:
        f = float(v)
    except OverflowError as err:  # a huge JSON integer
        raise bad(path, "a number too large", "a finite JSON number") from err
    if not math.isfinite(f):
        raise bad(path, f, "a finite JSON number")
    return f


def read_intrinsics(header: dict[str, Any]) -> Intrinsics:
    obj = get_key(header, "intrinsics", "intrinsics", kind=dict)
    fx, fy, cx, cy = (get_number(get_key(obj, k, f"intrinsics.{k}"), f"intrinsics.{k}")
                      for k in ("fx", "fy", "cx", "cy"))
    width = get_int(obj, "width", "intrinsics.width", minimum=1)
    height = get_int(obj, "height", "intrinsics.height", minimum=1)
    dist = obj.get("distortion") or []
    if not isinstance(dist, list):
        raise bad("intrinsics.distortion", describe(dist), "a JSON list of numbers")
    coeffs = tuple(get_number(d, f"intrinsics.distortion[{i}]") for i, d in enumerate(dist))
    try:
        return Intrinsics(fx, fy, cx, cy, width, height, coeffs)
    except ValidationError as err:
        raise bad(err.field, err.got, err.accepted) from err


def read_image_spec(header: dict[str, Any], key: str, encodings: tuple[str, ...],
                limits: WireLimits) -> ImageSpec:
    obj = get_key(header, key, key, kind=dict)
    enc = get_key(obj, "encoding", f"{key}.encoding")
    if enc not in encodings:
        raise bad(f"{key}.encoding", describe(enc), "one of " + ", ".join(encodings))
    width = get_int(obj, "width", f"{key}.width", minimum=1)
    height = get_int(obj, "height", f"{key}.height", minimum=1)
    if width * height > limits.max_pixels:
        raise bad(f"{key}.width", f"{width}x{height} = {width * height} pixels",
                  f"at most max_pixels = {limits.max_pixels} pixels (WireLimits)")
    long_side, short_side = max(width, height), min(width, height)
    if long_side > limits.max_aspect * short_side:
        side = "height" if height > width else "width"
        raise bad(f"{key}.{side}", f"{width}x{height} (aspect {long_side / short_side:.4g}:1)",
                  f"a longer side at most max_aspect = {limits.max_aspect:g} times the shorter (WireLimits)")
    nbytes = get_int(obj, "bytes", f"{key}.bytes", minimum=1)
    if nbytes > limits.max_bytes:
        raise bad(f"{key}.bytes", nbytes, f"at most max_bytes = {limits.max_bytes} (WireLimits)")
    per_pixel = _RAW_BYTES_PER_PIXEL.get(enc)
    if per_pixel is not None and nbytes != width * height * per_pixel:
        raise bad(f"{key}.bytes", nbytes,
                  f"width*height*{per_pixel} = {width * height * per_pixel} for {enc}")
    scale = 1.0
    if enc in SCALED_DEPTH:
        scale = get_number(get_key(obj, "scale", f"{key}.scale"), f"{key}.scale")
        if scale <= 0.0:
            raise bad(f"{key}.scale", scale, "metres per unit > 0 (e.g. 0.001 for millimetres)")
    elif key == "depth" and obj.get("scale", 1.0) != 1.0:
        raise bad("depth.scale", describe(obj["scale"]), "absent (or 1) for 32FC1, whose values are metres")
    return ImageSpec(key, enc, width, height, nbytes, scale)


def read_pose(header: dict[str, Any]) -> NDArray[np.float64] | None:
    v = header.get("pose")
    if v is None:
        return None
    if not isinstance(v, list) or len(v) != _POSE_VALUES:
        raise bad("pose", describe(v), "a list of 16 numbers (row-major camera-to-world 4x4)")
    return np.array([get_number(x, f"pose[{i}]") for i, x in enumerate(v)], np.float64).reshape(4, 4)
