"""The frame message: one registered RGB-D frame as versioned, language-neutral bytes.

Layout (docs/protocol.md is the normative description)::

    magic b"RGBD" | version uint16 LE | header length uint32 LE | header (UTF-8 JSON)
    | color payload (color.bytes) | depth payload (depth.bytes)

The source is not in the message: it comes from the Zenoh key ``<prefix>/<source>/frame``
and is passed to :func:`decode_frame` by the caller.  Decoding trusts nothing: every size
is checked against the message and :class:`WireLimits` before anything is allocated, and
every problem raises :class:`WireError` naming the field, what arrived and what is accepted.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.errors import FormatError, ValidationError, describe
from segmentation.frame import ChannelOrder, Frame, Intrinsics, depth_to_metres
from service.imageheaders import jpeg_size, png_info

__all__ = ["COLOR_ENCODINGS", "DEPTH_ENCODINGS", "MAGIC", "SUPPORTED_VERSIONS", "VERSION", "WireError",
           "WireLimits", "decode_frame", "decode_message", "encode_frame", "peek_header"]

MAGIC = b"RGBD"
VERSION = 1
SUPPORTED_VERSIONS: tuple[int, ...] = (1,)
_PREAMBLE = struct.Struct("<4sHI")  # magic, version, header length
PREAMBLE_SIZE = _PREAMBLE.size  # 10 bytes

Payload = bytes | bytearray | memoryview
ColorEncoding = Literal["bgr8", "rgb8", "jpeg", "png"]
DepthEncoding = Literal["16UC1", "32FC1", "png16"]
COLOR_ENCODINGS: tuple[str, ...] = ("bgr8", "rgb8", "jpeg", "png")
DEPTH_ENCODINGS: tuple[str, ...] = ("16UC1", "32FC1", "png16")
#: bytes per pixel of the raw encodings
_RAW_BYTES_PER_PIXEL = {"bgr8": 3, "rgb8": 3, "16UC1": 2, "32FC1": 4}
_SCALED_DEPTH = ("16UC1", "png16")
_COLOR_CHANNELS = 3
_UINT16_MAX = 65535
_UINT64_MAX = 2**64 - 1
_POSE_VALUES = 16
_JPEG_QUALITY_RANGE = (0, 100)

_PNG_GRAY = 0
_PNG_BIT_DEPTH_16 = 16


@dataclass(frozen=True, slots=True, kw_only=True)
class WireLimits:
    """What a decoder accepts at most, so that a hostile message cannot exhaust memory."""

    max_pixels: int = 3840 * 2160
    """Pixels per image (4K UHD): larger allows bigger cameras, but a frame costs ~20 B/pixel decoded."""
    max_bytes: int = 64 * 2**20
    """Bytes of a whole message: larger allows uncompressed 4K RGB-D, but bounds each buffered frame."""
    max_header_bytes: int = 64 * 1024
    """Bytes of the JSON header: real headers are < 1 KiB; larger only lets a peer waste parse time."""

    def __post_init__(self) -> None:
        for name in ("max_pixels", "max_bytes", "max_header_bytes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValidationError(f"WireLimits.{name}", describe(v), "an integer > 0")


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


def _bad(field: str, got: object, accepted: str) -> WireError:
    return WireError(field, f"got {got}; accepted: {accepted}")


@dataclass(frozen=True, slots=True)
class _ImageSpec:
    """One image's declaration in the header, checked."""
    key: str
    encoding: str
    width: int
    height: int
    nbytes: int
    scale: float


# --------------------------------------------------------------------------- header


def _bytes_view(payload: Payload) -> memoryview:
    view = memoryview(payload)
    return view if view.format == "B" and view.ndim == 1 else view.cast("B")


def _read_header(view: memoryview, limits: WireLimits) -> tuple[dict[str, Any], int]:
    """The parsed header and the offset of the color payload."""
    if len(view) > limits.max_bytes:
        raise _bad("payload", f"{len(view)} bytes", f"at most max_bytes = {limits.max_bytes} (WireLimits)")
    if len(view) < PREAMBLE_SIZE:
        raise _bad("magic", f"a message of {len(view)} bytes",
                   f"at least {PREAMBLE_SIZE} bytes starting with {MAGIC!r} (message truncated)")
    magic, version, header_len = _PREAMBLE.unpack_from(view, 0)
    if magic != MAGIC:
        raise _bad("magic", repr(bytes(magic)), f"{MAGIC!r} (not an rgbd-detect frame message)")
    if version not in SUPPORTED_VERSIONS:
        raise _bad("version", version, "versions " + ", ".join(map(str, SUPPORTED_VERSIONS)))
    if header_len > limits.max_header_bytes:
        raise _bad("header_length", header_len,
                   f"at most max_header_bytes = {limits.max_header_bytes} (WireLimits)")
    available = len(view) - PREAMBLE_SIZE
    if header_len > available:
        raise _bad("header_length", f"{header_len} but only {available} bytes follow",
                   "a length within the message (message truncated)")
    raw = view[PREAMBLE_SIZE:PREAMBLE_SIZE + header_len]
    try:
        header = json.loads(bytes(raw).decode("utf-8"))
    except (ValueError, RecursionError) as err:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise _bad("header", f"{header_len} bytes that are not UTF-8 JSON ({err})",
                   "a UTF-8 JSON object") from err
    if not isinstance(header, dict):
        raise _bad("header", f"a JSON {type(header).__name__}", "a JSON object")
    return header, PREAMBLE_SIZE + header_len


def peek_header(payload: Payload, *, limits: WireLimits | None = None) -> dict[str, Any]:
    """The parsed JSON header of a frame message, without checking keys or decoding images.

    Checks magic, version, header length and JSON syntax only; for cheap routing, metrics
    and error replies (``header.get("sequence")``).  Raises :class:`WireError`.
    """
    return _read_header(_bytes_view(payload), limits or WireLimits())[0]


def _get(obj: dict[str, Any], key: str, path: str, *, kind: type | None = None) -> Any:
    if key not in obj:
        raise _bad(path, "no such key", f"a required key of {path.rpartition('.')[0] or 'the header'}")
    if kind is dict and not isinstance(obj[key], dict):
        raise _bad(path, describe(obj[key]), "a JSON object")
    return obj[key]


def _int(obj: dict[str, Any], key: str, path: str, *, minimum: int, maximum: int = _UINT64_MAX) -> int:
    v = _get(obj, key, path)
    if isinstance(v, bool) or not isinstance(v, int) or not minimum <= v <= maximum:
        raise _bad(path, describe(v), f"a JSON integer in [{minimum}, {maximum}]")
    return v


def _number(v: object, path: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _bad(path, describe(v), "a finite JSON number")
    try:
        f = float(v)
    except OverflowError as err:  # a huge JSON integer
        raise _bad(path, "a number too large", "a finite JSON number") from err
    if not math.isfinite(f):
        raise _bad(path, f, "a finite JSON number")
    return f


def _intrinsics(header: dict[str, Any]) -> Intrinsics:
    obj = _get(header, "intrinsics", "intrinsics", kind=dict)
    fx, fy, cx, cy = (_number(_get(obj, k, f"intrinsics.{k}"), f"intrinsics.{k}")
                      for k in ("fx", "fy", "cx", "cy"))
    width = _int(obj, "width", "intrinsics.width", minimum=1)
    height = _int(obj, "height", "intrinsics.height", minimum=1)
    dist = obj.get("distortion") or []
    if not isinstance(dist, list):
        raise _bad("intrinsics.distortion", describe(dist), "a JSON list of numbers")
    coeffs = tuple(_number(d, f"intrinsics.distortion[{i}]") for i, d in enumerate(dist))
    try:
        return Intrinsics(fx, fy, cx, cy, width, height, coeffs)
    except ValidationError as err:
        raise _bad(err.field, err.got, err.accepted) from err


def _image_spec(header: dict[str, Any], key: str, encodings: tuple[str, ...],
                limits: WireLimits) -> _ImageSpec:
    obj = _get(header, key, key, kind=dict)
    enc = _get(obj, "encoding", f"{key}.encoding")
    if enc not in encodings:
        raise _bad(f"{key}.encoding", describe(enc), "one of " + ", ".join(encodings))
    width = _int(obj, "width", f"{key}.width", minimum=1)
    height = _int(obj, "height", f"{key}.height", minimum=1)
    if width * height > limits.max_pixels:
        raise _bad(f"{key}.width", f"{width}x{height} = {width * height} pixels",
                   f"at most max_pixels = {limits.max_pixels} pixels (WireLimits)")
    nbytes = _int(obj, "bytes", f"{key}.bytes", minimum=1)
    if nbytes > limits.max_bytes:
        raise _bad(f"{key}.bytes", nbytes, f"at most max_bytes = {limits.max_bytes} (WireLimits)")
    per_pixel = _RAW_BYTES_PER_PIXEL.get(enc)
    if per_pixel is not None and nbytes != width * height * per_pixel:
        raise _bad(f"{key}.bytes", nbytes,
                   f"width*height*{per_pixel} = {width * height * per_pixel} for {enc}")
    scale = 1.0
    if enc in _SCALED_DEPTH:
        scale = _number(_get(obj, "scale", f"{key}.scale"), f"{key}.scale")
        if scale <= 0.0:
            raise _bad(f"{key}.scale", scale, "metres per unit > 0 (e.g. 0.001 for millimetres)")
    elif key == "depth" and obj.get("scale", 1.0) != 1.0:
        raise _bad("depth.scale", describe(obj["scale"]), "absent (or 1) for 32FC1, whose values are metres")
    return _ImageSpec(key, enc, width, height, nbytes, scale)


def _pose(header: dict[str, Any]) -> NDArray[np.float64] | None:
    v = header.get("pose")
    if v is None:
        return None
    if not isinstance(v, list) or len(v) != _POSE_VALUES:
        raise _bad("pose", describe(v), "a list of 16 numbers (row-major camera-to-world 4x4)")
    return np.array([_number(x, f"pose[{i}]") for i, x in enumerate(v)], np.float64).reshape(4, 4)


# --------------------------------------------------------------------------- images


def _check_compressed(spec: _ImageSpec, data: memoryview) -> None:
    """The embedded image's own size and type must be what the header declares, before decoding."""
    kind = "JPEG" if spec.encoding == "jpeg" else "PNG"
    if spec.encoding == "jpeg":
        size = jpeg_size(data)
    else:
        info = png_info(data)
        size = None if info is None else info[:2]
        if info is not None and spec.encoding == "png16" and info[2:] != (_PNG_BIT_DEPTH_16, _PNG_GRAY):
            raise _bad(f"{spec.key}.data", f"a PNG of bit depth {info[2]} and color type {info[3]}",
                       "a 16-bit grayscale PNG (bit depth 16, color type 0) for png16")
    if size is None:
        raise _bad(f"{spec.key}.data", f"{spec.nbytes} bytes without a readable {kind} header",
                   f"a {kind} image ({spec.encoding})")
    if size != (spec.width, spec.height):
        raise _bad(f"{spec.key}.width", f"{spec.width}x{spec.height} declared but the {kind} is "
                   f"{size[0]}x{size[1]}", "the declared size")


def _imdecode(spec: _ImageSpec, data: memoryview, flags: int) -> NDArray[Any]:
    _check_compressed(spec, data)
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error as err:
        raise _bad(f"{spec.key}.data", f"undecodable {spec.encoding} data ({err})", spec.encoding) from err
    if img is None:
        raise _bad(f"{spec.key}.data", f"{spec.nbytes} bytes of undecodable {spec.encoding} data",
                   f"a valid {spec.encoding} image")
    return np.asarray(img)


def _decode_color(spec: _ImageSpec, data: memoryview, *,
                  copy: bool) -> tuple[NDArray[np.uint8], ChannelOrder]:
    if spec.encoding in ("bgr8", "rgb8"):
        img = np.frombuffer(data, np.uint8).reshape(spec.height, spec.width, _COLOR_CHANNELS)
        order = ChannelOrder.BGR if spec.encoding == "bgr8" else ChannelOrder.RGB
        return (img.copy() if copy else img), order
    img = _imdecode(spec, data, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img.shape != (spec.height, spec.width, _COLOR_CHANNELS) or img.dtype != np.uint8:
        raise _bad("color.data", describe(img), f"a {spec.width}x{spec.height} 3-channel 8-bit image")
    return img, ChannelOrder.BGR


def _decode_depth(spec: _ImageSpec, data: memoryview) -> NDArray[np.float32]:
    if spec.encoding == "32FC1":
        raw = np.frombuffer(data, "<f4").reshape(spec.height, spec.width)
        with np.errstate(invalid="ignore"):
            bad = ~(np.isnan(raw) | (np.isfinite(raw) & (raw >= 0)))
        if bad.any():
            raise _bad("depth", f"{int(bad.sum())} negative or infinite values",
                       "metres >= 0, with 0 or NaN for no reading")
        depth = raw.astype(np.float32)  # native byte order, a private copy
        depth[depth == 0] = np.nan
    else:
        if spec.encoding == "16UC1":
            units: NDArray[Any] = np.frombuffer(data, "<u2").reshape(spec.height, spec.width)
        else:
            units = _imdecode(spec, data, cv2.IMREAD_UNCHANGED)
            if units.shape != (spec.height, spec.width) or units.dtype != np.uint16:
                raise _bad("depth.data", describe(units), f"a {spec.width}x{spec.height} uint16 image")
        depth = depth_to_metres(units, spec.scale)
    with np.errstate(invalid="ignore"):
        if not np.any(depth > 0):
            raise WireError("depth", "all pixels are 0/NaN (no reading); accepted: at least one reading > 0")
    return depth


# --------------------------------------------------------------------------- API


def decode_frame(payload: Payload, *, source: str, limits: WireLimits | None = None) -> Frame:
    """Decode a frame message from ``source`` (taken from the Zenoh key) into a :class:`Frame`.

    Raises :class:`WireError` for anything that is not a valid message within ``limits``;
    never allocates more than the checked, declared sizes.  Raw color from an immutable
    ``bytes`` payload is used in place (read-only), otherwise copied.
    """
    return decode_message(payload, source=source, limits=limits)[0]


def decode_message(payload: Payload, *, source: str,
                   limits: WireLimits | None = None) -> tuple[Frame, dict[str, Any]]:
    """:func:`decode_frame`, and the parsed header too (``frame_id`` and other extras)."""
    lim = limits or WireLimits()
    view = _bytes_view(payload)
    header, offset = _read_header(view, lim)
    sequence = _int(header, "sequence", "sequence", minimum=0)
    try:
        frame = _decode_body(view, header, offset, source=source, sequence=sequence, limits=lim,
                             copy=not isinstance(payload, bytes))
    except WireError as err:
        err.sequence = sequence
        raise
    return frame, header


def _decode_body(view: memoryview, header: dict[str, Any], offset: int, *, source: str,
                 sequence: int, limits: WireLimits, copy: bool) -> Frame:
    stamp_ns = _int(header, "stamp_ns", "stamp_ns", minimum=0)
    intrinsics = _intrinsics(header)
    color = _image_spec(header, "color", COLOR_ENCODINGS, limits)
    depth = _image_spec(header, "depth", DEPTH_ENCODINGS, limits)
    if (depth.width, depth.height) != (color.width, color.height):
        raise _bad("depth.width", f"{depth.width}x{depth.height}",
                   f"the color size {color.width}x{color.height} (depth registered to color)")
    if (intrinsics.width, intrinsics.height) != (color.width, color.height):
        raise _bad("intrinsics.width", f"{intrinsics.width}x{intrinsics.height}",
                   f"the color size {color.width}x{color.height}")
    pose = _pose(header)
    frame_id = header.get("frame_id")
    if frame_id is not None and not isinstance(frame_id, str):
        raise _bad("frame_id", describe(frame_id), "a JSON string")
    expected = offset + color.nbytes + depth.nbytes
    if len(view) != expected:
        what = "message truncated" if len(view) < expected else f"{len(view) - expected} trailing bytes"
        raise _bad("payload", f"{len(view)} bytes ({what})",
                   f"exactly {PREAMBLE_SIZE} + header_length {offset - PREAMBLE_SIZE} + color.bytes "
                   f"{color.nbytes} + depth.bytes {depth.nbytes} = {expected}")
    split = offset + color.nbytes
    color_img, order = _decode_color(color, view[offset:split], copy=copy)
    depth_img = _decode_depth(depth, view[split:expected])
    try:
        return Frame(color_img, depth_img, intrinsics, order, timestamp_ns=stamp_ns,
                     sequence=sequence, source=source, pose=pose)
    except ValidationError as err:
        raise _bad(err.field, err.got, err.accepted) from err


def _encode_color(frame: Frame, encoding: str, jpeg_quality: int) -> bytes:
    if encoding == "rgb8":
        rgb = frame.color if frame.channel_order is ChannelOrder.RGB else frame.color[:, :, ::-1]
        return np.ascontiguousarray(rgb).tobytes()
    bgr = np.ascontiguousarray(frame.bgr())
    if encoding == "bgr8":
        return bgr.tobytes()
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if encoding == "jpeg" else []
    ok, buf = cv2.imencode(".jpg" if encoding == "jpeg" else ".png", bgr, params)
    if not ok:
        raise _bad("color_encoding", encoding, "an encoding OpenCV can write")
    return bytes(np.asarray(buf).tobytes())


def _encode_depth(depth: NDArray[np.float32], encoding: str, scale: float) -> bytes:
    if encoding == "32FC1":
        return np.fmax(depth, np.float32(0.0)).astype("<f4").tobytes()  # fmax turns NaN into 0
    units = np.divide(depth, scale, dtype=np.float64)
    np.fmax(np.rint(units, out=units), 0.0, out=units)  # 0 = no reading on the wire
    top = float(units.max()) if units.size else 0.0
    if top > _UINT16_MAX:
        raise _bad("depth_scale", f"{scale} with depths up to {top * scale:.3f} m",
                   f"a scale such that every depth / scale <= {_UINT16_MAX}, or depth_encoding='32FC1'")
    if encoding == "16UC1":
        return units.astype("<u2").tobytes()
    ok, buf = cv2.imencode(".png", units.astype(np.uint16))
    if not ok:
        raise _bad("depth_encoding", encoding, "an encoding OpenCV can write")
    return bytes(np.asarray(buf).tobytes())


def encode_frame(frame: Frame, *, color_encoding: ColorEncoding = "bgr8",
                 depth_encoding: DepthEncoding = "16UC1", depth_scale: float = 0.001,
                 jpeg_quality: int = 90, frame_id: str | None = None) -> bytes:
    """Encode ``frame`` as a frame message (its source goes in the Zenoh key, not here).

    ``depth_scale`` is metres per unit for 16UC1/png16 (0.001 = millimetres); NaN depth is
    written as 0.  ``frame_id`` optionally names the camera frame.  Raises :class:`WireError`.
    """
    for name, value, accepted in (("color_encoding", color_encoding, COLOR_ENCODINGS),
                                  ("depth_encoding", depth_encoding, DEPTH_ENCODINGS)):
        if value not in accepted:
            raise _bad(name, repr(value), "one of " + ", ".join(accepted))
    lo, hi = _JPEG_QUALITY_RANGE
    if isinstance(jpeg_quality, bool) or not isinstance(jpeg_quality, int) or not lo <= jpeg_quality <= hi:
        raise _bad("jpeg_quality", describe(jpeg_quality), f"an integer in [{lo}, {hi}]")
    scale = _number(depth_scale, "depth_scale")
    if scale <= 0.0:
        raise _bad("depth_scale", scale, "metres per unit > 0")
    if frame_id is not None and not isinstance(frame_id, str):
        raise _bad("frame_id", describe(frame_id), "a string or None")
    h, w = frame.shape
    color = _encode_color(frame, color_encoding, jpeg_quality)
    depth = _encode_depth(frame.depth, depth_encoding, scale)
    depth_decl = {"encoding": depth_encoding, "width": w, "height": h, "bytes": len(depth)}
    intr = {k: v for k, v in frame.intrinsics.to_dict().items() if v or k != "distortion"}
    header: dict[str, Any] = {
        "sequence": frame.sequence, "stamp_ns": frame.timestamp_ns, "intrinsics": intr,
        "color": {"encoding": color_encoding, "width": w, "height": h, "bytes": len(color)},
        "depth": depth_decl | ({"scale": scale} if depth_encoding in _SCALED_DEPTH else {}),
    }
    if frame.pose is not None:
        header["pose"] = [float(x) for x in np.asarray(frame.pose).reshape(-1)]
    if frame_id is not None:
        header["frame_id"] = frame_id
    text = json.dumps(header, separators=(",", ":"), allow_nan=False, ensure_ascii=False).encode("utf-8")
    return b"".join((_PREAMBLE.pack(MAGIC, VERSION, len(text)), text, color, depth))
