"""Which sources the service keeps state for (a tracker, counters, the latest objects).

At most ``limit`` sources at a time, so a buggy or hostile client publishing under ever new
source names cannot grow the service's memory.  A source is admitted by its first *valid*
frame (or query): junk under a new name never takes a slot.  Its slot stays fresh only while
it sends valid frames.  A new source beyond the limit takes the slot of the least recently
valid source once that one has sent no valid frame for ``idle_s``; otherwise it is refused
(and told so on its ``errors`` key).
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
    """Thread-safe; ``admit`` (called for every valid frame) and ``may_join`` are O(1)."""

    def __init__(self, *, limit: int, idle_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if limit < 1:
            raise ValidationError("limit", limit, "an integer >= 1")
        if not idle_s > 0:
            raise ValidationError("idle_s", idle_s, "seconds > 0")
        self.limit, self.idle_s, self._clock = limit, idle_s, clock
        self._last_seen: OrderedDict[str, float] = OrderedDict()  # of a valid frame, oldest first
        self._lock = threading.Lock()

    def admit(self, source: str) -> Admission:
        """``source`` sent a valid frame: keep its slot fresh, give it a free one, or the
        slot of the least recently valid source if that one has been silent ``idle_s``."""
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

    def may_join(self, source: str) -> bool:
        """Whether a valid frame of ``source`` would be admitted now (nothing changes): a cheap
        refusal of a new source's frames before they are decoded when no slot could take it."""
        with self._lock:
            if source in self._last_seen or len(self._last_seen) < self.limit:
                return True
            t = next(iter(self._last_seen.values()))
        return self._clock() - t >= self.idle_s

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
            f"state for; accepted: a source it serves, or a new one once a source has sent no "
            f"valid frame for {registry.idle_s:.0f} s (service.max_sources, service.source_idle_s; "
            f"next slot in {registry.idle_slot_in():.0f} s)")
