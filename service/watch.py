"""What ``rgbd-detect watch`` shows: per source its rate, latency and errors, then its objects.

:class:`WatchBoard` collects detections and error messages (from any thread).  On a terminal
the command redraws the board (:meth:`WatchBoard.render`) in place; to a pipe or a file it
prints each message once as it arrives (:meth:`WatchBoard.new_messages`).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from service.detections import Detections

__all__ = ["WatchBoard"]

RATE_WINDOW_S = 5.0
"""Seconds of arrivals the frames/s figure averages over; longer is steadier, slower to react."""
MESSAGES_KEPT = 1000
"""Messages a piped ``watch`` holds between two prints; more rides out a slow reader, costs
memory (beyond it the oldest are dropped, and the count of them printed)."""


@dataclass
class _Source:
    det: Detections | None = None
    latency_ms: float = float("nan")
    arrivals: deque[float] = field(default_factory=deque)
    errors: int = 0
    last_error: str = ""
    last_seen: float = 0.0


class WatchBoard:
    """Thread-safe collector; ``render()`` gives the board as text."""

    def __init__(self, *, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._sources: dict[str, _Source] = {}
        self._new: deque[str] = deque()
        self._dropped = 0

    def _get(self, source: str) -> _Source:
        return self._sources.setdefault(source, _Source())

    def detections(self, det: Detections, extras: dict[str, Any]) -> None:
        now = self._clock()
        with self._lock:
            s = self._get(det.source)
            s.det, s.last_seen = det, now
            received, published = extras.get("received_ns"), extras.get("published_ns")
            if isinstance(received, int) and isinstance(published, int):
                s.latency_ms = (published - received) / 1e6
            s.arrivals.append(now)
            while s.arrivals and now - s.arrivals[0] > RATE_WINDOW_S:
                s.arrivals.popleft()
            self._keep("\n".join([f"{det.source}  seq {det.sequence}  service "
                                   f"{s.latency_ms:.1f} ms  {len(det)} object(s)",
                                   *_object_lines(det)]))

    def error(self, message: dict[str, Any]) -> None:
        with self._lock:
            s = self._get(str(message.get("source", "?")))
            s.errors += 1
            s.last_error = str(message.get("message", message))
            s.last_seen = self._clock()
            self._keep(f"{message.get('source', '?')}  error: {s.last_error}")

    def _keep(self, text: str) -> None:
        """Queue one message's text for :meth:`new_messages` (the lock held)."""
        if len(self._new) >= MESSAGES_KEPT:
            self._new.popleft()
            self._dropped += 1
        self._new.append(text)

    def new_messages(self) -> str:
        """The messages that arrived since the last call, each once, oldest first ("" if none)."""
        with self._lock:
            texts, dropped = list(self._new), self._dropped
            self._new.clear()
            self._dropped = 0
        head = [f"({dropped} older message(s) not shown: the output was read too slowly)"]
        return "\n".join((head if dropped else []) + texts)

    def render(self) -> str:
        now = self._clock()
        with self._lock:
            snap = {k: (v.det, v.latency_ms, list(v.arrivals), v.errors, v.last_error, v.last_seen)
                    for k, v in sorted(self._sources.items())}
        if not snap:
            return "waiting for detections ..."
        lines = []
        for src, (det, latency, arrivals, errors, last_error, seen) in snap.items():
            span = arrivals[-1] - arrivals[0] if len(arrivals) > 1 else 0.0
            rate = (len(arrivals) - 1) / span if span > 0 else 0.0
            head = (f"{src}  seq {det.sequence if det else '-'}  {rate:.1f} frames/s  "
                    f"service {latency:.1f} ms  last {now - seen:.1f} s ago")
            lines.append(head + (f"  errors {errors}: {last_error}" if errors else ""))
            if det is not None:
                lines += _object_lines(det, always=True)
        return "\n".join(lines)


def _object_lines(det: Detections, *, always: bool = False) -> list[str]:
    """The column heads and one row per object (nothing for no objects unless ``always``)."""
    if not len(det) and not always:
        return []
    lines = [f"  {'id':>4} {'class':<14} {'score':>5} {'dist m':>7} {'state':<8} {'speed m/s':>9}"]
    for i in range(len(det)):
        speed = float(det.speeds[i])
        speed_text = "" if math.isnan(speed) else f"{speed:.2f}"
        lines.append(f"  {int(det.track_ids[i]):>4} {det.class_names[i]:<14} "
                     f"{float(det.scores[i]):>5.2f} {float(det.distances[i]):>7.3f} "
                     f"{det.states[i]:<8} {speed_text:>9}")
    return lines
