"""The malformed messages of bench/fuzz.py, one maker per kind: ``make(rng, valid) -> bytes``
from a valid frame message (the list is in bench/fuzz.py's docstring)."""

from __future__ import annotations

import functools
import json
import math
import struct
from collections.abc import Callable

import numpy as np

from service.net.wireheader import MAGIC, PREAMBLE, VERSION

__all__ = ["KINDS", "TALL", "VALID_KINDS", "Maker", "join", "split"]

TALL = (1, 8_294_400)  # a 1 x 8,294,400 frame: 8.3 M pixels, within 4 x 1080p
BOMB_SIDE = 65535
HEADER_SPAN = 400  # bytes after the preamble that bit flips favour (a header is ~300 bytes)

Maker = Callable[[np.random.Generator, bytes], bytes]


def split(msg: bytes) -> tuple[dict[str, object], bytes]:
    """A frame message's header (parsed) and its payloads."""
    _, _, n = PREAMBLE.unpack_from(msg)
    start = PREAMBLE.size
    return json.loads(msg[start:start + n]), msg[start + n:]


def join(header: object, body: bytes, *, raw_header: bytes | None = None) -> bytes:
    text = raw_header if raw_header is not None else json.dumps(header).encode()
    return PREAMBLE.pack(MAGIC, VERSION, len(text)) + text + body


def random_bytes(rng: np.random.Generator, valid: bytes) -> bytes:
    return rng.bytes(int(rng.integers(0, 4096)))


def truncated(rng: np.random.Generator, valid: bytes) -> bytes:
    return valid[: int(rng.integers(0, len(valid)))]


def bit_flipped(rng: np.random.Generator, valid: bytes) -> bytes:
    b = bytearray(valid)
    head = PREAMBLE.size + HEADER_SPAN  # most flips land in the preamble and the header
    for _ in range(int(rng.integers(1, 9))):
        i = int(rng.integers(0, head if rng.random() < 0.7 else len(b)))
        b[i] ^= 1 << int(rng.integers(0, 8))
    return bytes(b)


_FIELDS = (("color", "width"), ("color", "height"), ("depth", "width"), ("depth", "bytes"),
           ("color", "bytes"), ("intrinsics", "fx"), ("intrinsics", "cx"), ("depth", "scale"))
_VALUES: tuple[object, ...] = (0, -1, 2**31, 2**63, math.nan, math.inf, -math.inf, "640", None,
                               [1, 2], {"a": 1}, 1e308, True)


def header_field(rng: np.random.Generator, valid: bytes) -> bytes:
    header, body = split(valid)
    choice = int(rng.integers(0, 4))
    if choice == 0:  # one field at or past its limit
        table, key = _FIELDS[int(rng.integers(0, len(_FIELDS)))]
        sub = header[table]
        if isinstance(sub, dict):
            sub[key] = _VALUES[int(rng.integers(0, len(_VALUES)))]
        return join(header, body)
    if choice == 1:  # a key missing
        key = ("sequence", "stamp_ns", "intrinsics", "color", "depth")[int(rng.integers(0, 5))]
        header.pop(key, None)
        return join(header, body)
    if choice == 2:  # deep nesting in place of the header
        depth = int(rng.integers(100, 5000))
        return join(None, body, raw_header=b"[" * depth + b"]" * depth)
    return join(None, body, raw_header=rng.bytes(int(rng.integers(1, 200))))  # not JSON


def image_bomb(rng: np.random.Generator, valid: bytes) -> bytes:
    """A PNG or JPEG color payload whose own header claims a 65535 x 65535 image."""
    header, _ = split(valid)
    if rng.random() < 0.5:
        ihdr = struct.pack(">IIBBBBB", BOMB_SIDE, BOMB_SIDE, 8, 2, 0, 0, 0)
        data = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr + b"\0" * 4 + rng.bytes(64)
        enc = "png"
    else:
        sof = b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, BOMB_SIDE, BOMB_SIDE, 1) + b"\x01\x11\x00"
        data = b"\xff\xd8" + sof + rng.bytes(64)
        enc = "jpeg"
    header["color"] = {"encoding": enc, "width": BOMB_SIDE, "height": BOMB_SIDE, "bytes": len(data)}
    depth = b"\0" * 8
    header["depth"] = {"encoding": "16UC1", "width": 2, "height": 2, "bytes": len(depth), "scale": 0.001}
    return join(header, data + depth)


def tall_frame(rng: np.random.Generator, valid: bytes) -> bytes:
    """A raw 1 x 8,294,400 frame (or its transpose): within the pixel and byte limits."""
    return _tall(valid, rng.random() < 0.5)


@functools.lru_cache(maxsize=16)
def _tall(valid: bytes, upright: bool) -> bytes:
    """The 41 MB message, made once per base frame and side (building it costs the fuzzer
    ~50 ms of CPU, which on a shared machine the service would pay for)."""
    h, w = TALL if upright else TALL[::-1]
    header, _ = split(valid)
    color, depth = bytes(3 * h * w), bytes(2 * h * w)
    header["color"] = {"encoding": "bgr8", "width": w, "height": h, "bytes": len(color)}
    header["depth"] = {"encoding": "16UC1", "width": w, "height": h, "bytes": len(depth), "scale": 0.001}
    header["intrinsics"] = {"fx": 500.0, "fy": 500.0, "cx": w / 2, "cy": h / 2, "width": w, "height": h}
    return join(header, color + depth)


def _float_depth(valid: bytes, values: np.ndarray, rng: np.random.Generator) -> bytes:
    header, body = split(valid)
    d, c = header["depth"], header["color"]
    if not (isinstance(d, dict) and isinstance(c, dict)):
        return valid
    w, h = int(d["width"]), int(d["height"])
    z = rng.choice(values.astype(np.float32), size=h * w).astype("<f4").tobytes()
    header["depth"] = {"encoding": "32FC1", "width": w, "height": h, "bytes": len(z)}
    return join(header, body[: int(c["bytes"])] + z)


def nan_depth(rng: np.random.Generator, valid: bytes) -> bytes:
    """A valid 32FC1 message whose depth is NaN or 0 (no reading) at most pixels."""
    return _float_depth(valid, np.array([np.nan, np.nan, 0.0, 1.0]), rng)


def bad_depth(rng: np.random.Generator, valid: bytes) -> bytes:
    """A 32FC1 message with inf and negative depth among NaN: refused (no such distance)."""
    return _float_depth(valid, np.array([np.nan, np.inf, -np.inf, -1.0, 1.0]), rng)


KINDS: dict[str, Maker] = {"random bytes": random_bytes, "truncated": truncated,
                           "bit-flipped": bit_flipped, "header fields": header_field,
                           "image bomb": image_bomb, "tall frame": tall_frame,
                           "inf/negative depth": bad_depth}
VALID_KINDS: dict[str, Maker] = {"NaN depth": nan_depth}  # answered with detections
