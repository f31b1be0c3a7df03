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

__all__ = ["MAX_SOURCE_CHARS", "Admission", "SourceRegistry", "check_source", "refusal_message"]

#: the longest source name served; longer names are refused (they would only cost memory)
MAX_SOURCE_CHARS = 200
_FORBIDDEN_CHARS = frozenset("*$?#")  # Zenoh's wildcards and reserved characters


def check_source(source: str) -> str:
    """``source`` if the protocol allows it (docs/protocol.md §1: one or more ``/``-separated
    key chunks, each non-empty, without ``* $ ? #``, spaces or control characters, and not
    starting with ``@``; at most :data:`MAX_SOURCE_CHARS` characters), else ValidationError
    naming what arrived and what is accepted."""
    accepted = ("one or more '/'-separated chunks, each non-empty, without * $ ? #, spaces or "
                f"control characters, not starting with @, at most {MAX_SOURCE_CHARS} characters")
    shown = source if len(source) <= 60 else source[:57] + "..."
    if not source or len(source) > MAX_SOURCE_CHARS:
        raise ValidationError("source", f"{len(source)} characters ({shown!r})", accepted)
    for chunk in source.split("/"):
        if not chunk or chunk.startswith("@") or any(
                c in _FORBIDDEN_CHARS or c.isspace() or not c.isprintable() for c in chunk):
            raise ValidationError("source", f"{shown!r} (chunk {chunk!r})", accepted)
    return source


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
