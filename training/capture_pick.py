"""Which region of a frame is the captured object, and whether its crop is new (no torch).

:func:`choose_region` picks one region per frame (:class:`Pick`); :class:`DuplicateFilter`
drops crops that look like one already kept (thumbnail, box and depth all nearly the same).
Both are settings of :class:`CaptureSettings`, the ``[capture]`` table of ``dataset capture``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError
from segmentation.measure import Measurements
from segmentation.plane import Plane
from segmentation.regions import Regions
from segmentation.segment import SegmentSettings

__all__ = ["CaptureSettings", "DuplicateFilter", "Pick", "choose_region", "support_plane"]


class Pick(StrEnum):
    """How the object's region is chosen in each frame."""

    NEAREST = "nearest"  # nearest region standing on the support surface (any, with none in view)
    LARGEST = "largest"  # largest region whose centre lies in the central window
    CENTER = "center"  # region whose centre is closest to the image centre


@dataclass(frozen=True, slots=True, kw_only=True)
class CaptureSettings:
    """How ``dataset capture`` finds, crops and thins out one object's regions."""

    pick: Pick = Pick.NEAREST
    """nearest suits an object on a table or held towards the camera; largest and center
    suit an object filling the middle of the view in front of a nearer clutter."""
    min_area_fraction: float = 0.004
    """Regions smaller than this share of the image (~35x35 px at 640x480) are specks or
    parts and never picked; lower captures smaller or farther objects, and more specks."""
    border_px: int = 2
    """Regions whose box comes within this many pixels of the image border are cut off by it
    and never picked (their crop shows part of the object); 0 keeps them."""
    min_height_m: float = 0.01
    """nearest: a region's 3D point must lie this far above the support surface; higher
    ignores flat marks on the table, and flat objects."""
    support_min_up: float = 0.5
    """A plane is the support surface when its normal's upward (-y camera) component is at
    least this (0.5: tilted by at most 60 degrees from the image's up); lower accepts a more
    rolled camera, and walls."""
    centre_window: float = 0.5
    """largest: the region's box centre must lie in the central window of this fraction of
    the image width and height; larger accepts objects off centre, and more background."""
    thumb_side: int = 16
    """Side of the grey thumbnails compared for near-duplicates; larger sees finer changes
    (and more noise)."""
    min_difference: float = 6.0
    """A crop whose thumbnail differs from a kept one's by less than this mean absolute grey
    level (0-255), with box and depth also nearly the same, is a near-duplicate and dropped;
    higher keeps fewer, more varied crops."""
    min_shift_fraction: float = 0.2
    """Box moves or size changes below this fraction of the box's larger side count as the
    same view; higher keeps fewer crops of an object moving across the table."""
    min_depth_change_m: float = 0.03
    """Depth changes below this count as the same view; higher keeps fewer crops of an object
    moved towards or away from the camera."""
    size: int = 0
    """Side the crops are resized to; 0 keeps each crop at its own side, exactly what the
    service classifies (any size trains); a side saves disk at one more resampling."""
    segment: SegmentSettings = field(default_factory=SegmentSettings)
    """Segmentation settings (the rgbd preset by default), as the service's [pipeline.segment]."""

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "pick", Pick(self.pick))
        except ValueError as err:
            raise ValidationError("capture.pick", repr(self.pick),
                                  "one of " + ", ".join(p.value for p in Pick)) from err
        for name, lo, hi in (("min_area_fraction", 0.0, 1.0), ("support_min_up", 0.0, 1.0),
                             ("centre_window", 0.01, 1.0), ("min_shift_fraction", 0.0, 10.0),
                             ("min_difference", 0.0, 255.0), ("min_height_m", 0.0, 1.0),
                             ("min_depth_change_m", 0.0, 100.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValidationError(f"capture.{name}", repr(v), f"a number from {lo} to {hi}")
        for name, lo, hi in (("border_px", 0, 1000), ("thumb_side", 4, 256), ("size", 0, 1024)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValidationError(f"capture.{name}", repr(v), f"an integer from {lo} to {hi}")
        if 0 < self.size < 16:
            raise ValidationError("capture.size", repr(self.size), "0 (own side) or 16 to 1024")


def support_plane(plane: Plane | None, settings: CaptureSettings) -> Plane | None:
    """``plane`` when it faces up enough to be what the object stands on, else None."""
    if plane is None or -plane.normal[1] < settings.support_min_up:
        return None
    return plane


def _eligible(regions: Regions, settings: CaptureSettings) -> NDArray[np.bool_]:
    h, w = regions.shape
    b = regions.boxes.astype(np.int64)
    ok = regions.areas >= settings.min_area_fraction * h * w
    m = settings.border_px
    if m:
        ok &= (b[:, 0] >= m) & (b[:, 1] >= m) & (w - b[:, 0] - b[:, 2] >= m) \
            & (h - b[:, 1] - b[:, 3] >= m)
    return np.asarray(ok, bool)


def choose_region(regions: Regions, measurements: Measurements, plane: Plane | None, *,
                  settings: CaptureSettings) -> tuple[int | None, str]:
    """The index of the object's region (``settings.pick``), or None and why not.

    ``plane`` is the support surface (see :func:`support_plane`) or None.
    """
    if len(regions) == 0:
        return None, "no region"
    ok = _eligible(regions, settings)
    if not ok.any():
        return None, "no region large enough inside the view"
    h, w = regions.shape
    b = regions.boxes.astype(np.float64)
    dx = (b[:, 0] + b[:, 2] / 2.0 - w / 2.0) / (w / 2.0)  # -1..1 across the image
    dy = (b[:, 1] + b[:, 3] / 2.0 - h / 2.0) / (h / 2.0)
    if settings.pick is Pick.NEAREST:
        dist = np.asarray(measurements.distance_m, np.float64)
        ok &= np.isfinite(dist)
        if plane is not None:
            height = plane.signed_distance(np.nan_to_num(measurements.xyz_m))
            ok &= height >= settings.min_height_m
        if not ok.any():
            return None, ("no region with depth above the support" if plane is not None
                          else "no region with depth")
        return int(np.argmin(np.where(ok, dist, np.inf))), ""
    if settings.pick is Pick.LARGEST:
        ok &= (np.abs(dx) <= settings.centre_window) & (np.abs(dy) <= settings.centre_window)
        if not ok.any():
            return None, "no region near the image centre"
        return int(np.argmax(np.where(ok, regions.areas, -1))), ""
    return int(np.argmin(np.where(ok, np.hypot(dx, dy), np.inf))), ""


def thumbnail(crop: NDArray[np.uint8], side: int) -> NDArray[np.float32]:
    """The crop as a ``side`` x ``side`` grey thumbnail, flattened, float32 0-255."""
    grey = cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY) if crop.ndim == 3 else crop
    small = cv2.resize(grey, (side, side), interpolation=cv2.INTER_AREA)
    return np.asarray(small, np.float32).ravel()


class DuplicateFilter:
    """Remembers the kept crops; a crop close to any of them in look, box and depth is a
    near-duplicate."""

    def __init__(self, settings: CaptureSettings) -> None:
        self.settings = settings
        self._thumbs: list[NDArray[np.float32]] = []
        self._boxes: list[tuple[int, int, int, int]] = []
        self._depths: list[float] = []

    def __len__(self) -> int:
        return len(self._thumbs)

    def is_duplicate(self, crop: NDArray[np.uint8], box: tuple[int, int, int, int],
                     depth_m: float) -> bool:
        """Whether ``crop`` (with its region's box and depth) repeats a kept one."""
        if not self._thumbs:
            return False
        s = self.settings
        t = thumbnail(crop, s.thumb_side)
        diff = np.abs(np.stack(self._thumbs) - t).mean(axis=1)
        kept = np.asarray(self._boxes, np.float64)
        scale = max(box[2], box[3], 1)
        shift = np.abs(kept - np.asarray(box, np.float64)).max(axis=1) / scale
        d = np.asarray(self._depths, np.float64)
        dd = np.abs(d - depth_m)
        dd[np.isnan(d) & math.isnan(depth_m)] = 0.0  # no depth then and now: no change
        same = (diff < s.min_difference) & (shift < s.min_shift_fraction) \
            & (dd < s.min_depth_change_m)  # NaN (depth only now or only then) is a change
        return bool(same.any())

    def add(self, crop: NDArray[np.uint8], box: tuple[int, int, int, int], depth_m: float) -> None:
        """Remember a kept crop."""
        self._thumbs.append(thumbnail(crop, self.settings.thumb_side))
        self._boxes.append(box)
        self._depths.append(depth_m)
