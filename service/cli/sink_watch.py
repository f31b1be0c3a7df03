"""``serve``'s watch over its log (issue 18): a failing log never stops detection; it is
counted in the status' ``sink_errors``, reported once per failure on every source's errors
key (kind ``log``), and its file retries on its own (service.sinks.durable)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from service.sinks import SinkHealth
from service.stats import ServiceStats

__all__ = ["LOG_ERROR_KIND", "SinkWatch", "failure_message"]

#: the error kind of a failing log on the errors key (docs/protocol.md §4)
LOG_ERROR_KIND = "log"

#: publish(source, message): one error message on that source's errors key
Publish = Callable[[str, str], None]


def failure_message(name: str, health: SinkHealth) -> str:
    """The errors-key message of a failing log, for people."""
    return (f"log {name}: {health.last_error}; detections are still published; "
            f"{health.backlog_bytes} bytes wait in memory and are retried")


@dataclass(slots=True)
class SinkWatch:
    """Copies one sink's health into the status and tells each source once per failure."""

    sink: Any
    name: str
    _failures: int = 0
    _episode: int = 0
    _told: set[str] = field(default_factory=set)

    def check(self, stats: ServiceStats, publish: Publish) -> SinkHealth | None:
        """Look at the sink now (None for a sink that cannot tell its health)."""
        health_of = getattr(self.sink, "health", None)
        if health_of is None:
            return None
        health: SinkHealth = health_of()
        new = health.failures - self._failures
        self._failures = health.failures
        if new > 0:
            stats.sink_failed(self.name, health.last_error, count=new)
        if health.failures or health.notes:
            stats.sink_state(self.name, {"failing": health.failing,
                                         "backlog_bytes": health.backlog_bytes,
                                         "rows_dropped": health.rows_dropped,
                                         "notes": list(health.notes)})
        if health.episodes != self._episode:
            self._episode, self._told = health.episodes, set()
        if health.failing:
            for source in _sources(stats) - self._told:
                publish(source, failure_message(self.name, health))
                self._told.add(source)
        return health


def _sources(stats: ServiceStats) -> set[str]:
    """The real sources the service knows (not its buckets such as ``(no source)``)."""
    return {s for s in stats.snapshot()["sources"] if not s.startswith("(")}
