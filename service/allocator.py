"""Keep freed frame-sized blocks in the process instead of handing them back to the kernel.

Each frame allocates the same large buffers again: the payload copy out of Zenoh, the
depth image in metres, and the segmentation's temporaries (6 MB a 640x480 frame).  glibc's
malloc serves blocks above a dynamic threshold with fresh ``mmap`` pages and trims freed
heap tops, and in worker threads (own arenas) it does both on every frame: measured, 1,500
minor page faults a frame and 1-1.5 ms of a 17 ms pipeline, against none for the same
pipeline called in the main thread.  Fixing the two thresholds once makes every thread
reuse its blocks.  The cost is memory: freed blocks stay resident (the working set of the
largest frames, bounded, not growing).

Only glibc has ``mallopt``; elsewhere :func:`keep_freed_blocks` does nothing and says so.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import logging
from collections.abc import Callable

from segmentation.core.errors import ValidationError
from service.memory_guard import resident_mb

__all__ = ["MAX_KEEP_MB", "Releaser", "keep_freed_blocks", "release_freed"]

log = logging.getLogger("rgbd_detect.service")

_M_TRIM_THRESHOLD = -1  # glibc <malloc.h>
_M_MMAP_THRESHOLD = -3
#: glibc caps the mmap threshold at HEAP_MAX_SIZE / 2 (64-bit)
MAX_KEEP_MB = 32
_TRIM_FACTOR = 8  # heap top kept before trimming, in units of the largest kept block


def keep_freed_blocks(keep_mb: int) -> bool:
    """Serve blocks up to ``keep_mb`` MB from the heap and keep freed ones for reuse.

    Process-wide: programs that own the process (``serve``, ``demo``, the bench) call it
    once at start; a library embedding the service decides for itself.  Returns whether it
    took effect (False with ``keep_mb == 0``, or off glibc).
    """
    if isinstance(keep_mb, bool) or not isinstance(keep_mb, int) or not 0 <= keep_mb <= MAX_KEEP_MB:
        raise ValidationError("keep_mb", repr(keep_mb),
                              f"an integer 0 to {MAX_KEEP_MB} (0 = the C library's defaults)")
    if keep_mb == 0:
        return False
    libc = _libc()
    mallopt = getattr(libc, "mallopt", None) if libc is not None else None
    if mallopt is None:
        log.info("allocator: no mallopt in the C library; leaving its defaults")
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    size = keep_mb << 20
    mmap_ok = bool(mallopt(_M_MMAP_THRESHOLD, size))
    trim_ok = bool(mallopt(_M_TRIM_THRESHOLD, _TRIM_FACTOR * size))
    if not (mmap_ok and trim_ok):  # only both together keep the blocks (measured)
        log.warning("allocator: mallopt refused the %s threshold for %d MB; freed blocks may still "
                    "go back to the kernel", "mmap" if not mmap_ok else "trim", keep_mb)
    return mmap_ok and trim_ok


@functools.cache
def _libc() -> ctypes.CDLL | None:
    """The C library, loaded once (``find_library`` runs ``ldconfig``: ~3 ms a call), or None."""
    try:
        return ctypes.CDLL(ctypes.util.find_library("c"))
    except (OSError, TypeError):
        return None


def release_freed() -> bool:
    """Hand the C library's free memory back to the kernel (glibc ``malloc_trim(0)``: the heap
    tops and the free pages inside every arena).  Returns whether it released anything; off
    glibc it does nothing and returns False."""
    libc = _libc()
    trim = getattr(libc, "malloc_trim", None) if libc is not None else None
    if trim is None:
        return False
    trim.argtypes = (ctypes.c_size_t,)
    trim.restype = ctypes.c_int
    return bool(trim(0))


class Releaser:
    """Release freed memory once the resident set has grown by ``growth_mb`` since the last
    release (or since start): after a burst of large frames the process shrinks back, while
    a steady stream, whose resident set does not grow, keeps its blocks and never pays."""

    def __init__(self, *, growth_mb: int, read: Callable[[], float | None] = resident_mb,
                 release: Callable[[], bool] = release_freed) -> None:
        self.growth_mb = growth_mb
        self._read = read
        self._release = release
        self._base = read()
        self.releases = 0

    def maybe_release(self) -> bool:
        """Release if the resident set is ``growth_mb`` above the base; True if it did."""
        if self.growth_mb <= 0:
            return False
        now = self._read()
        if now is None or self._base is None:
            self._base = now
            return False
        if now - self._base < self.growth_mb:
            self._base = min(self._base, now)
            return False
        self._release()
        self.releases += 1
        self._base = self._read()
        return True
