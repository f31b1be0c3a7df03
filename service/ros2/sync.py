"""Approximate-time pairing of color, depth and camera info by header stamp.

Like ROS's ``message_filters`` ApproximateTime policy with a slop: a set is a color image, the
depth image nearest to it in time and the camera info nearest to it, both within ``slop``.
The newest color image that has a complete set wins; older color images are dropped (a
detector that cannot keep up should answer the newest frame, not build a backlog).  With
``info_latest`` the most recent camera info is used whatever its stamp (drivers that publish
it once, latched, or at a lower rate).  Not thread-safe: the bridge holds its lock around it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import StrEnum

from segmentation.core.errors import ValidationError

__all__ = ["ApproximateSync", "Matched", "Stamped", "Stream"]


class Stream(StrEnum):
    """The three inputs of a camera."""

    COLOR = "color"
    DEPTH = "depth"
    INFO = "info"


@dataclass(frozen=True, slots=True)
class Stamped:
    """One received message: its header stamp and its undecoded CDR bytes."""

    stamp_ns: int
    payload: bytes


@dataclass(frozen=True, slots=True)
class Matched:
    """A complete set, ready to become a Frame."""

    color: Stamped
    depth: Stamped
    info: Stamped


class ApproximateSync:
    """Buffers up to ``queue_size`` messages per stream and pops complete sets."""

    def __init__(self, *, slop_ns: int, queue_size: int, info_latest: bool = False) -> None:
        if slop_ns < 0:
            raise ValidationError("slop", slop_ns, "a duration >= 0")
        if queue_size < 1:
            raise ValidationError("queue_size", queue_size, "an integer >= 1")
        self.slop_ns = slop_ns
        self.info_latest = info_latest
        self._queues: dict[Stream, deque[Stamped]] = {s: deque(maxlen=queue_size) for s in Stream}
        self._last: dict[Stream, int] = {}
        self.dropped = 0
        """Color images discarded without a set (a newer one matched first, or the queue overflowed)."""
        self.resets = 0
        """Times a stamp went backwards (a bag restarted, a clock jumped) and the queues were cleared."""

    def add(self, stream: Stream, item: Stamped) -> None:
        """Queue ``item``; a stamp older than the last of its stream clears every queue."""
        q = self._queues[stream]
        last = self._last.get(stream)
        if last is not None and item.stamp_ns < last:
            self.dropped += len(self._queues[Stream.COLOR])
            for other in self._queues.values():
                other.clear()
            self._last.clear()
            self.resets += 1
        self._last[stream] = item.stamp_ns
        if stream is Stream.COLOR and len(q) == q.maxlen:
            self.dropped += 1
        q.append(item)

    def pending(self, stream: Stream) -> int:
        """Messages waiting in ``stream``'s queue."""
        return len(self._queues[stream])

    def _nearest(self, stream: Stream, stamp_ns: int) -> Stamped | None:
        best = min(self._queues[stream], key=lambda m: abs(m.stamp_ns - stamp_ns), default=None)
        if best is None or abs(best.stamp_ns - stamp_ns) > self.slop_ns:
            return None
        return best

    def pop(self) -> Matched | None:
        """The newest complete set, removing it and everything older; None if there is none yet."""
        colors, depths, infos = (self._queues[s] for s in Stream)
        for color in reversed(colors):
            depth = self._nearest(Stream.DEPTH, color.stamp_ns)
            info = (infos[-1] if infos else None) if self.info_latest \
                else self._nearest(Stream.INFO, color.stamp_ns)
            if depth is None or info is None:
                continue
            while colors and colors[0].stamp_ns <= color.stamp_ns:
                if colors.popleft() is not color:
                    self.dropped += 1
            while depths and depths[0].stamp_ns <= depth.stamp_ns:
                depths.popleft()
            while infos and infos[0].stamp_ns < info.stamp_ns:
                infos.popleft()
            return Matched(color, depth, info)
        return None
