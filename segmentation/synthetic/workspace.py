"""Where objects may stand: the table rectangle, the camera's view and the other objects."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.frame import Intrinsics
from segmentation.synthetic.config import SceneConfig
from segmentation.synthetic.geometry import Shape, footprint_polygon, polygon_distance
from segmentation.synthetic.textures import SurfaceStyle

__all__ = ["MIN_CAMERA_Z_M", "TableSpec", "Workspace"]

F64 = NDArray[np.float64]
MIN_CAMERA_Z_M = 0.05
"""Object corners nearer the camera plane than this count as out of view."""


@dataclass(frozen=True, slots=True)
class TableSpec:
    """The table rectangle (world xy), floor height and optional back wall (plane y = wall_y)."""

    x_range: tuple[float, float]
    y_range: tuple[float, float]
    floor_z: float
    wall_y: float | None
    table_style: SurfaceStyle
    floor_style: SurfaceStyle
    wall_style: SurfaceStyle


@dataclass(frozen=True, slots=True)
class Workspace:
    """Where object footprints may be: on the table, in view, in range, apart."""

    intrinsics: Intrinsics
    pose: F64
    table: TableSpec
    config: SceneConfig

    @property
    def camera_position(self) -> F64:
        return np.asarray(self.pose[:3, 3])

    def project_box(self, shape: Shape) -> tuple[float, float, float, float] | None:
        """Pixel bounds (x0, y0, x1, y1) of the shape's corners, None if behind the camera."""
        cam = (shape.corners() - self.pose[:3, 3]) @ self.pose[:3, :3]
        if (cam[:, 2] < MIN_CAMERA_Z_M).any():
            return None
        uv = self.intrinsics.project(cam)
        return (float(uv[:, 0].min()), float(uv[:, 1].min()),
                float(uv[:, 0].max()), float(uv[:, 1].max()))

    def fits(self, shape: Shape) -> bool:
        """On the table (with margin), in distance range and fully inside the image margin."""
        cfg, table = self.config, self.table
        poly = footprint_polygon(shape)
        m = cfg.table_margin_m
        if poly[:, 0].min() < table.x_range[0] + m or poly[:, 0].max() > table.x_range[1] - m \
                or poly[:, 1].min() < table.y_range[0] + m \
                or poly[:, 1].max() > table.y_range[1] - m:
            return False
        dist = float(np.linalg.norm(np.asarray(shape.center) - self.camera_position))
        if not cfg.distance_range[0] <= dist <= cfg.distance_range[1]:
            return False
        box = self.project_box(shape)
        if box is None:
            return False
        px = cfg.image_margin_px
        return box[0] >= px and box[1] >= px and box[2] <= self.intrinsics.width - 1 - px \
            and box[3] <= self.intrinsics.height - 1 - px

    def clear_of(self, shape: Shape, others: list[Shape], gap: float) -> bool:
        """Footprint at least ``gap`` from every footprint in ``others`` (0 = no overlap)."""
        poly = None
        for other in others:
            reach = shape.circumradius_xy + other.circumradius_xy + gap
            if math.dist(shape.center[:2], other.center[:2]) >= reach:
                continue
            poly = footprint_polygon(shape) if poly is None else poly
            d = polygon_distance(poly, footprint_polygon(other))
            if d < gap or d <= 0.0:  # d is 0 only for overlapping footprints
                return False
        return True

    def _hull(self, shape: Shape) -> NDArray[np.float32] | None:
        cam = (shape.corners() - self.pose[:3, 3]) @ self.pose[:3, :3]
        if (cam[:, 2] < MIN_CAMERA_Z_M).any():
            return None
        uv = self.intrinsics.project(cam).astype(np.float32)
        return np.asarray(cv2.convexHull(uv), dtype=np.float32).reshape(-1, 2)

    def occlusion_ok(self, shape: Shape, others: list[Shape]) -> bool:
        """The farther of each pair keeps all but ``max_occlusion`` of its projected hull.

        Hulls of the projected bounding corners: exact for boxes, generous for round shapes.
        """
        hull = self._hull(shape)
        if hull is None:
            return False
        area = float(cv2.contourArea(hull))
        dist = float(np.linalg.norm(np.asarray(shape.center) - self.camera_position))
        for other in others:
            other_hull = self._hull(other)
            if other_hull is None:
                continue
            overlap, _ = cv2.intersectConvexConvex(hull, other_hull)
            if overlap <= 0.0:
                continue
            other_dist = float(np.linalg.norm(np.asarray(other.center) - self.camera_position))
            farther = area if dist > other_dist else float(cv2.contourArea(other_hull))
            if overlap > self.config.max_occlusion * farther:
                return False
        return True
