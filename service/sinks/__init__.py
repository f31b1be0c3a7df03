"""Detection logs: a crash-safe Excel workbook, CSV or JSON lines, behind one Sink protocol.

``open_sink(path, run_info=...)`` picks the sink by extension:

- ``.xlsx``: :class:`WorkbookSink`, journal ``<path>.journal.jsonl`` + rebuilt workbook;
- ``.csv``: :class:`CsvSink`; ``.jsonl``: :class:`JsonlSink` (run info in ``<path>.run.json``).

docs/logging.md describes the files, every column and the crash guarantees.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from segmentation.core.errors import ConfigError
from service.sinks.base import (
    TOTAL_KEYS,
    Sink,
    SinkError,
    SinkHealth,
    SinkSettings,
    check_totals,
    normalize_run_info,
    totals_from_stats,
)
from service.sinks.csv_sink import CsvSink
from service.sinks.journal import journal_path, read_journal, workbook_path
from service.sinks.jsonl_sink import JsonlSink
from service.sinks.rowfile import RowFileSink
from service.sinks.rows import DETECTION_COLUMNS, DETECTION_HEADERS, DETECTION_KEYS, OBJECT_COLUMNS
from service.sinks.workbook_build import BuildReport, build_workbook
from service.sinks.workbook_sink import WorkbookSink

__all__ = [
    "DETECTION_COLUMNS",
    "DETECTION_HEADERS",
    "DETECTION_KEYS",
    "OBJECT_COLUMNS",
    "SUFFIXES",
    "TOTAL_KEYS",
    "BuildReport",
    "CsvSink",
    "JsonlSink",
    "Sink",
    "SinkError",
    "SinkHealth",
    "SinkSettings",
    "WorkbookSink",
    "build_workbook",
    "check_totals",
    "journal_path",
    "normalize_run_info",
    "open_sink",
    "read_journal",
    "totals_from_stats",
    "workbook_path",
]

#: extension -> sink class
SUFFIXES: dict[str, type[WorkbookSink] | type[RowFileSink]] = {
    ".xlsx": WorkbookSink, ".csv": CsvSink, ".jsonl": JsonlSink}


def open_sink(path: str | os.PathLike[str], *, run_info: Mapping[str, Any] | None = None,
              settings: SinkSettings | None = None) -> Sink:
    """The sink for ``path`` by its extension (.xlsx, .csv, .jsonl), opened for appending.

    ``run_info`` may carry ``config`` (the effective config, a dict), ``model`` (the model
    card, a dict), ``software_version`` and ``started_ns`` (default: now).
    """
    suffix = Path(path).suffix.lower()
    cls = SUFFIXES.get(suffix)
    if cls is None:
        raise ConfigError(f"log file {os.fspath(path)!r}: unknown extension {suffix or '(none)'!r}; "
                          f"accepted: {', '.join(SUFFIXES)}")
    return cls(path, run_info=run_info, settings=settings)
