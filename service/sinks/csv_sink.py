"""The CSV sink: the Detections sheet's columns and headers, one row per detection.

UTF-8 with a byte-order mark (so Excel reads units such as ``px²`` right; pandas and
``open(..., encoding="utf-8-sig")`` skip it), RFC 4180 quoting and CRLF line ends, empty
fields for missing values (NaN in the detections).  Floats are written in Python's
shortest round-trip form, so they equal the published JSON values exactly.
"""

from __future__ import annotations

import csv
import io

from service.sinks.rowfile import RowFileSink
from service.sinks.rows import DETECTION_HEADERS, DETECTION_KEYS, Row

__all__ = ["CsvSink"]

BOM = "\N{BYTE ORDER MARK}"
_SESSION = len(DETECTION_KEYS) - 1
if DETECTION_KEYS[_SESSION] != "session":  # the session is read back from the last field
    raise ImportError("service.sinks.rows: 'session' must stay the last column")


def _line(values: list[object]) -> str:
    buf = io.StringIO()
    csv.writer(buf).writerow(values)
    return buf.getvalue()


class CsvSink(RowFileSink):
    """``out.csv`` (plus ``out.csv.run.json``)."""

    def _header(self) -> bytes:
        return (BOM + _line(list(DETECTION_HEADERS))).encode("utf-8")

    def _encode(self, rows: list[Row]) -> bytes:
        buf = io.StringIO()
        writer = csv.writer(buf)
        for row in rows:
            writer.writerow(["" if row[k] is None else row[k] for k in DETECTION_KEYS])
        return buf.getvalue().encode("utf-8")

    def _is_ours(self, first_line: bytes) -> bool:
        return first_line.rstrip(b"\r\n") == self._header().rstrip(b"\r\n")

    def _session_of(self, line: bytes) -> int | None:
        try:
            fields = next(csv.reader([line.decode("utf-8")]))
        except (UnicodeDecodeError, csv.Error, StopIteration):
            return None
        if len(fields) != len(DETECTION_KEYS) or not fields[_SESSION].isdigit():
            return None
        return int(fields[_SESSION])
