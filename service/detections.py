"""Detections of one frame: a column data model, n objects first.

Fields map one-to-one onto ROS 2 ``vision_msgs/Detection3D`` (``track_ids`` = id, class id,
score, 3D box centre and size in metres) plus distance, z-depth, 2D box, static/dynamic
state, speed and valid-depth fraction.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from segmentation.core.arrays import read_only_view as _ro  # short name used in Detections
from segmentation.core.errors import ValidationError, describe

__all__ = ["Detections", "MotionState"]


class MotionState(StrEnum):
    """Whether an object moved (tracking decides; ``unknown`` before it has)."""

    UNKNOWN = "unknown"
    STATIC = "static"
    DYNAMIC = "dynamic"


_COLUMNS: dict[str, tuple[tuple[int, ...], type]] = {
    "boxes": ((4,), np.int32),
    "class_ids": ((), np.int32),
    "scores": ((), np.float32),
    "centers": ((3,), np.float64),
    "sizes": ((3,), np.float64),
    "distances": ((), np.float64),
    "depths": ((), np.float64),
    "valid_depth": ((), np.float32),
    "track_ids": ((), np.int64),
    "speeds": ((), np.float64),
    "displacements": ((), np.float64),
}


@dataclass(frozen=True, slots=True, kw_only=True)
class Detections:
    """n detections of one frame of ``source``, built by keyword.

    Every per-object column has n rows (n first); ``source``, ``sequence``, ``stamp_ns``,
    ``frame_id`` and ``timings_ms`` describe the frame.  Columns are read-only.
    """

    source: str
    """The camera (or recording) the frame came from: a non-empty string."""
    sequence: int
    """The frame's sequence number within ``source``."""
    stamp_ns: int
    """When the frame was taken: nanoseconds since the Unix epoch."""
    boxes: NDArray[np.int32]
    """Shape ``(n, 4)``, int32: the 2D box of each object, ``x, y, w, h`` in pixels."""
    class_ids: NDArray[np.int32]
    """Shape ``(n,)``, int32: class index of each object, -1 = unknown."""
    class_names: tuple[str, ...]
    """n strings: class name of each object ("unknown" below the confidence threshold)."""
    scores: NDArray[np.float32]
    """Shape ``(n,)``, float32: class confidence of each object."""
    centers: NDArray[np.float64]
    """Shape ``(n, 3)``, float64: 3D centre in metres, camera frame (x right, y down,
    z forward; world frame when ``frame_id`` says so); NaN without depth."""
    sizes: NDArray[np.float64]
    """Shape ``(n, 3)``, float64: 3D size (extent) in metres; NaN without depth."""
    distances: NDArray[np.float64]
    """Shape ``(n,)``, float64: ``||center||`` in metres."""
    depths: NDArray[np.float64]
    """Shape ``(n,)``, float64: z-depth in metres."""
    valid_depth: NDArray[np.float32]
    """Shape ``(n,)``, float32: fraction of the object's pixels with valid depth."""
    track_ids: NDArray[np.int64]
    """Shape ``(n,)``, int64: track id of each object (set by the tracker)."""
    states: tuple[str, ...]
    """n strings, each a :class:`MotionState` value: static, dynamic or unknown."""
    speeds: NDArray[np.float64]
    """Shape ``(n,)``, float64: speed in m/s (NaN before tracking)."""
    displacements: NDArray[np.float64]
    """Shape ``(n,)``, float64: metres from where the object settled (NaN before tracking)."""
    frame_id: str = "camera"
    """The coordinate frame of ``centers`` (ROS 2 ``header.frame_id``)."""
    timings_ms: dict[str, float] = field(default_factory=dict, compare=False)
    """Milliseconds each pipeline stage took on this frame (not compared)."""

    def __post_init__(self) -> None:
        n = len(self.boxes)
        for name, (tail, dtype) in _COLUMNS.items():
            arr = getattr(self, name)
            shape = (n, *tail)
            if not isinstance(arr, np.ndarray) or arr.shape != shape or arr.dtype != dtype:
                raise ValidationError(name, describe(arr), f"shape {shape} and dtype {np.dtype(dtype)}")
            object.__setattr__(self, name, _ro(arr))
        for name in ("class_names", "states"):
            vals = tuple(getattr(self, name))
            if len(vals) != n or not all(isinstance(v, str) for v in vals):
                raise ValidationError(name, f"{len(vals)} values", f"{n} strings")
            object.__setattr__(self, name, vals)
        bad = [v for v in self.states if v not in MotionState.__members__.values()]
        if bad:
            raise ValidationError("states", repr(bad[0]), f"one of {[m.value for m in MotionState]}")
        if not isinstance(self.source, str) or not self.source:
            raise ValidationError("source", describe(self.source), "a non-empty string")

    def __len__(self) -> int:
        return len(self.boxes)

    @classmethod
    def empty(cls, *, source: str, sequence: int, stamp_ns: int) -> Detections:
        columns: dict[str, Any] = {name: np.zeros((0, *tail), dtype)
                                   for name, (tail, dtype) in _COLUMNS.items()}
        return cls(source=source, sequence=sequence, stamp_ns=stamp_ns, class_names=(), states=(),
                   **columns)

    def select(self, mask_or_indices: NDArray[np.bool_] | NDArray[np.integer[Any]] | Sequence[int]
               ) -> Detections:
        """A new Detections with the objects chosen by ``mask_or_indices``: a boolean mask of
        length n, or integer indices in ``-n..n-1`` (in the order given).  Every per-object
        column is selected; the per-frame fields are kept."""
        n = len(self)
        accepted = f"a boolean mask of shape ({n},) or a 1-D array or sequence of integers in [{-n}, {n})"
        got = describe(mask_or_indices)
        try:
            sel = np.asarray(mask_or_indices)
        except (TypeError, ValueError):
            raise ValidationError("mask_or_indices", got, accepted) from None
        if sel.shape == (0,) and not isinstance(mask_or_indices, np.ndarray):
            sel = sel.astype(np.intp)  # an empty sequence (float64 to numpy) selects nothing
        if sel.ndim != 1:
            raise ValidationError("mask_or_indices", got, accepted)
        if sel.dtype == np.bool_:
            if sel.shape != (n,):
                raise ValidationError("mask_or_indices", got, accepted)
            index = np.flatnonzero(sel)
        elif np.issubdtype(sel.dtype, np.integer):
            outside = sel[(sel < -n) | (sel >= n)]
            if outside.size:
                raise ValidationError("mask_or_indices", f"index {int(outside[0])}", accepted)
            index = sel.astype(np.intp)
        else:
            raise ValidationError("mask_or_indices", got, accepted)
        columns: dict[str, Any] = {name: getattr(self, name)[index] for name in _COLUMNS}
        for name in ("class_names", "states"):
            values = getattr(self, name)
            columns[name] = tuple(values[i] for i in index)
        return Detections(source=self.source, sequence=self.sequence, stamp_ns=self.stamp_ns,
                          frame_id=self.frame_id, timings_ms=dict(self.timings_ms), **columns)

    def replace(self, **changes: Any) -> Detections:
        """A copy with some columns replaced (e.g. by the tracker)."""
        fields = {name: getattr(self, name) for name in self.__dataclass_fields__}
        fields.update(changes)
        return Detections(**fields)
