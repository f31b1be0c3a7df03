"""The frame message: round trips of every encoding, and every bad input the issue lists."""

from __future__ import annotations

import pickle
import re
import struct
import tracemalloc
from typing import Any

import cv2
import numpy as np
import pytest

from segmentation.core.errors import FormatError, RgbdDetectError, ValidationError
from segmentation.frame import ChannelOrder, Frame, Intrinsics, depth_to_metres
from service.net.wire import (
    COLOR_ENCODINGS,
    DEPTH_ENCODINGS,
    WireError,
    WireLimits,
    check_message,
    decode_frame,
    encode_frame,
    peek_header,
)
from tests.service.wire_helpers import (
    DIST,
    JPEG_MEAN_TOLERANCE,
    POSE,
    PROTOCOL_MD,
    H,
    W,
    assert_same_depth,
    build,
    decode,
    make_frame,
    mutated,
    split,
)

# ------------------------------------------------------------------ round trips


@pytest.mark.parametrize("depth_encoding", DEPTH_ENCODINGS)
@pytest.mark.parametrize("color_encoding", COLOR_ENCODINGS)
def test_round_trip_every_encoding(color_encoding: Any, depth_encoding: Any) -> None:
    f = make_frame()
    assert np.isnan(f.depth).any()  # holes go out as 0 and come back as NaN
    msg = encode_frame(f, color_encoding=color_encoding, depth_encoding=depth_encoding)
    header = peek_header(msg)
    assert (header["color"]["encoding"], header["depth"]["encoding"]) == (color_encoding, depth_encoding)
    g = decode(msg)
    if color_encoding == "jpeg":
        diff = np.abs(g.bgr().astype(np.int16) - f.bgr().astype(np.int16))
        assert diff.mean() < JPEG_MEAN_TOLERANCE
        assert not np.array_equal(g.bgr(), f.bgr())  # it really went through JPEG
    else:
        np.testing.assert_array_equal(g.bgr(), f.bgr())
    assert g.channel_order is (ChannelOrder.RGB if color_encoding == "rgb8" else ChannelOrder.BGR)
    assert_same_depth(g.depth, f.depth)
    assert g.depth.dtype == np.float32
    assert g.intrinsics == f.intrinsics and g.intrinsics.distortion == DIST
    assert (g.sequence, g.timestamp_ns, g.source) == (42, 1_700_000_000_123_456_789, "robot1/head_cam")
    assert g.pose is not None
    np.testing.assert_array_equal(g.pose, POSE)


def test_rgb_frame_encodes_as_bgr8_and_rgb8_without_swapping_colors() -> None:
    f = make_frame(order=ChannelOrder.RGB)
    for enc in ("bgr8", "rgb8"):
        np.testing.assert_array_equal(decode(encode_frame(f, color_encoding=enc)).bgr(), f.bgr())


def test_32fc1_keeps_sub_millimetre_depth_and_other_scales_work() -> None:
    f = make_frame()
    fine = Frame(f.color, (f.depth + np.float32(0.00037)).astype(np.float32), f.intrinsics)
    assert_same_depth(decode(encode_frame(fine, depth_encoding="32FC1")).depth, fine.depth)
    tum = Frame(f.color, depth_to_metres(np.full((H, W), 5000, np.uint16), "tum"), f.intrinsics)
    msg = encode_frame(tum, depth_scale=1 / 5000)
    assert peek_header(msg)["depth"]["scale"] == pytest.approx(0.0002)
    np.testing.assert_allclose(decode(msg).depth, 1.0, rtol=1e-6)


def test_optional_keys_absent_and_frame_id_present() -> None:
    f = make_frame(pose=None, distortion=())
    header = peek_header(encode_frame(f))
    assert "pose" not in header and "distortion" not in header["intrinsics"] and "frame_id" not in header
    g = decode(encode_frame(f))
    assert g.pose is None and g.intrinsics.distortion == ()
    assert peek_header(encode_frame(f, frame_id="head_cam_optical"))["frame_id"] == "head_cam_optical"


def test_decoded_frame_is_read_only_and_independent_of_a_mutable_buffer() -> None:
    msg = bytearray(encode_frame(make_frame(), depth_encoding="32FC1"))
    g = decode(msg)
    before = g.bgr().copy()
    msg[-(W * H * 4) - 1] ^= 0xFF  # last color byte
    np.testing.assert_array_equal(g.bgr(), before)
    with pytest.raises(ValueError, match="read-only"):
        g.color[0, 0, 0] = 1
    assert decode(memoryview(bytes(msg))).shape == (H, W)


def test_worked_example_in_protocol_md_decodes() -> None:
    text = PROTOCOL_MD.read_text(encoding="utf-8")
    block = text.split("<!-- worked-example-hex")[1].split("```")[1]
    hexes = [line.split(":", 1)[1][:48] for line in block.strip().splitlines()]
    msg = bytes.fromhex("".join(hexes))
    assert len(msg) == 270 and msg[:10].hex(" ") == "52 47 42 44 01 00 fa 00 00 00"
    f = decode_frame(msg, source="demo_cam")
    assert f.shape == (1, 2) and f.sequence == 7 and f.timestamp_ns == 1_700_000_000_000_000_000
    np.testing.assert_array_equal(f.bgr(), [[[255, 0, 0], [0, 0, 255]]])
    assert f.depth[0, 0] == np.float32(1.0) and np.isnan(f.depth[0, 1])
    # and our encoder produces exactly those bytes
    assert encode_frame(f) == msg


def test_peek_header_does_not_decode_images() -> None:
    header, color, depth = split(encode_frame(make_frame(), color_encoding="jpeg"))
    broken = build(header, b"\0" * len(color), depth)
    assert peek_header(broken)["sequence"] == 42
    with pytest.raises(WireError, match=r"^color\.data: "):
        decode(broken)


# ------------------------------------------------------------------ limits: no allocation before checks


def test_oversized_declaration_is_rejected_before_any_allocation() -> None:
    header, color, depth = split(encode_frame(make_frame()))
    for key in ("color", "depth", "intrinsics"):
        header[key].update(width=100_000, height=100_000)
    header["color"]["bytes"] = 100_000 * 100_000 * 3
    msg = build(header, color, depth)
    tracemalloc.start()
    try:
        with pytest.raises(WireError, match=r"^color\.width: got 100000x100000 = 10000000000 pixels; "
                                            r"accepted: at most max_pixels = 8294400"):
            decode(msg)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 1_000_000  # 30 GB declared; far less than one image allocated


def test_oversized_jpeg_declaration_is_rejected_before_decoding() -> None:
    header, color, depth = split(encode_frame(make_frame(), color_encoding="jpeg"))
    header["color"].update(width=100_000, height=100)
    with pytest.raises(WireError, match=r"^color\.width: got 100000x100 = 10000000 pixels; .*max_pixels"):
        decode(build(header, color, depth))


def test_custom_limits() -> None:
    msg = encode_frame(make_frame())
    with pytest.raises(WireError, match=r"^color\.width: got 64x48 = 3072 pixels; "
                                        r"accepted: at most max_pixels = 100"):
        decode(msg, limits=WireLimits(max_pixels=100))
    with pytest.raises(WireError, match=r"^payload: got \d+ bytes; accepted: at most max_bytes = 1000"):
        decode(msg, limits=WireLimits(max_bytes=1000))
    with pytest.raises(WireError, match=r"^color\.bytes: got 20000; accepted: at most max_bytes = 16000"):
        decode(mutated(color__bytes=20_000), limits=WireLimits(max_bytes=16_000))
    with pytest.raises(ValidationError, match="WireLimits.max_pixels"):
        WireLimits(max_pixels=0)


@pytest.mark.parametrize(("w", "h", "side", "aspect"), [
    (1, 8_294_400, "height", "8.294e+06"), (8_294_400, 1, "width", "8.294e+06"),
    (1000, 4001, "height", "4.001"), (401, 100, "width", "4.01")])
def test_a_frame_beyond_max_aspect_is_refused_naming_the_longer_side(
        w: int, h: int, side: str, aspect: str) -> None:
    header = split(encode_frame(make_frame()))[0]
    for key in ("color", "depth", "intrinsics"):  # within max_pixels, and every byte count right
        header[key].update(width=w, height=h)
    header["intrinsics"].update(cx=w / 2, cy=h / 2)  # a principal point inside the image
    header["color"]["bytes"], header["depth"]["bytes"] = w * h * 3, w * h * 2
    msg = build(header, b"\0" * (w * h * 3), b"\0" * (w * h * 2))
    with pytest.raises(WireError, match=rf"^color\.{side}: got {w}x{h} \(aspect {re.escape(aspect)}:1\); "
                                        r"accepted: a longer side at most max_aspect = 4 times the shorter"):
        decode(msg)


@pytest.mark.parametrize(("w", "h"), [(1440, 5760), (5760, 1440), (2160, 3840), (4, 1)])
def test_frames_at_max_aspect_and_max_pixels_decode(w: int, h: int) -> None:
    f = Frame(np.zeros((h, w, 3), np.uint8), np.ones((h, w), np.float32),
              Intrinsics(w, w, w / 2, h / 2, w, h))
    assert decode(encode_frame(f)).shape == (h, w)
    assert decode(encode_frame(f), limits=WireLimits(max_aspect=4.0)).shape == (h, w)


def test_max_aspect_is_a_setting() -> None:
    msg = encode_frame(make_frame(w=64, h=48))  # 1.33:1
    with pytest.raises(WireError, match=r"^color\.width: got 64x48 \(aspect 1\.333:1\); accepted: "
                                        r"a longer side at most max_aspect = 1\.2 times"):
        decode(msg, limits=WireLimits(max_aspect=1.2))
    assert decode(msg, limits=WireLimits(max_aspect=1.5)).shape == (48, 64)
    for bad_value in (0.5, float("inf"), float("nan"), True):
        with pytest.raises(ValidationError,
                           match=r"WireLimits\.max_aspect: got .*; accepted: a finite number >= 1"):
            WireLimits(max_aspect=bad_value)


def test_embedded_image_size_must_match_the_declaration() -> None:
    f, small = make_frame(), make_frame(w=W // 2, h=H // 2)
    header, _, depth = split(encode_frame(f))
    big_jpeg = split(encode_frame(make_frame(w=2 * W, h=2 * H), color_encoding="jpeg"))[1]
    header["color"].update(encoding="jpeg", bytes=len(big_jpeg))
    with pytest.raises(WireError, match=r"^color\.width: got 64x48 declared but the JPEG is 128x96"):
        decode(build(header, big_jpeg, depth))
    # a PNG whose IHDR claims a huge image: refused from its header, never decompressed
    png = bytearray(split(encode_frame(small, color_encoding="png"))[1])
    png[16:24] = struct.pack(">II", 100_000, 100_000)
    header["color"].update(encoding="png", bytes=len(png))
    with pytest.raises(WireError, match=r"^color\.width: got 64x48 declared but the PNG is 100000x100000"):
        decode(build(header, bytes(png), depth))


def test_bad_compressed_data() -> None:
    header, color, depth = split(encode_frame(make_frame(), color_encoding="jpeg", depth_encoding="png16"))
    header["color"]["bytes"] = 10
    with pytest.raises(WireError, match=r"^color\.data: got 10 bytes without a readable JPEG header"):
        decode(build(header, b"0123456789", depth))
    header["color"]["bytes"] = len(color)
    ok, png8 = cv2.imencode(".png", np.full((H, W), 7, np.uint8))
    assert ok
    header["depth"]["bytes"] = len(png8)
    with pytest.raises(WireError, match=r"^depth\.data: got a PNG of bit depth 8 and color type 0; "
                                        r"accepted: a 16-bit grayscale PNG"):
        decode(build(header, color, png8.tobytes()))
    # right header, broken body
    broken = depth[:40] + b"\0" * (len(depth) - 40)
    header["depth"]["bytes"] = len(broken)
    with pytest.raises(WireError, match=r"^depth\.data: "):
        decode(build(header, color, broken))


# ------------------------------------------------------------------ the error type and the encoder


def test_wire_error_is_a_format_error_that_pickles() -> None:
    with pytest.raises(WireError) as info:
        decode(mutated(color__encoding="yuv"))
    err = info.value
    assert isinstance(err, FormatError) and isinstance(err, RgbdDetectError)
    assert err.field == "color.encoding" and err.sequence == 42
    again = pickle.loads(pickle.dumps(err))
    assert (again.field, again.problem, again.sequence, str(again)) == (err.field, err.problem, 42, str(err))


def test_encoder_rejects_bad_options_and_unrepresentable_depth() -> None:
    f = make_frame()
    with pytest.raises(WireError, match=r"^color_encoding: got 'bgra8'"):
        encode_frame(f, color_encoding="bgra8")  # type: ignore[arg-type]
    with pytest.raises(WireError, match=r"^depth_encoding: got 'mm'"):
        encode_frame(f, depth_encoding="mm")  # type: ignore[arg-type]
    with pytest.raises(WireError, match=r"^jpeg_quality: got 101"):
        encode_frame(f, jpeg_quality=101)
    with pytest.raises(WireError, match=r"^depth_scale: got -1\.0"):
        encode_frame(f, depth_scale=-1.0)
    far = Frame(f.color, np.full((H, W), 70.0, np.float32), f.intrinsics)
    with pytest.raises(WireError, match=r"^depth_scale: got 0\.001 with depths up to 70\.000 m"):
        encode_frame(far)
    assert decode(encode_frame(far, depth_scale=0.01)).depth[0, 0] == pytest.approx(70.0)


def test_check_message_decides_what_the_header_decides() -> None:
    """check_message (run as a message arrives) refuses what the header alone shows, with the
    same error as decoding, and leaves image data to the decoder."""
    good = encode_frame(make_frame())
    check_message(good)
    header, color, depth = split(good)
    header["color"]["width"] = 0
    bad_header = build(header, color, depth)
    with pytest.raises(WireError) as by_check:
        check_message(bad_header)
    with pytest.raises(WireError) as by_decode:
        decode(bad_header)
    assert str(by_check.value) == str(by_decode.value) and "color.width" in str(by_check.value)
    assert by_check.value.sequence == header["sequence"]
    with pytest.raises(WireError, match=r"^payload: got \d+ bytes \(message truncated\)"):
        check_message(good[:-1])
    h32, c32, d32 = split(encode_frame(make_frame(), depth_encoding="32FC1"))
    negative = build(h32, c32, np.full(len(d32) // 4, -1.0, "<f4").tobytes())
    check_message(negative)  # the header is fine: only decoding reads the depth values
    with pytest.raises(WireError, match=r"^depth: got \d+ negative or infinite values"):
        decode(negative)
