"""A bound on the service's memory under hostile input: frames are refused while RSS is over it.

Every frame the service takes is copied out of Zenoh, waits for a worker and is decoded; a
peer that floods large valid-looking frames can push the resident set up faster than the
workers drain it.  :class:`MemoryGuard` reads the process's resident set size (Linux
``/proc/self/statm``, at most once every ``check_every_s``) and says when it is above
``limit_mb``; the service then refuses new frames with a ``limit`` error naming ``memory``
(counted, answered on the source's errors key) until the resident set is back under the
limit.  Frames already waiting are still served, so nothing accepted is lost.  Off Linux
(no ``/proc``), or with ``limit_mb = 0``, the guard never refuses.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

__all__ = ["MemoryGuard", "resident_mb"]

_STATM = Path("/proc/self/statm")
_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096
_MB = 2**20


def resident_mb() -> float | None:
    """This process's resident set size in MB, or None where ``/proc`` is missing."""
    try:
        return int(_STATM.read_text().split()[1]) * _PAGE / _MB
    except (OSError, IndexError, ValueError):
        return None


class MemoryGuard:
    """Whether the process is over its memory limit, read at most every ``check_every_s``.

    Thread-safe and cheap: between readings :meth:`over` returns the last answer.
    """

    def __init__(self, *, limit_mb: int, check_every_s: float,
                 read: Callable[[], float | None] = resident_mb,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.limit_mb = limit_mb
        self.check_every_s = check_every_s
        self._read = read
        self._clock = clock
        self._lock = threading.Lock()
        self._next = -float("inf")
        self._last: float | None = None

    @property
    def last_mb(self) -> float | None:
        """The last resident set size read (MB), None before the first or without /proc."""
        return self._last

    def over(self) -> bool:
        """True while the resident set is above ``limit_mb`` (never with ``limit_mb = 0``)."""
        if self.limit_mb <= 0:
            return False
        now = self._clock()
        with self._lock:
            if now >= self._next:
                self._last = self._read()
                self._next = now + self.check_every_s
            last = self._last
        return last is not None and last > self.limit_mb

    def message(self) -> str:
        """The refusal's text: the field, what was read and what is accepted."""
        got = "unknown" if self._last is None else f"{self._last:.0f} MB"
        return (f"memory: got a resident set of {got}; accepted: at most service.max_rss_mb = "
                f"{self.limit_mb} MB (new frames are refused until the frames waiting are served)")
