"""Pair color and depth messages by approximate time, and read header stamps without decoding.

:func:`pair_by_time` is a batch form of ROS's ``ApproximateTime`` policy for two streams with a
``slop`` (``message_filters.ApproximateTimeSynchronizer(..., slop)``): every message is used at
most once, and a color message and a depth message are paired when each is the other's nearest
in time and they are at most ``slop`` apart.  Pairs come out in time order.
"""

from __future__ import annotations

import bisect
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from segmentation.core.errors import ValidationError
from segmentation.core.units import NS_PER_S

__all__ = ["Pair", "header_stamp_ns", "pair_by_time"]

ROS1_STAMP = struct.Struct("<III")  # ROS 1 std_msgs/Header: seq, stamp.secs, stamp.nsecs
CDR_ENCAPSULATION = 4  # bytes of the CDR encapsulation header before a ROS 2 message
CDR_STAMP_LE, CDR_STAMP_BE = struct.Struct("<iI"), struct.Struct(">iI")  # builtin_interfaces/Time
CDR_LITTLE_ENDIAN_FLAG = 1  # second byte of the encapsulation header: 0 = CDR_BE, 1 = CDR_LE


@dataclass(frozen=True, slots=True)
class Pair:
    """Indices (within their streams) and stamps of one paired color and depth message."""

    color: int
    depth: int
    color_ns: int
    depth_ns: int

    @property
    def skew_ns(self) -> int:
        """|color - depth| stamp difference."""
        return abs(self.color_ns - self.depth_ns)


def header_stamp_ns(raw: bytes | memoryview, *, ros2: bool, fallback_ns: int) -> int:
    """``header.stamp`` of a serialised message whose first field is a ``std_msgs/Header``
    (Image, CompressedImage, CameraInfo), or ``fallback_ns`` (the bag's receive time) when the
    stamp is missing or zero."""
    try:
        if ros2:
            little = raw[1] == CDR_LITTLE_ENDIAN_FLAG
            sec, nsec = (CDR_STAMP_LE if little else CDR_STAMP_BE).unpack_from(raw, CDR_ENCAPSULATION)
        else:
            _, sec, nsec = ROS1_STAMP.unpack_from(raw, 0)
    except (struct.error, IndexError):
        return fallback_ns
    stamp = int(sec) * NS_PER_S + int(nsec)
    return stamp if stamp > 0 else fallback_ns


def _nearest(stamps: Sequence[int], t: int) -> int:
    """Index of the stamp nearest ``t`` in sorted ``stamps`` (non-empty); earlier on ties."""
    j = bisect.bisect_left(stamps, t)
    if j == 0:
        return 0
    if j == len(stamps):
        return j - 1
    return j - 1 if t - stamps[j - 1] <= stamps[j] - t else j


def pair_by_time(color_ns: Sequence[int], depth_ns: Sequence[int], *, slop_ns: int) -> list[Pair]:
    """Mutually nearest color/depth messages at most ``slop_ns`` apart, in time order.

    ``color_ns`` and ``depth_ns`` are the streams' stamps in arrival order (they need not be
    sorted); the returned indices refer to those sequences.
    """
    if isinstance(slop_ns, bool) or not isinstance(slop_ns, int) or slop_ns < 0:
        raise ValidationError("slop", repr(slop_ns), "a duration >= 0")
    if not color_ns or not depth_ns:
        return []
    c_order = sorted(range(len(color_ns)), key=lambda i: (color_ns[i], i))
    d_order = sorted(range(len(depth_ns)), key=lambda i: (depth_ns[i], i))
    cs = [color_ns[i] for i in c_order]
    ds = [depth_ns[i] for i in d_order]
    pairs = []
    for ci, t in enumerate(cs):
        di = _nearest(ds, t)
        if abs(ds[di] - t) <= slop_ns and _nearest(cs, ds[di]) == ci:
            pairs.append(Pair(c_order[ci], d_order[di], t, ds[di]))
    return pairs


def nearest_skew_ns(color_ns: Sequence[int], depth_ns: Sequence[int]) -> int | None:
    """The smallest |color - depth| stamp difference (for error messages), None if a stream is empty."""
    if not color_ns or not depth_ns:
        return None
    ds = sorted(depth_ns)
    return min(abs(ds[_nearest(ds, t)] - t) for t in color_ns)
