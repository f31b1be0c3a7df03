"""The row model every sink shares: one row per detection, the same columns everywhere.

A row is a dict keyed by :data:`DETECTION_KEYS` (the JSON-lines keys); the workbook and
the CSV use the human headers of :data:`DETECTION_COLUMNS`.  Values are exactly the values
of the published JSON message (``service.net.messages``): NaN becomes ``None`` (an empty cell,
an empty CSV field, JSON ``null``), numbers are the same Python floats and ints.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from segmentation.core.units import NS_PER_S
from service.detections import Detections
from service.sinks.base import iso_utc

__all__ = ["DATETIME", "DETECTION_COLUMNS", "DETECTION_HEADERS", "DETECTION_KEYS", "OBJECT_COLUMNS",
           "UNTRACKED_ID", "Column", "Row", "RowBuilder", "excel_datetime"]

Row = dict[str, Any]

#: number formats (Excel codes)
METRES = "0.000"
SECONDS = "0.000"
SCORE = "0.000"
FRACTION = "0.00"
INTEGER = "0"
THOUSANDS = "#,##0"
#: an Excel date-time shown to the millisecond (the journal, CSV and JSON lines keep the
#: ISO 8601 text to the nanosecond)
DATETIME = "yyyy-mm-dd hh:mm:ss.000"
TEXT = ""
#: what a detection's Object No. is when no confirmed track holds it
UNTRACKED_ID = -1


@dataclass(frozen=True, slots=True)
class Column:
    """One column: JSON-lines key, header (with its unit), Excel number format, width, meaning."""

    key: str
    header: str
    number_format: str
    width: float
    doc: str


DETECTION_COLUMNS: tuple[Column, ...] = (
    Column("time", "Time (UTC)", DATETIME, 24, "frame stamp, UTC: a date-time in the workbook "
           "(to the ms), ISO 8601 text to the nanosecond in the journal, CSV and JSON lines"),
    Column("elapsed_s", "Elapsed (s)", SECONDS, 12, "seconds since this source's first frame of the session"),
    Column("source", "Source", TEXT, 20, "camera / source id"),
    Column("frame", "Frame No.", INTEGER, 10, "frame sequence number"),
    Column("object", "Object No.", INTEGER, 11, "track id (unique within source and session); "
           "-1 = in no confirmed track (yet): the tracker gives an id once an object is matched "
           "in a few frames, so a new or briefly seen object, or a run without tracking, has -1; "
           "such rows are in Detections only, not in Objects or Chart"),
    Column("class_name", "Class", TEXT, 16, "class name ('unknown' below the confidence threshold)"),
    Column("class_id", "Class ID", INTEGER, 9, "class index, -1 = unknown"),
    Column("confidence", "Confidence", SCORE, 12, "classifier confidence of the class, 0-1"),
    Column("state", "State", TEXT, 10, "static, dynamic or unknown (not decided yet; always "
           "unknown for Object No. -1)"),
    Column("distance_m", "Distance (m)", METRES, 13, "distance from the camera to the object centre"),
    Column("x_m", "X (m)", METRES, 10, "centre x (right in the camera frame)"),
    Column("y_m", "Y (m)", METRES, 10, "centre y (down in the camera frame)"),
    Column("z_m", "Z (m)", METRES, 10, "centre z (forward in the camera frame)"),
    Column("speed_mps", "Speed (m/s)", METRES, 12, "tracked speed"),
    Column("displacement_m", "Displacement (m)", METRES, 17, "distance from where the object settled"),
    Column("box_x", "Box X (px)", INTEGER, 11, "2D box left"),
    Column("box_y", "Box Y (px)", INTEGER, 11, "2D box top"),
    Column("box_w", "Box W (px)", INTEGER, 11, "2D box width"),
    Column("box_h", "Box H (px)", INTEGER, 11, "2D box height"),
    Column("area_px", "Area (px²)", THOUSANDS, 12, "2D box area, w x h"),
    Column("valid_depth", "Valid Depth (fraction)", FRACTION, 21, "share of the region's pixels with depth"),
    Column("coordinate_frame", "Coordinate Frame", TEXT, 18, "frame of X/Y/Z (camera, or a world frame)"),
    Column("session", "Session", INTEGER, 9, "1 for the first run on this file, 2 after a restart, ..."),
)
DETECTION_KEYS: tuple[str, ...] = tuple(c.key for c in DETECTION_COLUMNS)
DETECTION_HEADERS: tuple[str, ...] = tuple(c.header for c in DETECTION_COLUMNS)

#: the Objects sheet: the original four columns first, with their original names
OBJECT_COLUMNS: tuple[Column, ...] = (
    Column("object", "Object No.", INTEGER, 11, "track id (unique within source and session)"),
    Column("class_name", "Object Class", TEXT, 16, "the class it was detected as most often"),
    Column("motion", "Static/Dynamic", TEXT, 15, "Dynamic if ever dynamic, else Static; Unknown if "
           "the tracker never decided"),
    Column("distance_m", "Distance (from Camera)", METRES + ' "m"', 22, "last measured distance, metres"),
    Column("first_seen", "First Seen (UTC)", DATETIME, 24, "date-time of its first frame"),
    Column("last_seen", "Last Seen (UTC)", DATETIME, 24, "date-time of its last frame"),
    Column("frames", "Frames Seen", INTEGER, 12, "frames with this object"),
    Column("mean_distance_m", "Mean Distance (m)", METRES, 18, "over frames with depth"),
    Column("min_distance_m", "Min Distance (m)", METRES, 17, "over frames with depth"),
    Column("max_displacement_m", "Max Displacement (m)", METRES, 21, "largest displacement reported"),
    Column("mean_confidence", "Mean Confidence", SCORE, 16, "mean classifier confidence"),
    Column("source", "Source", TEXT, 20, "camera / source id"),
    Column("session", "Session", INTEGER, 9, "as in Detections"),
)


def excel_datetime(iso: str) -> datetime | str:
    """``2023-11-14T22:13:20.000000123Z`` as a naive UTC datetime to the microsecond (Excel
    shows, and openpyxl reads back, milliseconds); other text is returned as it is."""
    head, _, fraction = iso.rstrip("Z").partition(".")
    try:
        whole = datetime.strptime(head, "%Y-%m-%dT%H:%M:%S")
        micro = int((fraction + "000000")[:6]) if fraction else 0
    except ValueError:
        return iso
    return whole.replace(microsecond=micro)


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


class RowBuilder:
    """Detections to rows; remembers each source's first stamp (for Elapsed).  Thread-safe."""

    def __init__(self, *, session: int) -> None:
        self.session = session
        self._first: dict[str, int] = {}
        self._lock = threading.Lock()

    def rows(self, det: Detections) -> list[Row]:
        """The rows of one frame (none for a frame without detections)."""
        with self._lock:
            first = self._first.setdefault(det.source, int(det.stamp_ns))
        n = len(det)
        if n == 0:
            return []
        time_text = iso_utc(det.stamp_ns)
        elapsed = (int(det.stamp_ns) - first) / NS_PER_S
        boxes = det.boxes.tolist()
        centers = det.centers.tolist()
        cols = {name: getattr(det, name).tolist() for name in (
            "class_ids", "scores", "distances", "track_ids", "speeds", "displacements", "valid_depth")}
        out: list[Row] = []
        for i in range(n):
            x, y, w, h = boxes[i]
            cx, cy, cz = centers[i]
            out.append({
                "time": time_text, "elapsed_s": elapsed, "source": det.source,
                "frame": int(det.sequence), "object": cols["track_ids"][i],
                "class_name": det.class_names[i], "class_id": cols["class_ids"][i],
                "confidence": _finite(cols["scores"][i]), "state": det.states[i],
                "distance_m": _finite(cols["distances"][i]),
                "x_m": _finite(cx), "y_m": _finite(cy), "z_m": _finite(cz),
                "speed_mps": _finite(cols["speeds"][i]),
                "displacement_m": _finite(cols["displacements"][i]),
                "box_x": x, "box_y": y, "box_w": w, "box_h": h, "area_px": w * h,
                "valid_depth": _finite(cols["valid_depth"][i]),
                "coordinate_frame": det.frame_id, "session": self.session,
            })
        return out
