"""The frame message's framing and header keys (docs/protocol.md §2; service.net.wire and
service.net.wireheader): truncated, random and corrupted messages, bad versions and lengths,
missing and bad header values, each refused with a WireError naming the field."""

from __future__ import annotations

import json
import re
import struct
from typing import Any

import numpy as np
import pytest

from segmentation.core.errors import ValidationError
from segmentation.frame import Frame
from service.net.wire import (
    DEPTH_ENCODINGS,
    MAGIC,
    WireError,
    WireLimits,
    decode_frame,
    encode_frame,
)
from tests.service.wire_helpers import DELETE, H, W, build, decode, make_frame, mutated, split

# ------------------------------------------------------------------ framing: truncated, random, version


def test_truncated_at_every_cut_point() -> None:
    msg = encode_frame(make_frame(w=8, h=6))
    for cut in range(len(msg)):
        with pytest.raises(WireError, match="truncated") as info:
            decode(msg[:cut])
        assert info.value.field in {"magic", "header_length", "payload"}, cut


def test_random_bytes_are_rejected() -> None:
    rng = np.random.default_rng(1234)
    for i in range(500):
        junk = rng.integers(0, 256, int(rng.integers(0, 2000)), dtype=np.uint8).tobytes()
        if i % 2:
            junk = MAGIC + struct.pack("<HI", 1, int(rng.integers(0, 300))) + junk
        with pytest.raises(WireError):
            decode(junk)


def test_random_corruption_never_escapes_as_another_exception() -> None:
    msg = encode_frame(make_frame(w=16, h=12), color_encoding="png", depth_encoding="png16")
    rng = np.random.default_rng(99)
    outcomes = {"ok": 0, "rejected": 0}
    fields: list[tuple[str, str]] = []
    for _ in range(1500):
        bad = bytearray(msg)
        for pos in rng.integers(0, len(bad), int(rng.integers(1, 4))):
            bad[pos] = int(rng.integers(0, 256))
        try:
            decode(bytes(bad))
            outcomes["ok"] += 1
        except WireError as err:
            fields.append((err.field, str(err)))
            outcomes["rejected"] += 1
    assert outcomes["rejected"] > 0
    assert all(field and text.startswith(field + ": ") for field, text in fields)


def test_bad_magic_and_unknown_version() -> None:
    msg = encode_frame(make_frame())
    with pytest.raises(WireError, match=r"^magic: got b'RGBX'"):
        decode(b"RGBX" + msg[4:])
    with pytest.raises(WireError, match=r"^version: got 2; accepted: versions 1$"):
        decode(msg[:4] + struct.pack("<H", 2) + msg[6:])


def test_header_too_long_and_header_length_beyond_message() -> None:
    header, color, depth = split(encode_frame(make_frame()))
    padded = json.dumps(header).encode() + b" " * 70_000
    with pytest.raises(WireError, match=r"^header_length: got \d+; "
                                        r"accepted: at most max_header_bytes = 65536"):
        decode(build(padded, color, depth))
    assert decode(build(padded, color, depth), limits=WireLimits(max_header_bytes=100_000)).shape == (H, W)
    with pytest.raises(WireError, match=r"^header_length: got 5000 but only \d+ bytes follow"):
        decode(build(b"{}", b"", b"", header_length=5000))


@pytest.mark.parametrize(("text", "pattern"), [
    (b"{not json", r"^header: got 9 bytes that are not UTF-8 JSON"),
    (b"\xff\xfe{}", r"^header: got 4 bytes that are not UTF-8 JSON"),
    (b"[1, 2]", r"^header: got a JSON list; accepted: a JSON object"),
    (b"[" * 30_000 + b"]" * 30_000, r"^header: .*not UTF-8 JSON"),
])
def test_header_that_is_not_a_json_object(text: bytes, pattern: str) -> None:
    with pytest.raises(WireError, match=pattern) as info:
        decode(build(text, b"", b""))
    assert info.value.__cause__ is not None or "list" in pattern


def test_trailing_bytes() -> None:
    with pytest.raises(WireError, match=r"^payload: got \d+ bytes \(5 trailing bytes\); "
                                        r"accepted: exactly 10 \+"):
        decode(encode_frame(make_frame()) + b"\0" * 5)


# ------------------------------------------------------------------ header keys


@pytest.mark.parametrize("key", ["sequence", "stamp_ns", "intrinsics", "color", "depth", "intrinsics__fx",
                                 "color__encoding", "color__bytes", "depth__width", "depth__scale"])
def test_missing_required_key_is_named(key: str) -> None:
    field = key.replace("__", ".")
    with pytest.raises(WireError, match=rf"^{re.escape(field)}: got no such key"):
        decode(mutated(**{key: DELETE}))


@pytest.mark.parametrize("value", [-1, 1.5, True, "7", None, 2**64])
def test_sequence_must_be_a_uint64_integer(value: object) -> None:
    with pytest.raises(WireError, match=r"^sequence: got .*; accepted: a JSON integer in \[0, "):
        decode(mutated(sequence=value))


def test_error_carries_the_sequence_once_readable() -> None:
    with pytest.raises(WireError) as info:
        decode(mutated(stamp_ns=-5))
    assert info.value.field == "stamp_ns" and info.value.sequence == 42


@pytest.mark.parametrize(("key", "value", "pattern"), [
    ("color__encoding", "yuv422", r"^color\.encoding: got 'yuv422'; accepted: one of bgr8, rgb8, jpeg, png$"),
    ("depth__encoding", "16UC2", r"^depth\.encoding: got '16UC2'; accepted: one of 16UC1, 32FC1, png16$"),
    ("depth__encoding", 16, r"^depth\.encoding: got 16;"),
])
def test_unknown_encoding(key: str, value: object, pattern: str) -> None:
    with pytest.raises(WireError, match=pattern):
        decode(mutated(**{key: value}))


def test_dimensions_disagreeing_with_payload() -> None:
    with pytest.raises(WireError, match=rf"^color\.bytes: got 1000; "
                                        rf"accepted: width\*height\*3 = {W * H * 3} for bgr8"):
        decode(mutated(color__bytes=1000))
    with pytest.raises(WireError, match=rf"^depth\.bytes: got 1000; "
                                        rf"accepted: width\*height\*2 = {W * H * 2} for 16UC1"):
        decode(mutated(depth__bytes=1000))
    # width and height swapped: same byte count, but not the intrinsics' size
    with pytest.raises(WireError, match=r"^depth\.width: got 48x64; accepted: the color size 64x48"):
        decode(mutated(depth__width=H, depth__height=W))


def test_color_and_depth_of_different_sizes() -> None:
    f, small = make_frame(), make_frame(w=W // 2, h=H // 2)
    header, color, _ = split(encode_frame(f))
    small_header, _, small_depth = split(encode_frame(small))
    header["depth"] = small_header["depth"]
    with pytest.raises(WireError, match=r"^depth\.width: got 32x24; "
                                        r"accepted: the color size 64x48 \(depth registered"):
        decode(build(header, color, small_depth))


def test_intrinsics_of_another_size() -> None:
    with pytest.raises(WireError, match=r"^intrinsics\.width: got 640x480; accepted: the color size 64x48"):
        decode(mutated(intrinsics__width=640, intrinsics__height=480))


@pytest.mark.parametrize(("key", "literal", "pattern"), [
    ("fx", "NaN", r"^intrinsics\.fx: got nan; accepted: a finite JSON number"),
    ("cy", "Infinity", r"^intrinsics\.cy: got inf; accepted: a finite JSON number"),
    ("fy", "1e400", r"^intrinsics\.fy: got inf;"),
    ("fx", "-5.0", r"^intrinsics\.fx: got -5\.0; accepted: a finite number > 0"),
    ("cx", '"320"', r"^intrinsics\.cx: got '320'; accepted: a finite JSON number"),
])
def test_non_finite_or_invalid_intrinsics(key: str, literal: str, pattern: str) -> None:
    header, color, depth = split(encode_frame(make_frame()))
    header["intrinsics"][key] = "@@"
    text = json.dumps(header).replace('"@@"', literal).encode()
    with pytest.raises(WireError, match=pattern):
        decode(build(text, color, depth))


def test_invalid_distortion_is_chained_to_the_validation_error() -> None:
    with pytest.raises(WireError, match=r"^intrinsics\.distortion: got 3 coefficients") as info:
        decode(mutated(intrinsics__distortion=[0.1, 0.2, 0.3]))
    assert isinstance(info.value.__cause__, ValidationError)
    with pytest.raises(WireError, match=r"^intrinsics\.distortion\[1\]: got 'x'"):
        decode(mutated(intrinsics__distortion=[0.1, "x", 0, 0]))


@pytest.mark.parametrize("depth_encoding", DEPTH_ENCODINGS)
def test_all_zero_depth_is_a_frame_without_readings(depth_encoding: Any) -> None:
    """A frame with no depth reading at all decodes (the segmentation's color path answers
    it, issue 14), its depth all NaN."""
    f = make_frame()
    empty = Frame(f.color, np.zeros((H, W), np.float32), f.intrinsics)
    got = decode(encode_frame(empty, depth_encoding=depth_encoding))
    assert got.depth.shape == (H, W) and bool(np.isnan(got.depth).all())
    np.testing.assert_array_equal(got.bgr(), f.bgr())


def test_32fc1_all_nan_negative_or_infinite() -> None:
    header, color, _ = split(encode_frame(make_frame(), depth_encoding="32FC1"))
    nan = np.full((H, W), np.nan, "<f4")
    assert bool(np.isnan(decode(build(header, color, nan.tobytes())).depth).all())  # no reading
    for bad in (-1.0, np.inf):
        values = np.ones((H, W), "<f4")
        values[3, 4] = bad
        with pytest.raises(WireError, match=r"^depth: got 1 negative or infinite values"):
            decode(build(header, color, values.tobytes()))


@pytest.mark.parametrize(("changes", "pattern"), [
    ({"depth__scale": 0}, r"^depth\.scale: got 0\.0; accepted: metres per unit > 0"),
    ({"depth__scale": "mm"}, r"^depth\.scale: got 'mm'"),
    ({"pose": [1.0] * 15}, r"^pose: got .*; accepted: a list of 16 numbers"),
    ({"pose": [1.0] * 15 + ["x"]}, r"^pose\[15\]: got 'x'"),
    ({"frame_id": 5}, r"^frame_id: got 5; accepted: a JSON string"),
    ({"intrinsics": [1, 2]}, r"^intrinsics: got \[1, 2\]; accepted: a JSON object"),
    ({"color__width": 0}, r"^color\.width: got 0; accepted: a JSON integer in \[1, "),
])
def test_other_bad_header_values(changes: dict[str, Any], pattern: str) -> None:
    with pytest.raises(WireError, match=pattern):
        decode(mutated(**changes))


def test_32fc1_with_a_scale_is_rejected() -> None:
    header, color, depth = split(encode_frame(make_frame(), depth_encoding="32FC1"))
    header["depth"]["scale"] = 0.001
    with pytest.raises(WireError, match=r"^depth\.scale: got 0\.001; accepted: absent \(or 1\) for 32FC1"):
        decode(build(header, color, depth))


def test_empty_source_is_rejected() -> None:
    with pytest.raises(WireError, match=r"^source: "):
        decode_frame(encode_frame(make_frame()), source="")
