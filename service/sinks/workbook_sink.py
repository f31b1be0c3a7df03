"""The crash-safe workbook sink: journal first, workbook rebuilt from it.

``write`` appends the frame's detection lines to ``<workbook>.journal.jsonl`` (a memory
copy); the journal's sync thread makes them durable within ``sync_interval_s``; a rebuild
thread turns the journal into the workbook every ``rebuild_interval_s`` (or less often, see
``rebuild_budget``), reading only what is already flushed; ``close`` writes the end record,
syncs and rebuilds once more.  Opening a path whose journal exists continues it as a new
session and rebuilds the workbook at once: that is the recovery after a crash.
"""

from __future__ import annotations

import glob
import logging
import os
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from segmentation.core.errors import RgbdDetectError
from service.detections import Detections
from service.sinks.base import BaseSink, SinkError, SinkSettings, check_totals, normalize_run_info
from service.sinks.durable import DurableAppender
from service.sinks.journal import (
    encode,
    end_record,
    header_record,
    journal_path,
    last_session,
    totals_record,
)
from service.sinks.rows import RowBuilder
from service.sinks.workbook_build import BuildCancelledError, BuildReport, build_workbook

__all__ = ["WorkbookSink"]

log = logging.getLogger("rgbd_detect.sinks")


class WorkbookSink(BaseSink):
    """``run.xlsx`` (Objects, Detections, Chart, Run) backed by ``run.xlsx.journal.jsonl``."""

    def __init__(self, path: str | os.PathLike[str], *, run_info: Mapping[str, Any] | None = None,
                 settings: SinkSettings | None = None) -> None:
        super().__init__()
        self.path = Path(path)
        journal = journal_path(self.path)
        self.settings = settings or SinkSettings()
        info = normalize_run_info(run_info)
        if self.path.exists() and not journal.exists():
            raise SinkError(f"{self.path} exists but has no journal {journal.name} beside it, so it "
                            "is not a log of ours and would be replaced; choose another path")
        self.session = last_session(journal) + 1
        header = encode(header_record(session=self.session, info=info))
        self._file = DurableAppender(journal, sync_interval_s=self.settings.sync_interval_s,
                                     backlog_bytes=self.settings.backlog_bytes, preamble=header)
        #: True when an earlier run's journal was found (and is rebuilt right away)
        self.continued = self._file.initial_size > 0
        try:
            if self.continued:
                log.warning("%s: continuing an existing journal as session %d (rebuilding the "
                            "workbook from it)", self.journal, self.session)
            self._remove_stale_temps()
            self._rows = RowBuilder(session=self.session)
            self._file.write(header)
            self._file.sync()  # a log that cannot even start is refused here, not later
        except BaseException:
            self._file.close(save_backlog=False)
            raise
        #: the report of the last successful rebuild (None before the first)
        self.last_report: BuildReport | None = None
        self._build_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._rebuild_loop, name=f"rebuild-{self.path.name}",
                                        daemon=True)
        self._thread.start()

    @property
    def journal(self) -> Path:
        """The journal: ``<workbook>.journal.jsonl``, or where it was restored after it was
        deleted or replaced while logging (see ``health().notes``)."""
        return self._file.path

    # ------------------------------------------------------------------ Sink
    def write(self, det: Detections) -> None:
        self._check_open("write")
        rows = self._rows.rows(det)
        if rows:
            self._file.write(b"".join(encode({"kind": "det", **row}) for row in rows))

    def flush(self) -> None:
        self._check_open("flush")
        self._file.sync()

    def set_totals(self, totals: Mapping[str, int]) -> None:
        self._check_open("set_totals")
        self._file.write(encode(totals_record(session=self.session, totals=check_totals(totals))))

    def _finish(self) -> None:
        """End time to the journal, sync, stop the rebuilds, rebuild a last time.

        A journal that would not take its last lines has them saved elsewhere (logged, in
        ``health().notes``); a workbook that cannot be written is logged with the command that
        rebuilds it, not raised: the journal holds every row."""
        try:
            self._file.write(encode(end_record(session=self.session, ended_ns=time.time_ns())))
        finally:
            self._stop.set()
            self._thread.join()
            self._file.close()
        try:
            self.rebuild()
        except RgbdDetectError as err:  # a full disk, or a journal only saved elsewhere
            saved = self._file.saved_to
            source = saved if saved is not None and not self.journal.exists() else self.journal
            note = (f"{self.path} was not rebuilt at close ({err}); rebuild it with: "
                    f"rgbd-detect log recover {source}")
            self._notes.append(note)
            log.error("%s", note)

    # ------------------------------------------------------------------ rebuilds
    def rebuild(self, *, end_offset: int | None = None,
                cancel: threading.Event | None = None) -> BuildReport:
        """Rebuild the workbook now from the journal (what is flushed, unless closed)."""
        with self._build_lock:
            if end_offset is None and not self.closed:
                end_offset = self._file.flushed_offset
            report = build_workbook(self.journal, self.path, settings=self.settings,
                                    end_offset=end_offset, cancel=cancel)
            self.last_report = report
        if report.read.bad_count:
            log.warning("%s", report.read.describe())
        return report

    def _rebuild_loop(self) -> None:
        wait, built = 0.0, -1  # the first rebuild right away: creates, or recovers, the workbook
        failing = False  # a failure is logged when it starts, not on every retry
        while not self._stop.wait(wait):
            wait = self.settings.rebuild_interval_s
            offset = self._file.flushed_offset
            if offset == built:
                continue
            t0 = time.monotonic()
            try:
                self.rebuild(end_offset=offset, cancel=self._stop)
                built = offset
                if failing:
                    log.warning("%s: rebuilt again", self.path)
                failing = False
            except BuildCancelledError:
                return
            except RgbdDetectError as err:  # e.g. a full disk, or the workbook open elsewhere
                if not failing:
                    log.warning("%s: periodic rebuild failed (the journal is intact; retried every "
                                "%g s, logged again when it works): %s", self.path, wait, err)
                failing = True
            except Exception:  # a logging thread must never take the service down
                if not failing:
                    log.exception("%s: periodic rebuild failed (will retry)", self.path)
                failing = True
            took = time.monotonic() - t0
            wait = max(wait, took / self.settings.rebuild_budget)

    def _remove_stale_temps(self) -> None:
        """Temp workbooks a crash left behind (we hold the journal's lock: none is live)."""
        pattern = os.path.join(glob.escape(str(self.path.parent)), f".{glob.escape(self.path.name)}.*.tmp")
        for stale in glob.glob(pattern):
            try:
                os.unlink(stale)
            except OSError as err:
                log.warning("cannot remove the stale temp file %s: %s", stale, err.strerror)
