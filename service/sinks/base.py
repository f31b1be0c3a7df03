"""The one :class:`Sink` protocol for every detection log, and what all sinks share.

A sink receives every frame's :class:`~service.detections.Detections` (``write``), makes
what it has durable on request (``flush``; every sink also does so on its own at least once
a second), records the run's frame counters (``set_totals``, any number of times, the last
one wins) and finishes the log at ``close(totals=None)``.  Sinks are context managers:
leaving the ``with`` block closes them, also when it is left by an exception.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from types import TracebackType
from typing import TYPE_CHECKING, Any, Protocol, Self, runtime_checkable

from segmentation.core.errors import RgbdDetectError, ValidationError, describe
from segmentation.core.units import NS_PER_S
from service.detections import Detections

if TYPE_CHECKING:  # the file every sink writes through (it imports this module)
    from service.sinks.durable import DurableAppender

__all__ = [
    "EXCEL_MAX_ROWS",
    "RUN_INFO_KEYS",
    "TOTAL_KEYS",
    "BaseSink",
    "Sink",
    "SinkError",
    "SinkHealth",
    "SinkSettings",
    "check_totals",
    "iso_utc",
    "normalize_run_info",
    "software_version",
    "totals_from_stats",
]

#: the frame counters a run reports (``set_totals`` / ``close``); any subset may be given
TOTAL_KEYS = ("frames_in", "frames_processed", "frames_dropped", "frames_rejected")
#: the keys ``run_info`` may carry
RUN_INFO_KEYS = ("config", "model", "software_version", "started_ns")
#: rows of an Excel sheet
EXCEL_MAX_ROWS = 1_048_576
_MIB = 1 << 20
#: ServiceStats.totals() key -> our key
_STATS_KEYS = {"frames_in": "frames_in", "frames_out": "frames_processed",
               "dropped": "frames_dropped", "rejected": "frames_rejected"}


class SinkError(RgbdDetectError):
    """A log file could not be written, read back or replaced."""


@dataclass(frozen=True, slots=True, kw_only=True)
class SinkSettings:
    """How sinks trade durability, freshness of the workbook and cost."""

    sync_interval_s: float = 0.5
    """How often a background thread flushes and fsyncs what was written.  A crash loses at
    most this plus one fsync (well under 1 s at 0.5); shorter costs more fsyncs (at most one
    per interval, and none when nothing was written)."""
    rebuild_interval_s: float = 10.0
    """How often the workbook is rebuilt from its journal while the run goes on.  Shorter
    shows fresher data in Excel; each rebuild rereads the whole journal, so see the budget."""
    rebuild_budget: float = 0.2
    """Largest share of wall time spent rebuilding: after a rebuild that took d seconds the
    next waits at least d / budget.  Keeps big runs (minutes per rebuild) from hogging a core."""
    row_limit: int = EXCEL_MAX_ROWS
    """Rows per Detections sheet including the header (Excel's limit); the rest continue on
    ``Detections (2)`` and so on.  Smaller only for tests or for older spreadsheet programs."""
    chart_tracks: int = 10
    """Objects drawn on the Chart sheet (the longest tracks); more makes the chart unreadable."""
    chart_points: int = 2000
    """Most points per chart series; longer tracks are decimated evenly.  More is slower to open."""
    tables: bool = True
    """Excel tables (banded rows, filter buttons, structured references) on the data sheets;
    off gives a plain autofilter instead (for programs that do not understand tables)."""
    backlog_mb: float = 64.0
    """MiB of log lines held in memory while the file cannot be written (a full disk), retried
    every sync interval; later lines are dropped and counted.  More rides out a longer outage
    (~170,000 detections at 64) at that much RAM."""

    @property
    def backlog_bytes(self) -> int:
        return int(self.backlog_mb * _MIB)

    def __post_init__(self) -> None:
        positive = {"sync_interval_s": self.sync_interval_s, "rebuild_interval_s": self.rebuild_interval_s}
        for name, value in positive.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValidationError(name, describe(value), "a finite number of seconds > 0")
        backlog = self.backlog_mb
        if isinstance(backlog, bool) or not (isinstance(backlog, (int, float))
                                             and math.isfinite(backlog) and backlog >= 0):
            raise ValidationError("backlog_mb", describe(backlog), "a finite number of MiB >= 0")
        if not (isinstance(self.rebuild_budget, (int, float)) and 0 < self.rebuild_budget <= 1):
            raise ValidationError("rebuild_budget", describe(self.rebuild_budget), "a share in (0, 1]")
        min_rows = 2  # the header and one detection
        counts = {"row_limit": (self.row_limit, min_rows), "chart_tracks": (self.chart_tracks, 0),
                  "chart_points": (self.chart_points, min_rows)}
        for name, (value, lo) in counts.items():
            if isinstance(value, bool) or not isinstance(value, int) or value < lo:
                raise ValidationError(name, describe(value), f"an integer >= {lo}")
        if self.row_limit > EXCEL_MAX_ROWS:
            raise ValidationError("row_limit", describe(self.row_limit),
                                  f"at most {EXCEL_MAX_ROWS} (Excel's limit)")


@dataclass(frozen=True, slots=True, kw_only=True)
class SinkHealth:
    """How a log's file is doing (``Sink.health()``): what ``serve`` counts in its status."""

    path: str
    failing: bool = False
    """The last attempt to write failed; lines wait in memory and are retried."""
    last_error: str = ""
    failures: int = 0
    """Failed attempts so far (every retry of a failing file counts)."""
    episodes: int = 0
    """Times the file started failing (each is reported once)."""
    backlog_bytes: int = 0
    """Bytes written to the sink but not yet to the file."""
    rows_dropped: int = 0
    """Lines given up because the backlog was full (``SinkSettings.backlog_mb``)."""
    notes: tuple[str, ...] = ()
    """What was done about failures, for people (e.g. where the unwritten lines were saved)."""


@runtime_checkable
class Sink(Protocol):
    """Where every frame's detections go (a workbook, a CSV or a JSON-lines file)."""

    def write(self, det: Detections) -> None:
        """Log one frame's detections (thread-safe; never blocks for long)."""

    def flush(self) -> None:
        """Make everything written so far durable now (flush and fsync)."""

    def set_totals(self, totals: Mapping[str, int]) -> None:
        """Record the run's frame counters (keys from :data:`TOTAL_KEYS`; the last call wins)."""

    def close(self, totals: Mapping[str, int] | None = None) -> None:
        """Record ``totals`` (if given) and the end time, and finish the log (idempotent)."""

    def health(self) -> SinkHealth:
        """How the log's file is doing now (failing, backlog, what was saved where)."""

    def __enter__(self) -> Self: ...

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None: ...


class BaseSink:
    """Context-manager plumbing, the closed flag and the health shared by the sinks."""

    _file: DurableAppender

    def __init__(self) -> None:
        self._state_lock = threading.Lock()
        self._closed = False
        #: what the sink itself did about failures (added to its file's notes)
        self._notes: list[str] = []

    def health(self) -> SinkHealth:
        """How the log's file is doing now (failing, backlog, what was saved where)."""
        file = self._file.health()
        return dataclasses.replace(file, notes=file.notes + tuple(self._notes))

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self, what: str) -> None:
        if self._closed:
            raise SinkError(f"{what}: the log is closed")

    def _mark_closed(self) -> bool:
        """True the first time (the caller then does the closing work)."""
        with self._state_lock:
            first = not self._closed
            self._closed = True
            return first

    def set_totals(self, totals: Mapping[str, int]) -> None:
        raise NotImplementedError

    def close(self, totals: Mapping[str, int] | None = None) -> None:
        """Record ``totals`` (if given) and close once; later calls do nothing."""
        if self.closed:
            return
        if totals is not None:
            self.set_totals(totals)
        if self._mark_closed():
            self._finish()

    def _finish(self) -> None:
        """The sink's own closing work, run exactly once by :meth:`close`."""
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def check_totals(totals: Mapping[str, int]) -> dict[str, int]:
    """``totals`` checked: keys among :data:`TOTAL_KEYS`, values integers >= 0."""
    if not isinstance(totals, Mapping):
        raise ValidationError("totals", describe(totals), f"a mapping with keys among {TOTAL_KEYS}")
    out: dict[str, int] = {}
    for key, value in totals.items():
        if key not in TOTAL_KEYS:
            raise ValidationError(f"totals.{key}", "an unknown counter", f"keys among {TOTAL_KEYS}")
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValidationError(f"totals.{key}", describe(value), "an integer >= 0")
        out[key] = int(value)
    return out


def totals_from_stats(stats_totals: Mapping[str, int]) -> dict[str, int]:
    """Our counters from :meth:`service.stats.ServiceStats.totals` (frames_out = processed)."""
    return {ours: int(stats_totals[theirs]) for theirs, ours in _STATS_KEYS.items()
            if theirs in stats_totals}


def software_version() -> str:
    """The installed rgbd-detect version (``0+unknown`` when not installed)."""
    try:
        return metadata.version("rgbd-detect")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def _json_safe(name: str, value: object) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ValidationError(f"run_info.{name}", describe(value), "a mapping (dict)")
    try:  # numpy scalars, paths, enums... become JSON values or strings once, here
        safe: dict[str, Any] = _finite_only(json.loads(json.dumps(dict(value), default=str)))
    except (TypeError, ValueError, RecursionError) as err:
        raise ValidationError(f"run_info.{name}", describe(value), f"JSON-serialisable ({err})") from err
    return safe


def _finite_only(value: Any) -> Any:
    """NaN and infinities (not JSON) as None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_only(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite_only(v) for v in value]
    return value


def normalize_run_info(run_info: Mapping[str, Any] | None) -> dict[str, Any]:
    """``run_info`` with defaults: config {}, model {}, software_version, started_ns = now."""
    info = dict(run_info or {})
    unknown = sorted(set(info) - set(RUN_INFO_KEYS))
    if unknown:
        raise ValidationError(f"run_info.{unknown[0]}", "an unknown key", f"keys among {RUN_INFO_KEYS}")
    version = info.get("software_version") or software_version()
    if not isinstance(version, str):
        raise ValidationError("run_info.software_version", describe(version), "a string")
    started = info.get("started_ns")
    if started is None:
        started = time.time_ns()
    if isinstance(started, bool) or not isinstance(started, int) or started < 0:
        raise ValidationError("run_info.started_ns", describe(started), "integer ns since the Unix epoch")
    return {"config": _json_safe("config", info.get("config")),
            "model": _json_safe("model", info.get("model")),
            "software_version": version, "started_ns": started}


def iso_utc(ns: int) -> str:
    """ISO 8601 UTC time of ``ns`` since the Unix epoch, to the nanosecond: ``...T12:00:00.000000001Z``."""
    seconds, rest = divmod(int(ns), NS_PER_S)
    return f"{datetime.fromtimestamp(seconds, tz=UTC):%Y-%m-%dT%H:%M:%S}.{rest:09d}Z"
