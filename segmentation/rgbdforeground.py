"""The ``rgbd`` preset's depth foreground (:mod:`segmentation.rgbd`, steps 1-2): the objects on
the supports in view, the points before a wall, or, with no plane in view, the depth
components minus the large background surfaces; and the wall decision reused across frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from segmentation.depthmaps import fallback_foreground, step_threshold
from segmentation.frame import Frame, Intrinsics
from segmentation.objects3d import objects_on_supports
from segmentation.plane import Plane, find_backdrop, height_map, plane_tolerance
from segmentation.rgbdsettings import RgbdSettings
from segmentation.supports import (
    find_supports,
    horizontal_mask,
    organized_points,
    pixel_area,
    reuse_supports,
    up_from_pose,
)

__all__ = ["Backdrop", "Foreground", "depth_foreground"]

_SPECK_DIVISOR = 4  # 3D components under a quarter of the smallest object area are specks


@dataclass(frozen=True, slots=True)
class Backdrop:
    """The wall decision of a frame: the wall behind the table (None: there is none) and the
    frames since it was searched for (0: searched on this frame)."""

    wall: Plane | None
    age: int = 0
    supports: tuple[tuple[float, Plane], ...] | None = None
    """The further supports searched with it (level above the dominant plane, own plane),
    reused with it; None: not searched."""


@dataclass(frozen=True, slots=True)
class Foreground:
    """What depth says on the grid: the object foreground and the support pixels; with a
    support plane, each pixel's height above its own support and the object groups and 3D
    components of the object pixels (None without one)."""

    above: NDArray[np.bool_]
    support: NDArray[np.bool_]
    height: NDArray[np.float32] | None = None
    groups: NDArray[np.int32] | None = None
    parts: NDArray[np.int32] | None = None
    backdrop: Backdrop | None = None


def depth_foreground(frame: Frame, z: NDArray[np.float32], intr: Intrinsics,
                     valid: NDArray[np.bool_], plane: Plane | None, edges: NDArray[np.bool_],
                     min_area: int, prior_backdrop: Backdrop | None, s: RgbdSettings,
                     debug: dict[str, Any] | None) -> Foreground:
    """The foreground: objects on the supports in view (a support plane), points before a
    wall (a backdrop plane), or depth components minus large surfaces (no plane)."""
    if plane is None:
        above = fallback_foreground(valid, edges, s)
        return Foreground(above, valid & ~above)
    height = height_map(z, intr, plane)
    tol = plane_tolerance(z, s.plane)
    with np.errstate(invalid="ignore"):
        support = valid & (np.abs(height) < tol)
    if not _is_support(plane, up_from_pose(frame.pose), s):  # a backdrop (wall): objects
        with np.errstate(invalid="ignore"):  # stand before it, not on it
            return Foreground(valid & (height > np.float32(s.min_height_m) + tol), support)
    with np.errstate(invalid="ignore"):
        above = valid & (height > np.float32(s.min_height_m) + tol) & (height < s.max_height_m)
    walls = _backdrop(z, intr, above, plane, prior_backdrop, s)  # a wall behind the table
    on_wall = np.zeros(z.shape, bool)
    if walls.wall is not None:
        with np.errstate(invalid="ignore"):
            on_wall = valid & (np.abs(height_map(z, intr, walls.wall)) < tol)
    jump = step_threshold(z, s)
    if walls.age > 0 and prior_backdrop is not None and prior_backdrop.supports is not None:
        supports = reuse_supports(z, valid, intr, plane, height, prior_backdrop.supports,
                                 settings=s.supports, plane_settings=s.plane)  # a still camera
    else:
        supports = find_supports(z, valid, intr, plane, height, settings=s.supports,
                                plane_settings=s.plane, jump=jump)
    backdrop = Backdrop(walls.wall, walls.age,
                       tuple((x.level, x.plane) for x in supports[1:] if x.plane is not None))
    horizontal = None  # the faces things rest on (a cabinet's top, a lid)
    if s.objects.resting.min_level_m > 0:
        horizontal = horizontal_mask(z, valid, intr, np.asarray(plane.normal, np.float64),
                                     window=s.supports.normal_window_px,
                                     max_deg=s.supports.horizontal_max_deg, jump=jump)
    objs = objects_on_supports(lambda: organized_points(z, intr), np.asarray(plane.normal), height, valid,
                              edges, on_wall, supports, tol, settings=s.objects, horizontal=horizontal,
                              pixel_area=pixel_area(z, intr),
                              min_height_m=s.min_height_m, max_height_m=s.max_height_m,
                              max_base_height_m=s.max_base_height_m,
                              min_component_px=max(1, min_area // _SPECK_DIVISOR))
    if debug is not None:
        debug.update(supports=supports, verdict=objs.verdict, groups=objs.components)
    for sup in supports[1:]:
        support = support | sup.mask
    return Foreground(objs.foreground, support, objs.own_height, objs.components, objs.parts,
                      backdrop)


def _is_support(plane: Plane, up: NDArray[np.float64] | None, s: RgbdSettings) -> bool:
    """Whether objects stand on ``plane`` (a table, a floor) rather than before it (a wall):
    its normal is gravity's 'up' (from the frame's pose) within ``pose_up_max_deg``, or,
    without a pose, points up the image."""
    n = np.asarray(plane.normal, np.float64)
    if up is not None:
        return float(n @ up) >= math.cos(math.radians(s.pose_up_max_deg))
    return -float(n[1]) >= s.support_min_up


def _backdrop(z: NDArray[np.float32], intr: Intrinsics, above: NDArray[np.bool_], plane: Plane,
              prior: Backdrop | None, s: RgbdSettings) -> Backdrop:
    """The wall behind the table: the previous frame's decision while the camera holds still
    (the support plane was reused) and it is younger than ``backdrop_reuse_frames``, else a
    new search."""
    if plane.reused and prior is not None and prior.age < s.backdrop_reuse_frames:
        return Backdrop(prior.wall, prior.age + 1)
    wall = find_backdrop(z, intr, above, plane, settings=s.plane, min_points=s.backdrop_min_points,
                         min_extent_m=s.backdrop_min_extent_m, max_cos=s.backdrop_max_cos,
                         min_coverage=s.backdrop_min_coverage)
    return Backdrop(wall)
