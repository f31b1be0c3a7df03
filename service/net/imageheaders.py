"""Sizes of embedded JPEG and PNG images read from their headers, without decoding them.

The frame decoder checks an image's own size against the declared one before it lets
OpenCV decompress anything, so a small message cannot declare a huge image (a
decompression bomb).
"""

from __future__ import annotations

import struct

__all__ = ["jpeg_size", "png_info"]

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_IHDR_END = 26  # signature 8 + length 4 + "IHDR" 4 + width 4 + height 4 + depth 1 + type 1
JPEG_SOI = b"\xff\xd8"
JPEG_STANDALONE = frozenset({0x01, *range(0xD0, 0xD8)})
JPEG_END_OF_HEADERS = frozenset({0xD9, 0xDA})  # EOI, SOS
JPEG_SOF = frozenset({*range(0xC0, 0xC4), *range(0xC5, 0xC8), *range(0xC9, 0xCC), *range(0xCD, 0xD0)})


def png_info(data: memoryview) -> tuple[int, int, int, int] | None:
    """(width, height, bit depth, color type) from a PNG's IHDR, or None."""
    if len(data) < PNG_IHDR_END or bytes(data[:8]) != PNG_SIGNATURE \
            or bytes(data[12:16]) != b"IHDR":
        return None
    width, height = struct.unpack_from(">II", data, 16)
    return int(width), int(height), int(data[24]), int(data[25])


def jpeg_size(data: memoryview) -> tuple[int, int] | None:
    """(width, height) from a JPEG's first start-of-frame marker, or None."""
    if bytes(data[:2]) != JPEG_SOI:
        return None
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in JPEG_STANDALONE:
            i += 2
            continue
        if marker in JPEG_END_OF_HEADERS:
            return None
        if marker in JPEG_SOF:
            if i + 9 > n:
                return None
            height, width = struct.unpack_from(">HH", data, i + 5)
            return int(width), int(height)
        i += 2 + int.from_bytes(data[i + 2:i + 4], "big")
    return None
