"""The JSON-lines sink: one JSON object per detection, keyed like the Detections columns.

Keys are :data:`~service.sinks.rows.DETECTION_KEYS` (``distance_m``, ``x_m``, ...; the
units are in the names), values exactly those of the published JSON message (``null``
where the message has ``null``).  Strict JSON, UTF-8, one object per ``\\n``-ended line.
"""

from __future__ import annotations

import json

from service.sinks.rowfile import RowFileSink
from service.sinks.rows import DETECTION_KEYS, Row

__all__ = ["JsonlSink"]


def _dumps(row: Row) -> str:
    return json.dumps(row, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


class JsonlSink(RowFileSink):
    """``out.jsonl`` (plus ``out.jsonl.run.json``)."""

    def _header(self) -> bytes:
        return b""

    def _encode(self, rows: list[Row]) -> bytes:
        return "".join(_dumps(row) + "\n" for row in rows).encode("utf-8")

    def _is_ours(self, first_line: bytes) -> bool:
        try:
            obj = json.loads(first_line)
        except ValueError:
            return False
        return isinstance(obj, dict) and tuple(obj) == DETECTION_KEYS

    def _session_of(self, line: bytes) -> int | None:
        try:
            obj = json.loads(line)
        except ValueError:
            return None
        session = obj.get("session") if isinstance(obj, dict) else None
        return session if isinstance(session, int) and not isinstance(session, bool) else None
