"""The Objects sheet, aggregated incrementally: running statistics per tracked object.

An object is a track id within a source and a session (a restart starts new ids).  Only
running sums, extremes and a class histogram are kept per object, never its detections,
so memory grows with the number of objects, not with the length of the run.  Detections
without a confirmed track (id < 0, e.g. before the tracker confirms) are not objects.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from service.sinks.rows import OBJECT_COLUMNS, UNTRACKED_ID, Row

__all__ = ["ObjectKey", "ObjectTable"]

#: (session, source, track id)
ObjectKey = tuple[int, str, int]
_DYNAMIC, _STATIC = "dynamic", "static"


@dataclass(slots=True)
class _Track:
    """Running statistics of one object."""

    frames: int = 0
    classes: Counter[str] = field(default_factory=Counter)
    dynamic: bool = False
    static: bool = False
    last_distance: float | None = None
    distance_sum: float = 0.0
    distance_n: int = 0
    distance_min: float = math.inf
    displacement_max: float | None = None
    confidence_sum: float = 0.0
    confidence_n: int = 0
    first_seen: str = ""
    last_seen: str = ""

    def add(self, row: Row) -> None:
        self.frames += 1
        self.classes[row["class_name"]] += 1
        self.dynamic = self.dynamic or row["state"] == _DYNAMIC
        self.static = self.static or row["state"] == _STATIC
        d = row["distance_m"]
        if d is not None:
            self.last_distance = d
            self.distance_sum += d
            self.distance_n += 1
            self.distance_min = min(self.distance_min, d)
        disp = row["displacement_m"]
        if disp is not None:
            old = self.displacement_max
            self.displacement_max = disp if old is None else max(old, disp)
        c = row["confidence"]
        if c is not None:
            self.confidence_sum += c
            self.confidence_n += 1
        t = row["time"]  # fixed-width ISO 8601: text order is time order
        self.first_seen = min(self.first_seen, t) if self.first_seen else t
        self.last_seen = max(self.last_seen, t)

    def motion(self) -> str:
        """Dynamic if it ever moved, else Static; Unknown when the tracker never decided."""
        return "Dynamic" if self.dynamic else "Static" if self.static else "Unknown"

    def main_class(self) -> str:
        """The most frequent class (ties: the one seen first)."""
        return self.classes.most_common(1)[0][0] if self.classes else ""


class ObjectTable:
    """Objects keyed by (session, source, track id), fed one detection row at a time."""

    def __init__(self) -> None:
        self._tracks: dict[ObjectKey, _Track] = {}

    def __len__(self) -> int:
        return len(self._tracks)

    def add(self, row: Row) -> None:
        key = (int(row["session"]), str(row["source"]), int(row["object"]))
        if key[2] <= UNTRACKED_ID:  # a detection not (yet) in a confirmed track: in Detections only
            return
        track = self._tracks.get(key)
        if track is None:
            track = self._tracks[key] = _Track()
        track.add(row)

    def frames(self, key: ObjectKey) -> int:
        return self._tracks[key].frames

    def label(self, key: ObjectKey, *, with_session: bool) -> str:
        """A short name for charts: ``cam1 #3 banana`` (``s2 cam1 #3 banana`` across sessions)."""
        session, source, obj = key
        text = f"{source} #{obj} {self._tracks[key].main_class()}"
        return f"s{session} {text}" if with_session else text

    def longest(self, n: int) -> list[ObjectKey]:
        """The ``n`` objects seen in the most frames (ties: lower key first)."""
        return sorted(self._tracks, key=lambda k: (-self._tracks[k].frames, k))[:n]

    def rows(self) -> list[list[Any]]:
        """The Objects sheet's rows in OBJECT_COLUMNS order, by session, source, object no."""
        out = []
        for key in sorted(self._tracks):
            session, source, obj = key
            t = self._tracks[key]
            values = {
                "object": obj, "class_name": t.main_class(), "motion": t.motion(),
                "distance_m": t.last_distance, "first_seen": t.first_seen, "last_seen": t.last_seen,
                "frames": t.frames,
                "mean_distance_m": t.distance_sum / t.distance_n if t.distance_n else None,
                "min_distance_m": t.distance_min if t.distance_n else None,
                "max_displacement_m": t.displacement_max,
                "mean_confidence": t.confidence_sum / t.confidence_n if t.confidence_n else None,
                "source": source, "session": session,
            }
            out.append([values[c.key] for c in OBJECT_COLUMNS])
        return out
