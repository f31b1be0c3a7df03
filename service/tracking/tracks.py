"""The tracks of one tracker as one table: a row per track, a column per field.

Every numeric field is an array with a row per track, in the order tracks were started
(association, confirmation and id order follow it), so the per-frame work runs on all tracks
at once (:mod:`service.tracking.motion`).  Per-track Python objects are kept only where a
track needs them: its class counts and the raw positions it collects while tentative.

Arithmetic that the per-track code did with scalars is done here element by element in the
same order, so results are bit-identical: the norm of a 3-vector through ``x @ x`` (BLAS
``dot``, as ``np.linalg.norm`` of one vector), the measurement variance at one depth through
Python floats (:func:`scalar_variance`, as ``measurement_variance`` of one float).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, fields
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from models.metadata import UNKNOWN
from service.detections import MotionState
from service.tracking.settings import TrackerSettings

__all__ = ["UNKNOWN_CLASS", "Measured", "State", "TrackTable", "measurement_variance", "row_norms",
           "scalar_variance"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
UNKNOWN_CLASS = UNKNOWN
INITIAL_SPEED_SIGMAS = 2.0
"""The velocity prior of a new track: max_speed_m_s is this many sigmas."""
NO_ID = -1


class State(IntEnum):
    """A track's motion state as a column code."""

    UNKNOWN = 0
    STATIC = 1
    DYNAMIC = 2

    @property
    def motion(self) -> MotionState:
        """The :class:`~service.detections.MotionState` it stands for."""
        return _MOTION[self]


_MOTION = {State.UNKNOWN: MotionState.UNKNOWN, State.STATIC: MotionState.STATIC,
           State.DYNAMIC: MotionState.DYNAMIC}
STATE_NAMES = tuple(_MOTION[s].value for s in State)
"""Output state string by :class:`State` code."""
UNKNOWN_CODE = 0
"""Class code of ``unknown`` (see :attr:`TrackTable.codes`)."""


def _no_nan(depth: float | F64) -> F64:
    z = np.asarray(depth, np.float64)
    return np.nan_to_num(z, nan=0.0) if not np.isfinite(z).all() else z


def measurement_variance(depth: float | F64, s: TrackerSettings) -> F64:
    """Per-axis variance (m²) of a detection's position at camera z-depth ``depth``."""
    z = _no_nan(depth)
    return np.asarray(s.noise_floor_m ** 2 + (s.noise_at_1m_m * z * z) ** 2, np.float64)


def scalar_variance(depths: F64, s: TrackerSettings) -> F64:
    """:func:`measurement_variance` of each depth on its own (a float each, bit for bit: the
    square of one float goes through ``pow``, that of an array through a multiplication)."""
    floor, k = s.noise_floor_m ** 2, s.noise_at_1m_m
    return np.array([floor + (k * d * d) ** 2 for d in _no_nan(depths).tolist()], np.float64)


def row_norms(v: F64) -> F64:
    """Euclidean norm of each row, bit for bit as ``np.linalg.norm`` of that row alone."""
    if not len(v):
        return np.zeros(0)
    c = np.ascontiguousarray(v, np.float64)
    return np.asarray(np.sqrt(np.matmul(c[:, None, :], c[:, :, None])[:, 0, 0]), np.float64)


@dataclass(frozen=True, slots=True)
class Measured:
    """Some detections of a frame, as the tracker sees them (a row each)."""

    z: F64
    """(m, 3) positions (tracker coordinates)."""
    depth: F64
    """(m,) camera z-depths (they set the noise)."""
    box: F64
    """(m, 4) 2D boxes x, y, w, h."""
    log_size: F64
    """(m, 2) log metric width and height (NaN where unknown)."""
    classes: tuple[str, ...]


def _rows(*shape: int) -> F64:
    return np.zeros((0, *shape))


def _ints() -> I64:
    return np.zeros(0, np.int64)


@dataclass(slots=True, eq=False)
class TrackTable:
    """Tentative and confirmed tracks, a row each (mutable; owned by one tracker)."""

    x: F64 = field(default_factory=lambda: _rows(3))
    """Filtered positions (tracker coordinates)."""
    v: F64 = field(default_factory=lambda: _rows(3))
    """Filtered velocities (m/s)."""
    cov: F64 = field(default_factory=lambda: _rows(2, 2))
    """Per-axis covariance of (position, velocity)."""
    t: F64 = field(default_factory=lambda: _rows())
    """Tracker clock (s) of the last update."""
    track_id: I64 = field(default_factory=lambda: _ints())
    """Public id, -1 until confirmed."""
    hits: I64 = field(default_factory=lambda: _ints())
    clean_hits: I64 = field(default_factory=lambda: _ints())
    """Consecutive matches not suspected to be a fragment of another track."""
    misses: I64 = field(default_factory=lambda: _ints())
    """Consecutive frames without a match."""
    last_box: F64 = field(default_factory=lambda: _rows(4))
    """2D box of the latest matched measurement."""
    last_depth: F64 = field(default_factory=lambda: _rows())
    """Camera depth of the latest matched measurement."""
    log_size: F64 = field(default_factory=lambda: _rows(2))
    """Smoothed log metric width and height (for the size cost)."""
    usual_box: F64 = field(default_factory=lambda: _rows(4))
    """2D box of the object's usual segmentation: of the latest consistent measurement, but not
    within ``resegment_frames`` of a region that grew (which may be a merge with a neighbour)."""
    usual_wait: I64 = field(default_factory=lambda: _ints())
    """Consistent measurements still to come before ``usual_box`` follows them again."""
    undo_on: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    """Whether the latest adoption of a segmentation can still be undone."""
    undo_size: F64 = field(default_factory=lambda: _rows(2))
    """Log size before that adoption."""
    undo_jump: F64 = field(default_factory=lambda: _rows(3))
    """The jump of that adoption."""
    undo_left: I64 = field(default_factory=lambda: _ints())
    """Measurements left during which a return to the old segmentation undoes the adoption."""
    state: I64 = field(default_factory=lambda: _ints())
    """:class:`State` codes."""
    settled: F64 = field(default_factory=lambda: _rows(3))
    settle_n: I64 = field(default_factory=lambda: _ints())
    """Measurements averaged into ``settled`` so far (up to ``settle_frames``)."""
    over: I64 = field(default_factory=lambda: _ints())
    """Consecutive updates beyond the dynamic threshold."""
    still_center: F64 = field(default_factory=lambda: _rows(3))
    still_since: F64 = field(default_factory=lambda: _rows())
    odd: I64 = field(default_factory=lambda: _ints())
    """Consecutive matches of inconsistent size (a different segmentation)."""
    classes: list[Counter[str]] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)
    """The most frequent known class seen per track (``unknown`` if none), kept up to date."""
    label_code: I64 = field(default_factory=lambda: _ints())
    """``labels`` as class codes."""
    codes: dict[str, int] = field(default_factory=lambda: {UNKNOWN_CLASS: UNKNOWN_CODE})
    """A code for every class name seen (``unknown`` is 0), for comparing classes as numbers."""
    measurements: list[list[F64]] = field(default_factory=list)
    """Raw positions while tentative (the settled point is their mean)."""

    def __len__(self) -> int:
        return len(self.t)

    @property
    def confirmed(self) -> NDArray[np.bool_]:
        return np.asarray(self.track_id >= 0)

    def code(self, names: tuple[str, ...]) -> I64:
        """The class code of each name."""
        codes = self.codes
        return np.array([codes.setdefault(c, len(codes)) for c in names], np.int64)

    def keep(self, mask: NDArray[np.bool_]) -> None:
        """Drop the rows where ``mask`` is False (the others keep their order)."""
        if mask.all():
            return
        idx = np.flatnonzero(mask).tolist()
        for f in fields(self):
            col = getattr(self, f.name)
            if isinstance(col, list):
                setattr(self, f.name, [col[i] for i in idx])
            elif isinstance(col, np.ndarray):
                setattr(self, f.name, col[mask])

    def start(self, m: Measured, now: float, s: TrackerSettings) -> None:
        """Append a tentative track at each measurement of ``m``."""
        n = len(m.depth)
        if not n:
            return
        v0 = s.max_speed_m_s / INITIAL_SPEED_SIGMAS
        cov = np.zeros((n, 2, 2))
        cov[:, 0, 0] = scalar_variance(m.depth, s)
        cov[:, 1, 1] = v0 * v0
        zeros3, zeros, ints = np.zeros((n, 3)), np.zeros(n), np.zeros(n, np.int64)
        new = {"x": m.z, "v": zeros3, "cov": cov, "t": np.full(n, now), "track_id": np.full(n, NO_ID),
               "hits": np.ones(n, np.int64), "clean_hits": ints, "misses": ints, "last_box": m.box,
               "last_depth": m.depth, "log_size": m.log_size, "usual_box": m.box, "usual_wait": ints,
               "undo_on": np.zeros(n, bool), "undo_size": np.zeros((n, 2)), "undo_jump": zeros3,
               "undo_left": ints, "state": np.full(n, int(State.UNKNOWN)), "settled": zeros3,
               "settle_n": ints, "over": ints, "still_center": zeros3, "still_since": zeros, "odd": ints,
               "label_code": self.code(m.classes)}
        for name, col in new.items():
            setattr(self, name, np.concatenate([getattr(self, name), col]))
        for i, c in enumerate(m.classes):
            self.classes.append(Counter({c: 1}))
            self.labels.append(c)
            self.measurements.append([m.z[i].copy()])

    def count_class(self, row: int, name: str) -> None:
        """One more sighting of class ``name`` on track ``row`` (its label follows the counts:
        the most frequent known class, the greater name on a tie)."""
        counts = self.classes[row]
        counts[name] += 1
        if name == UNKNOWN_CLASS:
            return
        label = self.labels[row]
        if label == UNKNOWN_CLASS or (counts[name], name) > (counts[label], label):
            self.labels[row] = name
            self.label_code[row] = self.codes.setdefault(name, len(self.codes))

    def confirm(self, row: int, track_id: int, now: float) -> None:
        """Give track ``row`` its id and let it settle at the mean of its measurements."""
        self.track_id[row] = track_id
        self.state[row] = State.STATIC
        seen = self.measurements[row]
        self.settled[row] = np.mean(seen, axis=0) if seen else self.x[row]
        self.settle_n[row] = max(1, len(seen))
        self.measurements[row] = []
        self.still_center[row] = self.x[row]
        self.still_since[row] = now

    def speeds(self, rows: I64) -> F64:
        """Filtered speed (m/s) of each track in ``rows``."""
        return row_norms(self.v[rows])

    def displacements(self, rows: I64) -> F64:
        """Distance of the filtered position from where the track settled, per track in ``rows``."""
        return row_norms(self.x[rows] - self.settled[rows])
