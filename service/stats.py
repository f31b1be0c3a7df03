"""Per-source counters and latency percentiles for the status queryable (thread-safe)."""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["ServiceStats", "SourceStats"]


@dataclass(slots=True)
class SourceStats:
    """Counts of one source: frames received, answered, dropped stale, rejected as bad."""

    frames_in: int = 0
    frames_out: int = 0
    dropped: int = 0
    rejected: int = 0
    last_error: str = ""
    latencies_ms: deque[float] = field(default_factory=lambda: deque(maxlen=1000))

    def summary(self) -> dict[str, Any]:
        lat = np.asarray(self.latencies_ms, dtype=np.float64)
        p50, p99 = (np.percentile(lat, [50, 99]).tolist() if len(lat) else [None, None])
        return {"frames_in": self.frames_in, "frames_out": self.frames_out,
                "dropped": self.dropped, "rejected": self.rejected,
                "latency_ms_p50": p50, "latency_ms_p99": p99, "last_error": self.last_error}


class ServiceStats:
    """All sources' counters behind one lock."""

    def __init__(self, *, latency_window: int = 1000) -> None:
        self._lock = threading.Lock()
        self._sources: dict[str, SourceStats] = {}
        self._window = latency_window
        self.started = time.time()
        self.queries = 0
        self.query_errors = 0
        self._sink_errors: dict[str, tuple[int, str]] = {}
        self._sink_states: dict[str, dict[str, Any]] = {}

    def _get(self, source: str) -> SourceStats:
        st = self._sources.get(source)
        if st is None:
            st = self._sources[source] = SourceStats(latencies_ms=deque(maxlen=self._window))
        return st

    def received(self, source: str) -> None:
        with self._lock:
            self._get(source).frames_in += 1

    def dropped(self, source: str) -> None:
        with self._lock:
            self._get(source).dropped += 1

    def rejected(self, source: str, message: str) -> int:
        """Count a rejected frame of ``source``; returns its rejections so far."""
        with self._lock:
            st = self._get(source)
            st.rejected += 1
            st.last_error = message
            return st.rejected

    def joined(self, source: str, *, came_from: str) -> None:
        """A frame counted in the bucket ``came_from`` admitted ``source``: it counts there now."""
        with self._lock:
            b = self._get(came_from)
            b.frames_in -= 1
            if not (b.frames_in or b.frames_out or b.dropped or b.rejected):
                del self._sources[came_from]  # an empty bucket is not shown
            self._get(source).frames_in += 1

    def forget(self, source: str, *, into: str) -> None:
        """Fold ``source``'s counts into the bucket ``into`` (totals stay right) and drop it."""
        with self._lock:
            st = self._sources.pop(source, None)
            if st is None:
                return
            b = self._get(into)
            b.frames_in += st.frames_in
            b.frames_out += st.frames_out
            b.dropped += st.dropped
            b.rejected += st.rejected

    def answered(self, source: str, latency_ms: float) -> None:
        with self._lock:
            st = self._get(source)
            st.frames_out += 1
            st.latencies_ms.append(latency_ms)

    def query(self, *, ok: bool) -> None:
        with self._lock:
            self.queries += 1
            if not ok:
                self.query_errors += 1

    def sink_failed(self, sink: str, message: str, *, count: int = 1) -> int:
        """Count ``count`` failed writes to ``sink``; returns its failures so far."""
        with self._lock:
            n = self._sink_errors.get(sink, (0, ""))[0] + count
            self._sink_errors[sink] = (n, message)
            return n

    def sink_state(self, sink: str, state: dict[str, Any]) -> None:
        """What a failed ``sink`` is doing now (``failing``, its backlog...), shown beside its count."""
        with self._lock:
            self._sink_states[sink] = dict(state)

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {"uptime_s": time.time() - self.started, "queries": self.queries,
                    "query_errors": self.query_errors,
                    "sink_errors": {k: {"errors": n, "last_error": m, **self._sink_states.get(k, {})}
                                    for k, (n, m) in sorted(self._sink_errors.items())},
                    "sources": {k: v.summary() for k, v in sorted(self._sources.items())}}

    def totals(self) -> dict[str, int]:
        with self._lock:
            out = {"frames_in": 0, "frames_out": 0, "dropped": 0, "rejected": 0}
            for st in self._sources.values():
                out["frames_in"] += st.frames_in
                out["frames_out"] += st.frames_out
                out["dropped"] += st.dropped
                out["rejected"] += st.rejected
            return out
