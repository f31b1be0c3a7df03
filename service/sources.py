"""Which sources the service keeps state for (a tracker, counters, the latest objects).

At most ``limit`` sources at a time, so a buggy or hostile client publishing under ever new
source names cannot grow the service's memory.  A new source beyond the limit takes the slot
of the longest-idle source once that one has been silent for ``idle_s``; otherwise it is
refused (and told so on its ``errors`` key).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

from segmentation.core.errors import ValidationError

__all__ = ["Admission", "SourceRegistry", "refusal_message"]


@dataclass(frozen=True, slots=True)
class Admission:
    """The answer for one frame or query: served or not, and the source it displaced."""

    admitted: bool
    evicted: str | None = None


class SourceRegistry:
    """Thread-safe; ``admit`` is O(1) for a known source (it is called for every frame)."""

    def __init__(self, *, limit: int, idle_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if limit < 1:
            raise ValidationError("limit", limit, "an integer >= 1")
        if not idle_s > 0:
            raise ValidationError("idle_s", idle_s, "seconds > 0")
        self.limit, self.idle_s, self._clock = limit, idle_s, clock
        self._last_seen: OrderedDict[str, float] = OrderedDict()  # oldest first
        self._lock = threading.Lock()

    def admit(self, source: str) -> Admission:
        now = self._clock()
        with self._lock:
            seen = self._last_seen
            if source in seen:
                seen[source] = now
                seen.move_to_end(source)
                return Admission(True)
            if len(seen) < self.limit:
                seen[source] = now
                return Admission(True)
            oldest, t = next(iter(seen.items()))
            if now - t < self.idle_s:
                return Admission(False)
            del seen[oldest]
            seen[source] = now
            return Admission(True, oldest)

    def idle_slot_in(self) -> float:
        """Seconds until the longest-idle source may be displaced (0 when one already may)."""
        with self._lock:
            if len(self._last_seen) < self.limit:
                return 0.0
            t = next(iter(self._last_seen.values()))
        return max(0.0, self.idle_s - (self._clock() - t))

    def __contains__(self, source: object) -> bool:
        with self._lock:
            return source in self._last_seen

    def __len__(self) -> int:
        with self._lock:
            return len(self._last_seen)


def refusal_message(source: str, registry: SourceRegistry) -> str:
    """What a refused source is told: the limit, and when the next slot frees."""
    return (f"source: got {source!r}, beyond the {registry.limit} sources this service keeps "
            f"state for; accepted: a source it serves, or a new one once a source has been "
            f"silent {registry.idle_s:.0f} s (service.max_sources, service.source_idle_s; next "
            f"slot in {registry.idle_slot_in():.0f} s)")
