"""What the CSV and JSON-lines sinks share: rows appended durably, run info in a sidecar.

The rows file is append-only and made durable like the journal (flush + fsync at least
every ``sync_interval_s``), so it needs no rebuild: it *is* the log.  The run information
(config, model card, software version, start and end, frame counters) of every session
goes to ``<file>.run.json``, replaced atomically whenever it changes.  Reopening the same
path after a crash or a clean end appends a new session.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from segmentation.core.settings import atomic_write_bytes
from service.detections import Detections
from service.sinks.base import (
    BaseSink,
    SinkError,
    SinkSettings,
    check_totals,
    iso_utc,
    normalize_run_info,
)
from service.sinks.durable import DurableAppender, head_line, tail_lines
from service.sinks.rows import Row, RowBuilder

__all__ = ["RUN_SUFFIX", "RowFileSink"]

log = logging.getLogger("rgbd_detect.sinks")

RUN_SUFFIX = ".run.json"
RUN_FORMAT = "rgbd-detect-run"
RUN_FORMAT_VERSION = 1


class RowFileSink(BaseSink):
    """A rows file; subclasses say how a header, rows and a line's session are written."""

    def __init__(self, path: str | os.PathLike[str], *, run_info: Mapping[str, Any] | None = None,
                 settings: SinkSettings | None = None) -> None:
        super().__init__()
        self.path = Path(path)
        self.sidecar = self.path.with_name(self.path.name + RUN_SUFFIX)
        self.settings = settings or SinkSettings()
        info = normalize_run_info(run_info)
        first = head_line(self.path)
        if first and not self._is_ours(first):  # checked before anything touches the file
            raise SinkError(f"{self.path} exists and is not a log with these columns; appending "
                            "would mix formats; choose another path")
        self._file = DurableAppender(self.path, sync_interval_s=self.settings.sync_interval_s,
                                     backlog_bytes=self.settings.backlog_bytes,
                                     preamble=self._header())
        sessions = self._read_sidecar()
        known = [int(s["session"]) for s in sessions if isinstance(s.get("session"), int)]
        self.session = max([self._last_session_in_file(), *known], default=0) + 1
        if self._file.initial_size == 0:
            self._file.write(self._header())
        self._sidecar_lock = threading.Lock()
        self._sessions = [*sessions, {
            "session": self.session, "started": iso_utc(info["started_ns"]), "ended": None,
            "started_ns": info["started_ns"], "ended_ns": None,
            "software_version": info["software_version"], "totals": {},
            "config": info["config"], "model": info["model"]}]
        self._save_sidecar()
        self._rows = RowBuilder(session=self.session)

    # ------------------------------------------------------------------ format (subclasses)
    def _header(self) -> bytes:
        """What starts a new file (b'' for none)."""
        raise NotImplementedError

    def _encode(self, rows: list[Row]) -> bytes:
        """The lines of ``rows``."""
        raise NotImplementedError

    def _session_of(self, line: bytes) -> int | None:
        """The session of one data line (None if it is not a data line)."""
        raise NotImplementedError

    def _is_ours(self, first_line: bytes) -> bool:
        """Whether an existing file's first line is one this sink writes."""
        raise NotImplementedError

    # ------------------------------------------------------------------ Sink
    def write(self, det: Detections) -> None:
        self._check_open("write")
        rows = self._rows.rows(det)
        if rows:
            self._file.write(self._encode(rows))

    def flush(self) -> None:
        self._check_open("flush")
        self._file.sync()

    def set_totals(self, totals: Mapping[str, int]) -> None:
        self._check_open("set_totals")
        checked = check_totals(totals)
        with self._sidecar_lock:
            self._sessions[-1]["totals"] = checked
            self._save_sidecar()

    def _finish(self) -> None:
        """Close the rows file (what it would not take is saved elsewhere, see ``health``),
        then the end time to the sidecar; a sidecar that cannot be written is logged (the rows
        are safe), not raised."""
        try:
            self._file.close()
        finally:
            with self._sidecar_lock:
                ended = time.time_ns()
                self._sessions[-1].update(ended_ns=ended, ended=iso_utc(ended))
                try:
                    self._save_sidecar()
                except SinkError as err:
                    self._notes.append(f"the end of the run is not in {self.sidecar}: {err}")
                    log.error("%s", self._notes[-1])

    # ------------------------------------------------------------------ helpers
    def _last_session_in_file(self) -> int:
        for line in tail_lines(self.path):
            session = self._session_of(line)
            if session is not None:
                return session
        return 0

    def _read_sidecar(self) -> list[dict[str, Any]]:
        try:
            data = json.loads(self.sidecar.read_bytes())
        except FileNotFoundError:
            return []
        except (OSError, ValueError) as err:
            log.warning("%s: unreadable (%s); starting a new list of sessions", self.sidecar, err)
            return []
        sessions = data.get("sessions") if isinstance(data, dict) else None
        return [s for s in sessions if isinstance(s, dict)] if isinstance(sessions, list) else []

    def _save_sidecar(self) -> None:
        doc = {"format": RUN_FORMAT, "version": RUN_FORMAT_VERSION, "log": self.path.name,
               "sessions": self._sessions}
        try:
            atomic_write_bytes(self.sidecar, json.dumps(doc, indent=1, default=str).encode("utf-8"))
        except OSError as err:
            raise SinkError(f"{self.sidecar}: cannot write the run information ({err.strerror})") from err
