"""A byte budget for the frames of sources not admitted yet (``service.joining_mb_s``).

Zenoh hands a frame to the service as a ``ZBytes`` that only copies out whole, and the copy
holds the GIL (zenoh-python has no buffer protocol: ~0.5 ms a MB, 21 ms for a 41 MB frame).
Junk under ever new source names (tall frames within every size limit, truncated or
bit-flipped frames) would buy that time from the admitted cameras, whose frames wait for the
GIL.  A source is admitted by its first valid frame, so everything copied before that comes
out of one token bucket: new sources together get at most ``rate`` bytes a second (and one
frame of up to ``capacity`` bytes at once); beyond it their frames are refused unread with a
``limit`` error.  An admitted source is never limited by it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

__all__ = ["ByteBudget", "joining_refusal"]


class ByteBudget:
    """A thread-safe token bucket of bytes: refills at ``rate_bytes_s``, holds at most
    ``capacity`` (starts full)."""

    def __init__(self, *, rate_bytes_s: float, capacity: int,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not rate_bytes_s > 0 or capacity < 1:
            raise ValueError(f"ByteBudget: got rate {rate_bytes_s!r} B/s, capacity {capacity!r} B; "
                             "accepted: a rate > 0 and a capacity >= 1")
        self.rate = float(rate_bytes_s)
        self.capacity = int(capacity)
        self._clock = clock
        self._tokens = float(capacity)
        self._at = clock()
        self._lock = threading.Lock()

    def take(self, n: int) -> bool:
        """Spend ``n`` bytes if the bucket holds them (True); else spend nothing (False)."""
        with self._lock:
            now = self._clock()
            self._tokens = min(self.capacity, self._tokens + (now - self._at) * self.rate)
            self._at = now
            if n > self._tokens:
                return False
            self._tokens -= n
            return True


def joining_refusal(size: int, rate_mb_s: int) -> str:
    """The error message of a frame (or query) of a source not admitted yet, refused unread
    beyond ``service.joining_mb_s``."""
    return (f"joining: got a {size / 2**20:.1f} MB frame of a source not admitted yet while "
            f"new sources' frames arrive faster than service.joining_mb_s = {rate_mb_s} MB/s; "
            "accepted: frames within that budget (send again: a source is admitted by its "
            "first valid frame, and admitted sources are not limited by it)")
