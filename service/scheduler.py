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
worker, so finishes stay in frame order.  Invariant: a parked source is also finishing, or
waits for an earlier frame still being prepared.

With ``prepares_per_source`` > 1 (the service: one per worker thread, or per worker process)
that many frames of one source may be prepared at once, the next one starting before its
predecessor's prepare ends;
each job carries a ticket, and frames prepared out of order are parked until the earlier ones
are finished (or failed), so finishes still go in frame order.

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
    ticket: int = 0
    """The frame's place among its source's frames: finishes go in ticket order."""


Job = QueryJob[Q] | PrepareJob


class Scheduler(Generic[Q, R]):
    """Frames and queries waiting, and the sources being prepared, parked or finishing."""

    def __init__(self, *, budget_bytes: int, max_queries: int, prepares_per_source: int = 1) -> None:
        if max_queries < 1:
            raise ValidationError("max_queries", max_queries, "an integer >= 1")
        if prepares_per_source < 1:
            raise ValidationError("prepares_per_source", prepares_per_source, "an integer >= 1")
        self.max_queries = max_queries
        self.prepares_per_source = prepares_per_source
        self._pending = PendingFrames(budget_bytes=budget_bytes)
        self._queries: deque[Q] = deque()
        self._preparing: dict[str, set[int]] = {}  # tickets being prepared
        self._parked: dict[str, dict[int, R | None]] = {}  # prepared (None: failed), not finished
        self._tickets: dict[str, int] = {}  # the next ticket of each source with frames in hand
        self._turn: dict[str, int] = {}  # the ticket whose finish comes next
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
        ready = [(p.received_ns, src) for src, p in self._pending.items() if self._free(src)]
        if not ready:
            return None
        _, src = min(ready)
        ticket = self._tickets.get(src, 0)
        self._tickets[src] = ticket + 1
        self._turn.setdefault(src, ticket)
        self._preparing.setdefault(src, set()).add(ticket)
        return PrepareJob(src, self._pending.pop(src), ticket)

    def prepared(self, source: str, ready: R | None, ticket: int | None = None) -> tuple[R | None, bool]:
        """``source``'s frame ``ticket`` (the job's; None: the only one being prepared) is
        prepared (``ready``; None when it failed).

        Returns what this worker finishes now (None when nothing, or when ``ready`` was parked
        behind the finish in progress or an earlier frame still being prepared; it may be a
        parked later frame when this one failed) and whether to wake a worker for the next frame.
        """
        tickets = self._preparing[source]
        ticket = min(tickets) if ticket is None else ticket
        tickets.discard(ticket)
        self._parked.setdefault(source, {})[ticket] = ready
        item = None
        if source not in self._finishing:
            item = self._advance(source)
            if item is not None:
                self._finishing.add(source)
        self._tidy(source)
        return item, source in self._pending and self._free(source)

    def finished(self, source: str) -> tuple[R | None, bool]:
        """A frame of ``source`` is finished: returns the parked frame to finish next (None:
        the source is no longer finishing) and whether to wake a worker for its next frame."""
        item = self._advance(source)
        if item is None:
            self._finishing.discard(source)
        self._tidy(source)
        return item, source in self._pending and self._free(source)

    def abandon(self, source: str) -> int:
        """A finish of ``source`` escaped with an error: the source stops finishing; returns
        how many frames parked behind it were dropped (to be counted)."""
        parked = self._parked.pop(source, {})
        self._finishing.discard(source)
        if source in self._turn:  # the frames still being prepared come next
            self._turn[source] = min(self._preparing.get(source) or {self._tickets[source]})
        self._tidy(source)
        return sum(item is not None for item in parked.values())

    def _free(self, source: str) -> bool:
        """Whether another frame of ``source`` may start: fewer than ``prepares_per_source``
        being prepared or parked."""
        return (len(self._preparing.get(source, ())) + len(self._parked.get(source, ()))
                < self.prepares_per_source)

    def _advance(self, source: str) -> R | None:
        """The parked frame whose turn it is (failed ones skipped), or None."""
        parked = self._parked.get(source, {})
        turn = self._turn[source]
        while turn in parked:
            item = parked.pop(turn)
            turn += 1
            if item is not None:
                self._turn[source] = turn
                return item
        self._turn[source] = turn
        return None

    def _tidy(self, source: str) -> None:
        """Forget a source's tickets once it has no frame in hand (sources come and go)."""
        if not self._preparing.get(source) and not self._parked.get(source) \
                and source not in self._finishing:
            for d in (self._preparing, self._parked, self._tickets, self._turn):
                d.pop(source, None)

    # ---------------------------------------------------------------- state
    @property
    def queries_waiting(self) -> int:
        return len(self._queries)

    def idle(self) -> bool:
        """No frame or query waiting or in progress."""
        return not (self._pending or self._preparing or self._parked or self._finishing
                    or self._queries)
