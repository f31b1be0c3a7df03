"""The journal: an append-only JSON-lines file beside the workbook, the log's source of truth.

One JSON object a line, its ``kind`` first:

- ``header``: a session starts (``session``, ``started_ns``, ``software_version``,
  ``config``, ``model``, ``columns``); a restart on the same path starts session 2, ...
- ``det``: one detection, the row keys of :data:`~service.sinks.rows.DETECTION_KEYS`;
- ``totals``: the session's frame counters (the last one of a session wins);
- ``end``: the session was closed cleanly at ``ended_ns``.

Reading never fails on a damaged line: a torn last line (a crash mid-write) or any line
that is not a journal record is skipped and counted in the :class:`ReadReport`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from segmentation.core.errors import FormatError
from service.sinks.rows import DETECTION_KEYS

__all__ = ["FORMAT", "FORMAT_VERSION", "JOURNAL_SUFFIX", "ReadReport", "encode", "end_record",
           "header_record", "journal_path", "last_session", "read_journal", "totals_record",
           "workbook_path"]

FORMAT = "rgbd-detect-journal"
FORMAT_VERSION = 1
JOURNAL_SUFFIX = ".journal.jsonl"
KINDS = ("header", "det", "totals", "end")
#: unreadable line numbers kept for the report (the count is always exact)
MAX_REPORTED_LINES = 20
_HEADER_PREFIX = b'{"kind":"header"'
_SESSION_KEY = b'"session":'


def journal_path(workbook: str | os.PathLike[str]) -> Path:
    """``run.xlsx`` -> ``run.xlsx.journal.jsonl``."""
    p = Path(workbook)
    return p.with_name(p.name + JOURNAL_SUFFIX)


def workbook_path(journal: str | os.PathLike[str]) -> Path:
    """``run.xlsx.journal.jsonl`` -> ``run.xlsx``; any other name gets ``.xlsx`` appended."""
    p = Path(journal)
    if p.name.endswith(JOURNAL_SUFFIX) and len(p.name) > len(JOURNAL_SUFFIX):
        return p.with_name(p.name[: -len(JOURNAL_SUFFIX)])
    return p.with_name(p.name + ".xlsx")


def encode(record: dict[str, Any]) -> bytes:
    """One journal line (strict JSON: NaN must already be None)."""
    return json.dumps(record, separators=(",", ":"), ensure_ascii=False, allow_nan=False,
                      default=str).encode("utf-8") + b"\n"


@dataclass(slots=True)
class ReadReport:
    """What reading a journal found besides its records."""

    path: str = ""
    lines: int = 0
    records: int = 0
    bad_count: int = 0
    bad_lines: list[int] = field(default_factory=list)
    torn_tail: bool = False
    """The last line had no newline (a crash mid-write): ignored."""
    offset: int = 0
    """Bytes read (a second pass with this ``end_offset`` reads the same lines)."""

    def _bad(self, line_no: int) -> None:
        self.bad_count += 1
        if len(self.bad_lines) < MAX_REPORTED_LINES:
            self.bad_lines.append(line_no)

    def describe(self) -> str:
        """One sentence for people ('' when every line was read)."""
        parts = []
        if self.torn_tail:
            parts.append(f"ignored a torn last line {self.lines} (a crash mid-write)")
        others = self.bad_count - int(self.torn_tail)
        if others:
            shown = [n for n in self.bad_lines if not (self.torn_tail and n == self.lines)]
            parts.append(f"skipped {others} unreadable line(s) (line {', '.join(map(str, shown))}"
                         f"{', ...' if others > len(shown) else ''})")
        return f"{self.path}: " + "; ".join(parts) if parts else ""


def _parse(line: bytes) -> dict[str, Any] | None:
    try:
        rec = json.loads(line)
    except ValueError:  # JSONDecodeError and UnicodeDecodeError
        return None
    if not isinstance(rec, dict) or rec.get("kind") not in KINDS:
        return None
    if rec["kind"] == "det" and not all(k in rec for k in DETECTION_KEYS):
        return None
    if rec["kind"] != "det" and not isinstance(rec.get("session"), int):
        return None
    return rec


def read_journal(path: str | os.PathLike[str], report: ReadReport, *,
                 end_offset: int | None = None) -> Iterator[dict[str, Any]]:
    """The records of the journal in order, up to byte ``end_offset`` (default: all).

    Damaged lines are skipped and counted in ``report``; a file none of whose lines is a
    record raises :class:`FormatError` (it is not a journal), as does a newer format.
    """
    p = Path(path)
    report.path = str(p)
    try:
        f = p.open("rb")
    except FileNotFoundError as err:
        raise FormatError(f"{p}: no such journal") from err
    except OSError as err:
        raise FormatError(f"{p}: cannot read the journal ({err.strerror})") from err
    with f:
        pos = 0
        for line in f:
            if end_offset is not None and pos >= end_offset:
                break
            pos += len(line)
            report.offset = pos
            report.lines += 1
            if not line.endswith(b"\n"):
                report.torn_tail = True
                report._bad(report.lines)
                break
            if not line.strip():
                continue
            rec = _parse(line)
            if rec is None:
                report._bad(report.lines)
                continue
            if rec["kind"] == "header":
                _check_header(rec, p, report.lines)
            report.records += 1
            yield rec
    if report.records == 0 and report.bad_count > report.torn_tail:
        raise FormatError(f"{p}: not an rgbd-detect journal (no line of it is a journal record)")


def _check_header(rec: dict[str, Any], path: Path, line_no: int) -> None:
    version = rec.get("version")
    if rec.get("format") != FORMAT:
        raise FormatError(f"{path}: line {line_no}: format {rec.get('format')!r}; accepted: {FORMAT!r}")
    if isinstance(version, bool) or not isinstance(version, int) or version > FORMAT_VERSION:
        raise FormatError(f"{path}: line {line_no}: journal version {version!r}; this rgbd-detect "
                          f"reads versions up to {FORMAT_VERSION} (upgrade it)")


def last_session(path: str | os.PathLike[str]) -> int:
    """The highest session number in the journal (0 for a missing or empty one)."""
    p = Path(path)
    best = 0
    try:
        f = p.open("rb")
    except FileNotFoundError:
        return 0
    except OSError as err:
        raise FormatError(f"{p}: cannot read the journal ({err.strerror})") from err
    with f:
        for line in f:
            if not line.endswith(b"\n"):
                continue  # torn
            if line.startswith(_HEADER_PREFIX):
                rec = _parse(line)
                if rec is not None:
                    best = max(best, int(rec["session"]))
            else:  # every other record ends with ..."session":N} (cheap: no JSON parse)
                at = line.rfind(_SESSION_KEY)
                digits = line[at + len(_SESSION_KEY):].rstrip(b"}\r\n") if at >= 0 else b""
                if digits.isdigit():
                    best = max(best, int(digits))
    return best


def header_record(*, session: int, info: dict[str, Any]) -> dict[str, Any]:
    """The line that starts a session (``info`` from ``normalize_run_info``)."""
    return {"kind": "header", "format": FORMAT, "version": FORMAT_VERSION, "session": session,
            "started_ns": info["started_ns"], "software_version": info["software_version"],
            "columns": list(DETECTION_KEYS), "config": info["config"], "model": info["model"]}


def totals_record(*, session: int, totals: dict[str, int]) -> dict[str, Any]:
    """The session's frame counters (checked by ``check_totals``)."""
    return {"kind": "totals", **totals, "session": session}


def end_record(*, session: int, ended_ns: int) -> dict[str, Any]:
    """The line that closes a session cleanly."""
    return {"kind": "end", "ended_ns": ended_ns, "session": session}
