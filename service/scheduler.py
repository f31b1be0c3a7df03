"""Which job a service worker runs next: the rules, without threads or a network.

A worker asks :meth:`Scheduler.next_job` for work.  A waiting query comes first (queries wait
in a bounded queue, oldest first).  Otherwise the frame that arrived first among the sources
free to prepare: a source is free while none of its frames is being prepared or parked
(fairness: a busy camera cannot starve the others, each source's frames start in order).
Frames wait in :class:`~service.pending.PendingFrames`: one per source, the newest wins, all
within a byte budget.

Each frame runs in two stages: "prepare" (decode, segment, measure, crop) and "finish"
(classify, track, publish, sinks).  The worker that prepared a frame finishes it itself (no
hand-off, its caches stay warm), and as soon as a frame is prepared the source's next frame may
be prepared by another worker: one camera keeps both cores busy when it needs them.  A frame
prepared while its predecessor is still finishing is parked and finished next by that same
worker, so finishes stay in frame order.  Invariant: a parked source is also finishing.

Not thread-safe: the service calls it under its own lock and wakes a worker when a method
says another job may be ready.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

from segmentation.core.errors import ValidationError
from service.pending import Pending, PendingFrames

__all__ = ["Job", "PrepareJob", "QueryJob", "Scheduler"]

Q = TypeVar("Q")  # what a waiting query holds (the service: the query, its payload, ...)
R = TypeVar("R")  # a prepared frame waiting for its finish


@dataclass(frozen=True, slots=True)
class QueryJob(Generic[Q]):
    """Answer one query (it was taken off the queue)."""

    query: Q


@dataclass(frozen=True, slots=True)
class PrepareJob:
    """Prepare ``frame`` of ``source``, then finish it (see :meth:`Scheduler.prepared`)."""

    source: str
    frame: Pending


Job = QueryJob[Q] | PrepareJob


class Scheduler(Generic[Q, R]):
    """Frames and queries waiting, and the sources being prepared, parked or finishing."""

    def __init__(self, *, budget_bytes: int, max_queries: int) -> None:
        if max_queries < 1:
            raise ValidationError("max_queries", max_queries, "an integer >= 1")
        self.max_queries = max_queries
        self._pending = PendingFrames(budget_bytes=budget_bytes)
        self._queries: deque[Q] = deque()
        self._preparing: set[str] = set()
        self._parked: dict[str, R] = {}
        self._finishing: set[str] = set()

    # ---------------------------------------------------------------- arrivals
    def put_frame(self, source: str, frame: Pending) -> list[str]:
        """Make ``frame`` the waiting one of ``source`` (a newer frame replaces one not yet
        started); returns the sources whose waiting frame was dropped for it."""
        return self._pending.put(source, frame)

    def put_query(self, query: Q) -> bool:
        """Queue ``query``; False (and not queued) when ``max_queries`` already wait."""
        if len(self._queries) >= self.max_queries:
            return False
        self._queries.append(query)
        return True

    def take_queries(self) -> list[Q]:
        """All waiting queries, oldest first, and none left (the service is stopping)."""
        left = list(self._queries)
        self._queries.clear()
        return left

    # ---------------------------------------------------------------- jobs
    def next_job(self) -> Job[Q] | None:
        """A query, or the oldest frame whose source is free to prepare; None when neither."""
        if self._queries:
            return QueryJob(self._queries.popleft())
        ready = [(p.received_ns, src) for src, p in self._pending.items()
                 if src not in self._preparing and src not in self._parked]
        if not ready:
            return None
        _, src = min(ready)
        self._preparing.add(src)
        return PrepareJob(src, self._pending.pop(src))

    def prepared(self, source: str, ready: R | None) -> tuple[R | None, bool]:
        """``source``'s frame is prepared (``ready``; None when it failed).

        Returns what this worker finishes now (None when nothing, or when ``ready`` was parked
        behind the finish in progress) and whether to wake a worker for the next frame.
        """
        self._preparing.discard(source)
        if ready is not None:
            if source in self._finishing:  # its predecessor's worker finishes it next
                self._parked[source] = ready
                ready = None
            else:
                self._finishing.add(source)
        return ready, source in self._pending and source not in self._parked

    def finished(self, source: str) -> tuple[R | None, bool]:
        """A frame of ``source`` is finished: returns the parked frame to finish next (None:
        the source is no longer finishing) and whether to wake a worker for its next frame."""
        item = self._parked.pop(source, None)
        if item is None:
            self._finishing.discard(source)
            return None, False
        return item, source in self._pending  # no longer held back by the parked frame

    def abandon(self, source: str) -> bool:
        """A finish of ``source`` escaped with an error: the source stops finishing; returns
        whether a frame parked behind it was dropped (to be counted)."""
        dropped = self._parked.pop(source, None) is not None
        self._finishing.discard(source)
        return dropped

    # ---------------------------------------------------------------- state
    @property
    def queries_waiting(self) -> int:
        return len(self._queries)

    def idle(self) -> bool:
        """No frame or query waiting or in progress."""
        return not (self._pending or self._preparing or self._parked or self._finishing
                    or self._queries)
