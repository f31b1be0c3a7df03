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
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError, describe
from segmentation.frame import ChannelOrder, Frame, Intrinsics, depth_to_metres
from service.net.imageheaders import jpeg_size, png_info
from service.net.wireheader import (
    COLOR_ENCODINGS,
    DEPTH_ENCODINGS,
    MAGIC,
    PREAMBLE,
    PREAMBLE_SIZE,
    SCALED_DEPTH,
    SUPPORTED_VERSIONS,
    VERSION,
    ColorEncoding,
    ImageSpec,
    Payload,
    WireDepthEncoding,
    WireError,
    WireLimits,
    bad,
    bytes_view,
    get_int,
    get_number,
    peek_header,
    read_header,
    read_image_spec,
    read_intrinsics,
    read_pose,
)

__all__ = ["COLOR_ENCODINGS", "DEPTH_ENCODINGS", "MAGIC", "SUPPORTED_VERSIONS", "VERSION", "WireError",
           "WireLimits", "check_message", "decode_frame", "decode_message", "encode_frame",
           "encode_frame_parts", "peek_header"]

_COLOR_CHANNELS = 3
_UINT16_MAX = 65535
_JPEG_QUALITY_RANGE = (0, 100)
_PNG_GRAY = 0
_PNG_BIT_DEPTH_16 = 16


# --------------------------------------------------------------------------- images


def _check_compressed(spec: ImageSpec, data: memoryview) -> None:
    """The embedded image's own size and type must be what the header declares, before decoding."""
    kind = "JPEG" if spec.encoding == "jpeg" else "PNG"
    if spec.encoding == "jpeg":
        size = jpeg_size(data)
    else:
        info = png_info(data)
        size = None if info is None else info[:2]
        if info is not None and spec.encoding == "png16" and info[2:] != (_PNG_BIT_DEPTH_16, _PNG_GRAY):
            raise bad(f"{spec.key}.data", f"a PNG of bit depth {info[2]} and color type {info[3]}",
                      "a 16-bit grayscale PNG (bit depth 16, color type 0) for png16")
    if size is None:
        raise bad(f"{spec.key}.data", f"{spec.nbytes} bytes without a readable {kind} header",
                  f"a {kind} image ({spec.encoding})")
    if size != (spec.width, spec.height):
        raise bad(f"{spec.key}.width", f"{spec.width}x{spec.height} declared but the {kind} is "
                  f"{size[0]}x{size[1]}", "the declared size")


def _imdecode(spec: ImageSpec, data: memoryview, flags: int) -> NDArray[Any]:
    _check_compressed(spec, data)
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error as err:
        raise bad(f"{spec.key}.data", f"undecodable {spec.encoding} data ({err})", spec.encoding) from err
    if img is None:
        raise bad(f"{spec.key}.data", f"{spec.nbytes} bytes of undecodable {spec.encoding} data",
                  f"a valid {spec.encoding} image")
    return np.asarray(img)


def _decode_color(spec: ImageSpec, data: memoryview, *,
                  copy: bool) -> tuple[NDArray[np.uint8], ChannelOrder]:
    if spec.encoding in ("bgr8", "rgb8"):
        img = np.frombuffer(data, np.uint8).reshape(spec.height, spec.width, _COLOR_CHANNELS)
        order = ChannelOrder.BGR if spec.encoding == "bgr8" else ChannelOrder.RGB
        return (img.copy() if copy else img), order
    img = _imdecode(spec, data, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img.shape != (spec.height, spec.width, _COLOR_CHANNELS) or img.dtype != np.uint8:
        raise bad("color.data", describe(img), f"a {spec.width}x{spec.height} 3-channel 8-bit image")
    return img, ChannelOrder.BGR


def _decode_depth(spec: ImageSpec, data: memoryview) -> NDArray[np.float32]:
    if spec.encoding == "32FC1":
        raw = np.frombuffer(data, "<f4").reshape(spec.height, spec.width)
        with np.errstate(invalid="ignore"):
            invalid = ~(np.isnan(raw) | (np.isfinite(raw) & (raw >= 0)))
        if invalid.any():
            raise bad("depth", f"{int(invalid.sum())} negative or infinite values",
                      "metres >= 0, with 0 or NaN for no reading")
        depth = raw.astype(np.float32)  # native byte order, a private copy
        depth[depth == 0] = np.nan
    else:
        if spec.encoding == "16UC1":
            units: NDArray[Any] = np.frombuffer(data, "<u2").reshape(spec.height, spec.width)
        else:
            units = _imdecode(spec, data, cv2.IMREAD_UNCHANGED)
            if units.shape != (spec.height, spec.width) or units.dtype != np.uint16:
                raise bad("depth.data", describe(units), f"a {spec.width}x{spec.height} uint16 image")
        # no reading at all (a sensor blinded, a flat scene shot in color only) is a frame
        # too: the segmentation's color path answers it
        return depth_to_metres(units, spec.scale)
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
    view = bytes_view(payload)
    header, offset = read_header(view, lim)
    sequence = get_int(header, "sequence", "sequence", minimum=0)
    try:
        frame = _decode_body(view, header, offset, source=source, sequence=sequence, limits=lim,
                             copy=not isinstance(payload, bytes))
    except WireError as err:
        err.sequence = sequence
        raise
    return frame, header


def check_message(payload: Payload, *, limits: WireLimits | None = None) -> None:
    """Everything of a frame message that its preamble and header decide, without decoding
    an image: the header, intrinsics, image specs and sizes, pose and the payload length.

    Raises :class:`WireError` (with the sequence when it could be read) as
    :func:`decode_message` would; a message that passes may still fail there on its image
    data (a corrupt PNG, negative depth).  Cheap (a JSON parse): the service runs it as a
    message arrives, so junk never waits for a worker.
    """
    lim = limits or WireLimits()
    view = bytes_view(payload)
    header, offset = read_header(view, lim)
    sequence = get_int(header, "sequence", "sequence", minimum=0)
    try:
        _check_body(view, header, offset, limits=lim)
    except WireError as err:
        err.sequence = sequence
        raise


@dataclass(frozen=True, slots=True)
class _Body:
    """What the header of a message declares, checked against the message's length."""

    stamp_ns: int
    intrinsics: Intrinsics
    color: ImageSpec
    depth: ImageSpec
    pose: NDArray[np.float64] | None
    end: int


def _check_body(view: memoryview, header: dict[str, Any], offset: int, *,
                limits: WireLimits) -> _Body:
    stamp_ns = get_int(header, "stamp_ns", "stamp_ns", minimum=0)
    intrinsics = read_intrinsics(header)
    color = read_image_spec(header, "color", COLOR_ENCODINGS, limits)
    depth = read_image_spec(header, "depth", DEPTH_ENCODINGS, limits)
    if (depth.width, depth.height) != (color.width, color.height):
        raise bad("depth.width", f"{depth.width}x{depth.height}",
                  f"the color size {color.width}x{color.height} (depth registered to color)")
    if (intrinsics.width, intrinsics.height) != (color.width, color.height):
        raise bad("intrinsics.width", f"{intrinsics.width}x{intrinsics.height}",
                  f"the color size {color.width}x{color.height}")
    pose = read_pose(header)
    frame_id = header.get("frame_id")
    if frame_id is not None and not isinstance(frame_id, str):
        raise bad("frame_id", describe(frame_id), "a JSON string")
    expected = offset + color.nbytes + depth.nbytes
    if len(view) != expected:
        what = "message truncated" if len(view) < expected else f"{len(view) - expected} trailing bytes"
        raise bad("payload", f"{len(view)} bytes ({what})",
                  f"exactly {PREAMBLE_SIZE} + header_length {offset - PREAMBLE_SIZE} + color.bytes "
                  f"{color.nbytes} + depth.bytes {depth.nbytes} = {expected}")
    return _Body(stamp_ns, intrinsics, color, depth, pose, expected)


def _decode_body(view: memoryview, header: dict[str, Any], offset: int, *, source: str,
                 sequence: int, limits: WireLimits, copy: bool) -> Frame:
    b = _check_body(view, header, offset, limits=limits)
    split = offset + b.color.nbytes
    color_img, order = _decode_color(b.color, view[offset:split], copy=copy)
    depth_img = _decode_depth(b.depth, view[split:b.end])
    try:
        return Frame(color_img, depth_img, b.intrinsics, order, timestamp_ns=b.stamp_ns,
                     sequence=sequence, source=source, pose=b.pose)
    except ValidationError as err:
        raise bad(err.field, err.got, err.accepted) from err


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
        raise bad("color_encoding", encoding, "an encoding OpenCV can write")
    return bytes(np.asarray(buf).tobytes())


def _encode_depth(depth: NDArray[np.float32], encoding: str, scale: float) -> bytes:
    if encoding == "32FC1":
        return np.fmax(depth, np.float32(0.0)).astype("<f4").tobytes()  # fmax turns NaN into 0
    units = np.divide(depth, scale, dtype=np.float64)
    np.fmax(np.rint(units, out=units), 0.0, out=units)  # 0 = no reading on the wire
    top = float(units.max()) if units.size else 0.0
    if top > _UINT16_MAX:
        raise bad("depth_scale", f"{scale} with depths up to {top * scale:.3f} m",
                  f"a scale such that every depth / scale <= {_UINT16_MAX}, or depth_encoding='32FC1'")
    if encoding == "16UC1":
        return units.astype("<u2").tobytes()
    ok, buf = cv2.imencode(".png", units.astype(np.uint16))
    if not ok:
        raise bad("depth_encoding", encoding, "an encoding OpenCV can write")
    return bytes(np.asarray(buf).tobytes())


def encode_frame(frame: Frame, *, color_encoding: ColorEncoding = "bgr8",
                 depth_encoding: WireDepthEncoding = "16UC1", depth_scale: float = 0.001,
                 jpeg_quality: int = 90, frame_id: str | None = None) -> bytes:
    """Encode ``frame`` as a frame message (its source goes in the Zenoh key, not here).

    ``depth_scale`` is metres per unit for 16UC1/png16 (0.001 = millimetres); NaN depth is
    written as 0.  ``frame_id`` optionally names the camera frame.  Raises :class:`WireError`.
    """
    return b"".join(encode_frame_parts(frame, color_encoding=color_encoding,
                                       depth_encoding=depth_encoding, depth_scale=depth_scale,
                                       jpeg_quality=jpeg_quality, frame_id=frame_id))


def encode_frame_parts(frame: Frame, *, color_encoding: ColorEncoding = "bgr8",
                       depth_encoding: WireDepthEncoding = "16UC1", depth_scale: float = 0.001,
                       jpeg_quality: int = 90,
                       frame_id: str | None = None) -> tuple[bytes, bytes, bytes]:
    """:func:`encode_frame` as its three parts (preamble and header, color, depth), whose
    concatenation is the message: for writing it into a buffer of its own without a join."""
    for name, value, accepted in (("color_encoding", color_encoding, COLOR_ENCODINGS),
                                  ("depth_encoding", depth_encoding, DEPTH_ENCODINGS)):
        if value not in accepted:
            raise bad(name, repr(value), "one of " + ", ".join(accepted))
    lo, hi = _JPEG_QUALITY_RANGE
    if isinstance(jpeg_quality, bool) or not isinstance(jpeg_quality, int) or not lo <= jpeg_quality <= hi:
        raise bad("jpeg_quality", describe(jpeg_quality), f"an integer in [{lo}, {hi}]")
    scale = get_number(depth_scale, "depth_scale")
    if scale <= 0.0:
        raise bad("depth_scale", scale, "metres per unit > 0")
    if frame_id is not None and not isinstance(frame_id, str):
        raise bad("frame_id", describe(frame_id), "a string or None")
    h, w = frame.shape
    color = _encode_color(frame, color_encoding, jpeg_quality)
    depth = _encode_depth(frame.depth, depth_encoding, scale)
    depth_decl = {"encoding": depth_encoding, "width": w, "height": h, "bytes": len(depth)}
    intr = {k: v for k, v in frame.intrinsics.to_dict().items() if v or k != "distortion"}
    header: dict[str, Any] = {
        "sequence": frame.sequence, "stamp_ns": frame.timestamp_ns, "intrinsics": intr,
        "color": {"encoding": color_encoding, "width": w, "height": h, "bytes": len(color)},
        "depth": depth_decl | ({"scale": scale} if depth_encoding in SCALED_DEPTH else {}),
    }
    if frame.pose is not None:
        header["pose"] = [float(x) for x in np.asarray(frame.pose).reshape(-1)]
    if frame_id is not None:
        header["frame_id"] = frame_id
    text = json.dumps(header, separators=(",", ":"), allow_nan=False, ensure_ascii=False).encode("utf-8")
    return PREAMBLE.pack(MAGIC, VERSION, len(text)) + text, color, depth
