"""Properties of the frame message: every lossless frame round-trips exactly, and no byte
string (random, a valid message garbled, or a valid message with a header field replaced by
any JSON value) makes the decoder fail with anything but :class:`WireError`."""

from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from segmentation.frame import (
    MAX_FOCAL_PER_SIDE,
    PRINCIPAL_MARGIN,
    ChannelOrder,
    Frame,
    Intrinsics,
    depth_to_metres,
)
from service.net.wire import MAGIC, VERSION, WireError, decode_frame, decode_message, encode_frame

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SOURCE = "robot1/head_cam"

_finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
_json_scalar = (st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.text(max_size=8)
                | st.floats(allow_nan=False, allow_infinity=False))
_json = st.recursive(_json_scalar, lambda inner: st.lists(inner, max_size=4)
                     | st.dictionaries(st.text(max_size=6), inner, max_size=4), max_leaves=12)


@st.composite
def frames(draw: st.DrawFn) -> Frame:
    """A small frame whose depth is millimetre-exact (0 = a hole), any order, pose or not."""
    w = draw(st.integers(1, 12))
    h = draw(st.integers(-(-w // 4), min(12, 4 * w)))  # within WireLimits.max_aspect (4)
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    raw = rng.integers(0, 20_000, (h, w)).astype(np.uint16)
    raw[rng.random((h, w)) < draw(st.floats(0, 1))] = 0
    focal = st.floats(0.5, min(2000.0, MAX_FOCAL_PER_SIDE * max(w, h)))  # Intrinsics' bounds
    fx, fy = draw(focal), draw(focal)
    distortion = draw(st.sampled_from([0, 4, 5, 8]).flatmap(
        lambda n: st.tuples(*[st.floats(-0.5, 0.5)] * n)))
    cx = draw(st.floats(-PRINCIPAL_MARGIN * w, (1 + PRINCIPAL_MARGIN) * w))
    cy = draw(st.floats(-PRINCIPAL_MARGIN * h, (1 + PRINCIPAL_MARGIN) * h))
    intr = Intrinsics(fx, fy, cx, cy, w, h, distortion)
    pose = draw(st.none() | st.lists(_finite, min_size=16, max_size=16))
    return Frame(color, depth_to_metres(raw, 0.001), intr, draw(st.sampled_from(ChannelOrder)),
                 timestamp_ns=draw(st.integers(0, 2**62)), sequence=draw(st.integers(0, 2**62)),
                 source=SOURCE, pose=None if pose is None else np.reshape(pose, (4, 4)))


def _decodes_or_wire_error(msg: bytes) -> Frame | None:
    """The decoded frame, or None after a WireError (any other exception fails the test)."""
    try:
        frame = decode_frame(msg, source=SOURCE)
    except WireError:
        return None
    assert frame.depth.shape == frame.color.shape[:2] == (frame.intrinsics.height, frame.intrinsics.width)
    return frame


@FAST
@given(frame=frames(), color=st.sampled_from(["bgr8", "rgb8", "png"]),
       depth=st.sampled_from(["16UC1", "png16", "32FC1"]), frame_id=st.none() | st.text(max_size=12))
def test_lossless_frames_round_trip_exactly(frame: Frame, color: Any, depth: Any,
                                            frame_id: str | None) -> None:
    msg = encode_frame(frame, color_encoding=color, depth_encoding=depth, frame_id=frame_id)
    got, header = decode_message(msg, source=SOURCE)
    np.testing.assert_array_equal(got.bgr(), frame.bgr())
    np.testing.assert_array_equal(got.depth, frame.depth)  # holes: NaN on both sides
    assert got.intrinsics == frame.intrinsics
    assert (got.timestamp_ns, got.sequence, got.source) == (frame.timestamp_ns, frame.sequence, SOURCE)
    assert header.get("frame_id") == frame_id
    if frame.pose is None:
        assert got.pose is None
    else:
        assert got.pose is not None
        np.testing.assert_array_equal(got.pose, frame.pose)


@FAST
@given(data=st.binary(max_size=256), prefix=st.sampled_from([b"", MAGIC, MAGIC + struct.pack("<H", VERSION)]))
def test_random_bytes_raise_only_wire_error(data: bytes, prefix: bytes) -> None:
    _decodes_or_wire_error(prefix + data)


@FAST
@given(frame=frames(), color=st.sampled_from(["bgr8", "rgb8", "png", "jpeg"]),
       depth=st.sampled_from(["16UC1", "png16", "32FC1"]), data=st.data())
def test_garbled_messages_raise_only_wire_error(frame: Frame, color: Any, depth: Any,
                                                data: st.DataObject) -> None:
    msg = bytearray(encode_frame(frame, color_encoding=color, depth_encoding=depth))
    n = struct.unpack_from("<I", msg, 6)[0]
    c = json.loads(msg[10:10 + n])["color"]["bytes"]
    parts = [(0, 10), (10, 10 + n), (10 + n, 10 + n + c), (10 + n + c, len(msg))]

    def position(label: str) -> int:  # preamble, header, color or depth: each as likely
        lo, hi = data.draw(st.sampled_from(parts), label=label)
        return data.draw(st.integers(lo, max(lo, hi - 1)), label=label)

    for _ in range(data.draw(st.integers(0, 6), label="edits")):
        msg[min(position("edit"), len(msg) - 1)] = data.draw(st.integers(0, 255))
    at = position("at")
    how = data.draw(st.sampled_from(["keep", "cut", "insert"]), label="how")
    if how == "cut":
        del msg[at:]
    elif how == "insert":
        msg[at:at] = data.draw(st.binary(min_size=1, max_size=8))
    _decodes_or_wire_error(bytes(msg))


@FAST
@given(frame=frames(), depth=st.sampled_from(["16UC1", "png16", "32FC1"]), pick=st.integers(0, 10**6),
       value=_json, delete=st.booleans(), whole=st.booleans())
def test_any_json_in_a_header_field_raises_only_wire_error(frame: Frame, depth: Any, pick: int,
                                                           value: Any, delete: bool,
                                                           whole: bool) -> None:
    msg = encode_frame(frame, depth_encoding=depth, frame_id="cam")
    n = struct.unpack_from("<I", msg, 6)[0]
    header, payload = json.loads(msg[10:10 + n]), msg[10 + n:]
    if whole:
        header = value
    else:  # one field, at the top or inside an object (color.width, intrinsics.fx, ...)
        places = [(header, k) for k in header] + [
            (v, k) for v in header.values() if isinstance(v, dict) for k in v]
        obj, key = places[pick % len(places)]
        if delete:
            del obj[key]
        else:
            obj[key] = value
    text = json.dumps(header).encode()
    _decodes_or_wire_error(MAGIC + struct.pack("<HI", VERSION, len(text)) + text + payload)
