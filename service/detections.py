"""Detections of one frame: a column data model, n objects first.

Fields map one-to-one onto ROS 2 ``vision_msgs/Detection3D`` (``track_ids`` = id, class id,
score, 3D box centre and size in metres) plus distance, z-depth, 2D box, static/dynamic
state, speed and valid-depth fraction.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from segmentation.errors import ValidationError, describe

__all__ = ["Detections", "MotionState"]


class MotionState(StrEnum):
    """Whether an object moved (tracking decides; ``unknown`` before it has)."""

    UNKNOWN = "unknown"
    STATIC = "static"
    DYNAMIC = "dynamic"


def _ro(a: NDArray[Any]) -> NDArray[Any]:
    v = a.view()
    v.flags.writeable = False
    return v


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


@dataclass(frozen=True, slots=True)
class Detections:
    """n detections of one frame of ``source``.

    boxes (n, 4) int32 x, y, w, h pixels; class_ids (n,) int32, -1 = unknown; class_names
    (n strings, "unknown" below the confidence threshold); scores (n,) float32 class
    confidence; centers (n, 3) camera-frame metres (x right, y down, z forward; world frame
    when ``frame_id`` says so); sizes (n, 3) metres; distances (n,) ||center|| metres; depths
    (n,) z-depth metres; valid_depth (n,) fraction; track_ids (n,) int64; states (n strings,
    MotionState); speeds (n,) m/s; displacements (n,) metres from where the object settled.
    """

    source: str
    sequence: int
    stamp_ns: int
    boxes: NDArray[np.int32]
    class_ids: NDArray[np.int32]
    class_names: tuple[str, ...]
    scores: NDArray[np.float32]
    centers: NDArray[np.float64]
    sizes: NDArray[np.float64]
    distances: NDArray[np.float64]
    depths: NDArray[np.float64]
    valid_depth: NDArray[np.float32]
    track_ids: NDArray[np.int64]
    states: tuple[str, ...]
    speeds: NDArray[np.float64]
    displacements: NDArray[np.float64]
    frame_id: str = "camera"
    timings_ms: dict[str, float] = field(default_factory=dict, compare=False)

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
        z = np.zeros
        return cls(source, sequence, stamp_ns, z((0, 4), np.int32), z(0, np.int32), (),
                   z(0, np.float32), z((0, 3)), z((0, 3)), z(0), z(0), z(0, np.float32),
                   z(0, np.int64), (), z(0), z(0))

    def replace(self, **changes: Any) -> Detections:
        """A copy with some columns replaced (e.g. by the tracker)."""
        fields = {name: getattr(self, name) for name in self.__dataclass_fields__}
        fields.update(changes)
        return Detections(**fields)
