"""What ``rgbd-detect watch`` shows: per source its rate, latency and errors, then its objects.

:class:`WatchBoard` collects detections and error messages (from any thread) and renders a
plain-text board; the command redraws it in place on a terminal and prints it as lines
otherwise.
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

    def error(self, message: dict[str, Any]) -> None:
        with self._lock:
            s = self._get(str(message.get("source", "?")))
            s.errors += 1
            s.last_error = str(message.get("message", message))
            s.last_seen = self._clock()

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
            if det is None:
                continue
            lines.append(f"  {'id':>4} {'class':<14} {'score':>5} {'dist m':>7} {'state':<8} "
                         f"{'speed m/s':>9}")
            for i in range(len(det)):
                speed = float(det.speeds[i])
                speed_text = "" if math.isnan(speed) else f"{speed:.2f}"
                lines.append(f"  {int(det.track_ids[i]):>4} {det.class_names[i]:<14} "
                             f"{float(det.scores[i]):>5.2f} {float(det.distances[i]):>7.3f} "
                             f"{det.states[i]:<8} {speed_text:>9}")
        return "\n".join(lines)
