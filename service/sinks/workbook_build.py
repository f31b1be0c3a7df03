"""Rebuild the workbook from its journal, streaming, and replace it atomically.

:func:`build_workbook` reads the journal once into a write-only workbook (Objects kept as
running statistics, Detections streamed with rollover), once more for the chart points
of the longest tracks, then writes Chart and Run and replaces the workbook with
``os.replace`` of a fsynced temp file in the same folder: a reader (or a crash) only ever
sees the previous complete workbook or the new complete one.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from zipfile import ZipFile

from openpyxl import Workbook

from segmentation.core.errors import RgbdDetectError
from service.sinks.base import TOTAL_KEYS, SinkError, SinkSettings, iso_utc
from service.sinks.journal import ReadReport, read_journal, workbook_path
from service.sinks.objects import ObjectKey, ObjectTable
from service.sinks.rows import OBJECT_COLUMNS, TEXT, UNTRACKED_ID, Column, excel_datetime
from service.sinks.sheets import DetectionSheets, SheetWriter, write_chart_sheet

__all__ = ["BuildCancelledError", "BuildReport", "build_workbook", "save_atomic"]

#: permissions of a new workbook (a rebuilt one keeps the old file's); mkstemp would give 0600
NEW_FILE_MODE = 0o644
_MODE_BITS = 0o7777
#: rows between two looks at the cancel event
CANCEL_CHECK_ROWS = 4096
RUN_COLUMNS = (Column("section", "Section", TEXT, 16, ""), Column("key", "Key", TEXT, 44, ""),
               Column("value", "Value", TEXT, 70, ""))
_TOTAL_LABELS = {"frames_in": "Frames in", "frames_processed": "Frames processed",
                 "frames_dropped": "Frames dropped", "frames_rejected": "Frames rejected"}


class BuildCancelledError(RgbdDetectError):
    """A rebuild was stopped on request (the sink is closing); the old workbook stays."""


@dataclass(slots=True)
class BuildReport:
    """What a rebuild wrote."""

    workbook: Path
    journal: Path
    detections: int
    objects: int
    sessions: int
    sheets: tuple[str, ...]
    read: ReadReport
    seconds: float

    def summary(self) -> str:
        return (f"{self.workbook}: {self.detections} detections, {self.objects} objects, "
                f"{self.sessions} session(s), sheets {', '.join(self.sheets)} "
                f"({self.seconds:.2f} s)")


@dataclass(slots=True)
class _Session:
    number: int
    header: dict[str, Any] = field(default_factory=dict)
    totals: dict[str, int] = field(default_factory=dict)
    ended_ns: int | None = None
    detections: int = 0
    untracked: int = 0
    frames: int = 0
    last_frame: tuple[str, int] | None = None


def build_workbook(journal: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, *,
                   settings: SinkSettings | None = None, end_offset: int | None = None,
                   cancel: threading.Event | None = None) -> BuildReport:
    """Write the workbook of ``journal`` (default path: the journal's name minus its suffix).

    Reads up to byte ``end_offset`` (default: everything; a torn last line is ignored and
    reported).  Raises FormatError for a file that is not a journal, SinkError when the
    workbook cannot be written, BuildCancelledError when ``cancel`` is set meanwhile.
    """
    t0 = time.monotonic()
    settings = settings or SinkSettings()
    journal, target = Path(journal), Path(out) if out is not None else workbook_path(journal)
    wb = Workbook(write_only=True)
    saved = False
    try:
        objects_sheet = SheetWriter(wb, "Objects", OBJECT_COLUMNS, table_name="ObjectsTable",
                                    tables=settings.tables)
        detections = DetectionSheets(wb, row_limit=settings.row_limit, tables=settings.tables)
        objects = ObjectTable()
        sessions: dict[int, _Session] = {}
        report = ReadReport()
        for rec in _watch(read_journal(journal, report, end_offset=end_offset), cancel):
            s = sessions.setdefault(int(rec["session"]), _Session(int(rec["session"])))
            kind = rec.pop("kind")
            if kind == "det":
                detections.append(rec)
                objects.add(rec)
                s.detections += 1
                s.untracked += int(rec["object"]) <= UNTRACKED_ID
                frame = (rec["source"], rec["frame"])
                s.frames += frame != s.last_frame
                s.last_frame = frame
            elif kind == "header":
                s.header = rec
            elif kind == "totals":
                s.totals = {k: v for k, v in rec.items() if k in TOTAL_KEYS}
            else:
                s.ended_ns = rec.get("ended_ns")
        for row in objects.rows():
            objects_sheet.append(row)
        objects_sheet.finish()
        detections.finish()
        _chart(wb, journal, objects, settings, report.offset, cancel, multi=len(sessions) > 1,
               empty_note=chart_note(sessions, len(objects), settings))
        _run_sheet(wb, journal, sessions, report, settings, len(objects), len(detections.sheets))
        sheets = tuple(ws.title for ws in wb.worksheets)
        save_atomic(wb, target)
        saved = True
    finally:
        if not saved:
            _discard(wb)
    return BuildReport(target, journal, sum(s.detections for s in sessions.values()), len(objects),
                       len(sessions), sheets, report, time.monotonic() - t0)


def _watch(records: Iterator[dict[str, Any]], cancel: threading.Event | None) -> Iterator[dict[str, Any]]:
    for i, rec in enumerate(records):
        if cancel is not None and i % CANCEL_CHECK_ROWS == 0 and cancel.is_set():
            raise BuildCancelledError("rebuild cancelled")
        yield rec


def _chart(wb: Workbook, journal: Path, objects: ObjectTable, settings: SinkSettings, offset: int,
           cancel: threading.Event | None, *, multi: bool, empty_note: str) -> None:
    """Second pass: the points of the longest tracks (decimated to chart_points each)."""
    keys = objects.longest(settings.chart_tracks)
    stride = {k: math.ceil(objects.frames(k) / settings.chart_points) for k in keys}
    seen = dict.fromkeys(keys, 0)
    points: dict[ObjectKey, list[tuple[float, float | None]]] = {k: [] for k in keys}
    if keys:
        for rec in _watch(read_journal(journal, ReadReport(), end_offset=offset), cancel):
            if rec["kind"] != "det":
                continue
            key = (int(rec["session"]), str(rec["source"]), int(rec["object"]))
            if key in seen:
                if seen[key] % stride[key] == 0:
                    points[key].append((rec["elapsed_s"], rec["distance_m"]))
                seen[key] += 1
    series = [(objects.label(k, with_session=multi), points[k]) for k in keys]
    title = f"Distance over time: the {len(keys)} longest track(s)"
    write_chart_sheet(wb, series, title=title, empty_note=empty_note)


def chart_note(sessions: dict[int, _Session], n_objects: int, settings: SinkSettings) -> str:
    """What the Chart sheet says when it draws nothing: what was logged, and why."""
    detections = sum(s.detections for s in sessions.values())
    if detections == 0:
        return ("No detections logged yet: the chart of distance over time appears once tracked "
                "objects are logged.")
    if n_objects:
        return (f"{detections} detections of {n_objects} tracked object(s) logged; none drawn "
                "because chart_tracks is 0 (the [log] settings).")
    pipeline = (sessions[max(sessions)].header.get("config") or {}).get("pipeline") or {}
    hits = (pipeline.get("tracker") or {}).get("confirm_hits")
    setting = f"pipeline.tracker.confirm_hits = {hits}" if hits else "pipeline.tracker.confirm_hits"
    why = (f"The tracker gives an object an id once it is matched in {hits or 'a few'} frames "
           f"({setting}); objects seen in fewer frames, or in frames too far apart to match, "
           "keep -1.")
    return (f"{detections} detection(s) logged, none of them in a confirmed track yet (Object No. "
            f"-1 and state unknown on the Detections sheet), so there is no object to draw. {why}")


def _flatten(prefix: str, value: Any) -> Iterator[tuple[str, Any]]:
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _flatten(f"{prefix}.{k}", v)
    elif isinstance(value, list):
        yield prefix, json.dumps(value, default=str)
    else:
        yield prefix, value


def _run_sheet(wb: Workbook, journal: Path, sessions: dict[int, _Session], report: ReadReport,
               settings: SinkSettings, n_objects: int, n_sheets: int) -> None:
    sheet = SheetWriter(wb, "Run", RUN_COLUMNS, table_name="RunTable", tables=settings.tables)
    log = "Log"
    rows: list[tuple[str, str, Any]] = [
        (log, "Journal", str(journal)), (log, "Rebuilt (UTC)", excel_datetime(iso_utc(time.time_ns()))),
        (log, "Sessions", len(sessions)),
        (log, "Detections", sum(s.detections for s in sessions.values())),
        (log, "Objects", n_objects), (log, "Detections sheets", n_sheets),
        (log, "Rows per sheet (limit)", settings.row_limit),
        (log, "Unreadable journal lines skipped", report.bad_count),
        (log, "Torn last line ignored", "yes" if report.torn_tail else "no"),
    ]
    for number in sorted(sessions):
        s, name = sessions[number], f"Session {number}"
        h = s.header
        started = h.get("started_ns")
        ended = excel_datetime(iso_utc(s.ended_ns)) if isinstance(s.ended_ns, int) else (
            "not closed (recovered from the journal after a crash?)")
        rows += [(name, "Started (UTC)",
                  excel_datetime(iso_utc(started)) if isinstance(started, int) else None),
                 (name, "Ended (UTC)", ended),
                 (name, "Software version", h.get("software_version")),
                 (name, "Detections", s.detections),
                 (name, "Detections without a track (Object No. -1)", s.untracked),
                 (name, "Frames with detections", s.frames)]
        rows += [(name, label, s.totals.get(key)) for key, label in _TOTAL_LABELS.items()]
        for part in ("config", "model"):
            rows += [(name, key, v) for key, v in _flatten(part, h.get(part) or {})]
    for section, key, value in rows:
        sheet.append([section, key, value])
    sheet.finish()


def save_atomic(wb: Workbook, target: Path) -> None:
    """Save ``wb`` to a fsynced temp file beside ``target``, then ``os.replace`` it."""
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as err:
        raise SinkError(f"{target}: cannot create a temp file beside it ({err.strerror})") from err
    os.close(fd)
    try:
        os.chmod(tmp, target.stat().st_mode & _MODE_BITS if target.exists() else NEW_FILE_MODE)
        wb.save(tmp)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, target)
    except OSError as err:
        _close_abandoned_archives(err)
        raise SinkError(f"{target}: cannot write the workbook ({err.strerror or err}); the journal "
                        "still has every detection (rgbd-detect log recover)") from err
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
    _fsync_dir(target.parent)


def _close_abandoned_archives(err: BaseException) -> None:
    """Close the zip archive a failed ``wb.save`` left open (openpyxl keeps it in a frame of
    ``err``'s traceback), and so its file, now: else its finaliser retries the failing write
    when it is collected and prints an unraisable traceback into the log (a full disk)."""
    tb = err.__traceback__
    while tb is not None:
        for value in list(tb.tb_frame.f_locals.values()):
            if isinstance(value, ZipFile) and value.fp is not None:
                fp, value.fp = value.fp, None
                with contextlib.suppress(OSError, ValueError):
                    fp.close()
        tb = tb.tb_next


def _fsync_dir(folder: Path) -> None:
    """Make the rename durable (POSIX; a no-op where folders cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        return
    finally:
        os.close(fd)


def _discard(wb: Workbook) -> None:
    """Finish and remove the temp files of an unsaved write-only workbook's sheets."""
    for ws in wb.worksheets:
        if getattr(ws, "_writer", None) is None:
            continue
        with contextlib.suppress(Exception):  # best effort: openpyxl removes leftovers at exit
            ws.close()
            ws._writer.cleanup()
