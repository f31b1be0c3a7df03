"""Frames waiting for a worker: one per source (newest wins), all within a byte budget.

A slow service never builds a backlog: a source's new frame replaces its waiting one, and
when the waiting frames of all sources together pass the budget the oldest of the other
sources' frames go first.  Every frame that goes is reported, so it can be counted.
"""

from __future__ import annotations

from collections.abc import ItemsView
from dataclasses import dataclass

from segmentation.core.errors import ValidationError

__all__ = ["Pending", "PendingFrames"]


@dataclass(frozen=True, slots=True)
class Pending:
    """One frame message as it arrived, and when (``time.time_ns()``)."""

    payload: bytes
    received_ns: int
    joining: bool = False
    """Of a source not admitted yet: its first valid frame admits it (service.sources)."""


class PendingFrames:
    """Not thread-safe: the service uses it under its own lock."""

    def __init__(self, *, budget_bytes: int) -> None:
        if budget_bytes < 1:
            raise ValidationError("budget_bytes", budget_bytes, "an integer >= 1")
        self.budget_bytes = budget_bytes
        self._frames: dict[str, Pending] = {}
        self.nbytes = 0
        """Bytes of the waiting payloads."""

    def put(self, source: str, frame: Pending) -> list[str]:
        """Make ``frame`` the waiting one of ``source``; returns the sources whose waiting
        frame was dropped for it (``source`` itself when it replaced one)."""
        dropped = []
        old = self._frames.pop(source, None)
        if old is not None:
            self.nbytes -= len(old.payload)
            dropped.append(source)
        self._frames[source] = frame
        self.nbytes += len(frame.payload)
        while self.nbytes > self.budget_bytes and len(self._frames) > 1:
            _, oldest = min((p.received_ns, s) for s, p in self._frames.items() if s != source)
            self.nbytes -= len(self._frames.pop(oldest).payload)
            dropped.append(oldest)
        return dropped

    def pop(self, source: str) -> Pending:
        frame = self._frames.pop(source)
        self.nbytes -= len(frame.payload)
        return frame

    def items(self) -> ItemsView[str, Pending]:
        """A live view: do not put or pop while iterating it."""
        return self._frames.items()

    def __contains__(self, source: object) -> bool:
        return source in self._frames

    def __len__(self) -> int:
        return len(self._frames)
