"""Ground truth of one synthetic frame: a column data model, visible objects first axis.

Object ``k`` (0-based) of a frame is the set of pixels where ``labels == k + 1``; only
objects with at least one visible pixel are listed, in ascending ``ids``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from segmentation.core.arrays import read_only_view
from segmentation.core.errors import ValidationError, describe

__all__ = ["GroundTruth"]

F64 = NDArray[np.float64]
_COLUMNS_2D = ("surface_xyz", "center_xyz", "center_world", "velocity_world", "size_m")
_COLUMNS_1D = ("ids", "surface_distance", "moving", "areas", "visible_fraction", "touching",
               "dark_fraction")


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """Truth of one frame for n visible objects.

    ids: (n,) int64 object id, stable over the sequence (1-based).
    classes: fruit class folder name (e.g. "apple_red_1"), "box" or "can".
    labels: (H, W) int32 visible pixels, 0 = background, k = object k - 1 of these arrays.
    surface_xyz: (n, 3) camera-frame metres: median NOISELESS depth over the object's visible
        pixels, deprojected at the mean (u, v) of those pixels (what measurement estimates).
    surface_distance: (n,) ||surface_xyz||.
    center_xyz: (n, 3) true 3-D centre of the object in the camera frame.
    center_world: (n, 3) the same in the world (table) frame, table top at z = 0.
    moving: (n,) whether the object moves at any time in this sequence.
    velocity_world: (n, 3) m/s; exactly (center_world[next frame] - center_world) * fps.
    size_m: (n, 3) full extents of the object along its own axes (x, y, z up).
    areas: (n,) visible pixel counts; visible_fraction: (n,) visible / unoccluded pixels.
    touching: (n,) footprint within 3 mm of another object's in this frame.
    dark_fraction: (n,) share of the visible pixels on dark (IR-absorbing) surfaces, where the
        depth sensor drops ``dark_hole_fraction`` of the readings (dark boxes, dark stripes).
    camera_pose: (4, 4) camera-to-world.
    frame_index, timestamp_ns: position in the sequence; dropped: a missed-frame flag for
        tracker tests (the frame is still rendered).
    """

    ids: NDArray[np.int64]
    classes: tuple[str, ...]
    labels: NDArray[np.int32]
    surface_xyz: F64
    surface_distance: F64
    center_xyz: F64
    center_world: F64
    moving: NDArray[np.bool_]
    velocity_world: F64
    camera_pose: F64
    size_m: F64
    areas: NDArray[np.int64]
    visible_fraction: F64
    touching: NDArray[np.bool_]
    dark_fraction: F64
    frame_index: int = 0
    timestamp_ns: int = 0
    dropped: bool = False

    def __post_init__(self) -> None:
        n = int(np.asarray(self.ids).shape[0]) if np.ndim(self.ids) == 1 else -1
        if n < 0:
            raise ValidationError("ids", describe(self.ids), "an (n,) int64 array")
        if len(self.classes) != n:
            raise ValidationError("classes", f"{len(self.classes)} names", f"{n} (one per id)")
        for name in _COLUMNS_2D:
            arr = np.asarray(getattr(self, name))
            if arr.shape != (n, 3):
                raise ValidationError(name, describe(arr), f"an ({n}, 3) array")
        for name in _COLUMNS_1D:
            arr = np.asarray(getattr(self, name))
            if arr.shape != (n,):
                raise ValidationError(name, describe(arr), f"an ({n},) array")
        labels = np.asarray(self.labels)
        if labels.ndim != 2 or labels.dtype != np.int32:
            raise ValidationError("labels", describe(labels), "an (H, W) int32 image")
        if labels.size and int(labels.max()) > n:
            raise ValidationError("labels", f"max label {int(labels.max())}", f"labels <= {n}")
        if np.asarray(self.camera_pose).shape != (4, 4):
            raise ValidationError("camera_pose", describe(self.camera_pose), "a 4x4 matrix")
        for name in (*_COLUMNS_2D, *_COLUMNS_1D, "labels", "camera_pose"):
            object.__setattr__(self, name, read_only_view(np.asarray(getattr(self, name))))

    @property
    def n(self) -> int:
        """Number of visible objects."""
        return int(self.ids.shape[0])

    def to_json_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of everything but the label image."""
        return {
            "frame_index": self.frame_index,
            "timestamp_ns": self.timestamp_ns,
            "dropped": self.dropped,
            "camera_pose": self.camera_pose.tolist(),
            "image_size": [int(self.labels.shape[1]), int(self.labels.shape[0])],
            "objects": [
                {
                    "id": int(self.ids[k]),
                    "class": self.classes[k],
                    "surface_xyz": self.surface_xyz[k].tolist(),
                    "surface_distance": float(self.surface_distance[k]),
                    "center_xyz": self.center_xyz[k].tolist(),
                    "center_world": self.center_world[k].tolist(),
                    "moving": bool(self.moving[k]),
                    "velocity_world": self.velocity_world[k].tolist(),
                    "size_m": self.size_m[k].tolist(),
                    "area": int(self.areas[k]),
                    "visible_fraction": float(self.visible_fraction[k]),
                    "touching": bool(self.touching[k]),
                    "dark_fraction": float(self.dark_fraction[k]),
                }
                for k in range(self.n)
            ],
        }
