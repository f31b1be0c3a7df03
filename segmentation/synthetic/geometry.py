"""Camera poses, pixel rays and vectorised ray intersections with the scene's shapes.

World frame: the table top is the plane z = 0, z up.  Camera frame: OpenCV (x right,
y down, z forward).  Rays are ``origin + t * direction`` with the direction's camera-frame
z equal to 1, so for camera rays the parameter ``t`` *is* the z-depth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.frame import Intrinsics

__all__ = [
    "Hit",
    "Shape",
    "ShapeKind",
    "camera_intrinsics",
    "camera_pose",
    "footprint_polygon",
    "intersect",
    "pixel_rays",
    "polygon_distance",
    "polygons_overlap",
]

F64 = NDArray[np.float64]
EPS_T = 1e-6
"""Hits nearer than this along a ray are ignored (self-intersection guard)."""
TINY = 1e-12
"""Stands in for zero direction components in slab divisions."""
FOOTPRINT_SEGMENTS = 24
"""Polygon sides approximating round footprints."""
_ANGLES = np.linspace(0.0, 2.0 * math.pi, FOOTPRINT_SEGMENTS, endpoint=False)
# circumscribes the unit circle, so scaled copies contain the true elliptic footprint
_UNIT_POLYGON = np.stack([np.cos(_ANGLES), np.sin(_ANGLES)], axis=1) / math.cos(
    math.pi / FOOTPRINT_SEGMENTS)


class ShapeKind(StrEnum):
    """The primitive a scene object is ray-cast as."""

    ELLIPSOID = "ellipsoid"  # fruits: semi-axes (a, b, c), resting on the table
    BOX = "box"  # half extents (hx, hy, hz), standing on the table
    CYLINDER = "cylinder"  # vertical can: (radius, radius, half height)


@dataclass(frozen=True, slots=True)
class Shape:
    """A primitive resting on the table: ``half`` are half extents along its local axes.

    The local frame is the world frame yawed by ``yaw`` about z, centred at ``center``
    (world, metres); the object's lowest point touches z = 0.
    """

    kind: ShapeKind
    half: tuple[float, float, float]
    center: tuple[float, float, float]
    yaw: float

    def moved(self, x: float, y: float) -> Shape:
        """The same shape with its centre at table position (x, y)."""
        return Shape(self.kind, self.half, (x, y, self.center[2]), self.yaw)

    @property
    def circumradius_xy(self) -> float:
        """Radius of a vertical cylinder around the centre containing the footprint."""
        hx, hy, _ = self.half
        return math.hypot(hx, hy) if self.kind is ShapeKind.BOX else max(hx, hy)

    def corners(self) -> F64:
        """(8, 3) world corners of a local box containing everything drawn for the shape.

        For an ellipsoid (the proxy of a fruit drawn as a camera-facing relief, see
        ``sprite``) the box is widened to max(half) horizontally, which holds the relief
        for any viewing direction.
        """
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                         dtype=np.float64)
        half = self.half
        if self.kind is ShapeKind.ELLIPSOID:
            r = max(half)
            half = (r, r, half[2])
        local = signs * np.asarray(half)
        return np.asarray(local @ _rot_z(self.yaw).T + np.asarray(self.center), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class Hit:
    """Intersections of n rays: ``t`` (inf = miss), world ``normal`` and object-local ``local``."""

    t: F64
    normal: F64
    local: F64


def _rot_z(angle: float) -> F64:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def camera_intrinsics(width: int, height: int, focal_px: float) -> Intrinsics:
    """A centred pinhole camera with fx = fy = ``focal_px``."""
    return Intrinsics(focal_px, focal_px, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


def camera_pose(*, height_m: float, tilt_rad: float, roll_rad: float, yaw_rad: float,
                position_xy: tuple[float, float] = (0.0, 0.0)) -> F64:
    """Camera-to-world 4x4: at ``height_m`` above the table, looking along +y (yawed), tilted down."""
    st, ct = math.sin(tilt_rad), math.cos(tilt_rad)
    right, down, forward = (1.0, 0.0, 0.0), (0.0, -st, -ct), (0.0, ct, -st)
    base = np.array([right, down, forward], dtype=np.float64).T  # columns: camera axes in world
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    roll = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    pose = np.eye(4)
    pose[:3, :3] = _rot_z(yaw_rad) @ base @ roll
    pose[:3, 3] = (position_xy[0], position_xy[1], height_m)
    return pose


def pixel_rays(intr: Intrinsics) -> F64:
    """(H, W, 3) camera-frame ray directions with z = 1 through every pixel centre."""
    u = (np.arange(intr.width, dtype=np.float64) - intr.cx) / intr.fx
    v = (np.arange(intr.height, dtype=np.float64) - intr.cy) / intr.fy
    rays = np.empty((intr.height, intr.width, 3), dtype=np.float64)
    rays[:, :, 0] = u[None, :]
    rays[:, :, 1] = v[:, None]
    rays[:, :, 2] = 1.0
    return rays


def _to_local(shape: Shape, origin: F64, dirs: F64) -> tuple[F64, F64, F64]:
    rot = _rot_z(shape.yaw)
    o = (origin - np.asarray(shape.center)) @ rot  # world -> local: R^T (p - c)
    d = dirs @ rot
    return o, d, rot


def _ellipsoid(shape: Shape, origin: F64, dirs: F64) -> Hit:
    o, d, rot = _to_local(shape, origin, dirs)
    inv = 1.0 / np.asarray(shape.half)
    os_, ds = o * inv, d * inv
    a = (ds * ds).sum(axis=1)
    b = (os_ * ds).sum(axis=1)
    c = (os_ * os_).sum(axis=-1) - 1.0
    disc = b * b - a * c
    ok = disc >= 0.0
    sq = np.sqrt(np.where(ok, disc, 0.0))
    t0, t1 = (-b - sq) / a, (-b + sq) / a
    t = np.where(t0 > EPS_T, t0, np.where(t1 > EPS_T, t1, np.inf))
    t = np.where(ok, t, np.inf)
    tf = np.where(np.isfinite(t), t, 0.0)
    local = o + tf[:, None] * d
    grad = local * inv * inv
    normal = grad @ rot.T
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), TINY)
    return Hit(t, normal, local)


def _box(shape: Shape, origin: F64, dirs: F64) -> Hit:
    o, d, rot = _to_local(shape, origin, dirs)
    half = np.asarray(shape.half)
    d_safe = np.where(np.abs(d) < TINY, TINY, d)
    ob = np.broadcast_to(o, d.shape)
    t1, t2 = (-half - ob) / d_safe, (half - ob) / d_safe
    lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
    axis = np.argmax(lo, axis=1)
    t_near, t_far = lo.max(axis=1), hi.min(axis=1)
    ok = (t_far >= t_near) & (t_near > EPS_T)
    t = np.where(ok, t_near, np.inf)
    tf = np.where(ok, t_near, 0.0)
    local = ob + tf[:, None] * d
    n_local = np.zeros_like(d)
    rows = np.arange(d.shape[0])
    n_local[rows, axis] = -np.sign(d_safe[rows, axis])
    return Hit(t, n_local @ rot.T, local)


def _cylinder(shape: Shape, origin: F64, dirs: F64) -> Hit:
    o, d, rot = _to_local(shape, origin, dirs)
    r, _, hz = shape.half
    ob = np.broadcast_to(o, d.shape)
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = ob[:, 0] * d[:, 0] + ob[:, 1] * d[:, 1]
    c = ob[:, 0] ** 2 + ob[:, 1] ** 2 - r * r
    disc = b * b - a * c
    ok = (disc >= 0.0) & (a > TINY)
    a_safe = np.where(ok, a, 1.0)
    sq = np.sqrt(np.where(ok, disc, 0.0))
    t_side = np.full(d.shape[0], np.inf)
    for root in ((-b - sq) / a_safe, (-b + sq) / a_safe):
        z = ob[:, 2] + root * d[:, 2]
        good = ok & (root > EPS_T) & (np.abs(z) <= hz) & (root < t_side)
        t_side = np.where(good, root, t_side)
    t_cap = np.full(d.shape[0], np.inf)
    cap_sign = np.zeros(d.shape[0])
    dz = np.where(np.abs(d[:, 2]) < TINY, TINY, d[:, 2])
    for sign in (1.0, -1.0):
        root = (sign * hz - ob[:, 2]) / dz
        x, y = ob[:, 0] + root * d[:, 0], ob[:, 1] + root * d[:, 1]
        good = (root > EPS_T) & (x * x + y * y <= r * r) & (root < t_cap)
        t_cap = np.where(good, root, t_cap)
        cap_sign = np.where(good, sign, cap_sign)
    use_cap = t_cap < t_side
    t = np.where(use_cap, t_cap, t_side)
    tf = np.where(np.isfinite(t), t, 0.0)
    local = ob + tf[:, None] * d
    n_local = np.zeros_like(d)
    n_local[:, 0] = np.where(use_cap, 0.0, local[:, 0] / r)
    n_local[:, 1] = np.where(use_cap, 0.0, local[:, 1] / r)
    n_local[:, 2] = np.where(use_cap, cap_sign, 0.0)
    return Hit(t, n_local @ rot.T, local)


def intersect(shape: Shape, origin: F64, dirs: F64) -> Hit:
    """First intersections of rays ``origin`` (3,) or (n, 3) + t * ``dirs`` (n, 3) with ``shape``."""
    if shape.kind is ShapeKind.ELLIPSOID:
        return _ellipsoid(shape, origin, dirs)
    if shape.kind is ShapeKind.BOX:
        return _box(shape, origin, dirs)
    return _cylinder(shape, origin, dirs)


def footprint_polygon(shape: Shape) -> F64:
    """(k, 2) convex polygon (counter-clockwise, world xy) of the shape's footprint."""
    hx, hy, _ = shape.half
    if shape.kind is ShapeKind.BOX:
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    else:
        local = _UNIT_POLYGON * np.array([hx, hy])
    c, s = math.cos(shape.yaw), math.sin(shape.yaw)
    rot = np.array([[c, -s], [s, c]])
    return np.asarray(local @ rot.T + np.asarray(shape.center[:2]), dtype=np.float64)


def _point_segment_distance(points: F64, poly: F64) -> float:
    a = poly
    b = np.roll(poly, -1, axis=0)
    ab = b - a
    ap = points[:, None, :] - a[None, :, :]
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), TINY)
    s = np.clip(np.einsum("pij,ij->pi", ap, ab) / denom, 0.0, 1.0)
    closest = a[None, :, :] + s[:, :, None] * ab[None, :, :]
    return float(np.sqrt(((points[:, None, :] - closest) ** 2).sum(axis=2)).min())


def polygons_overlap(a: F64, b: F64) -> bool:
    """Whether two convex polygons share area."""
    area, _ = cv2.intersectConvexConvex(a.astype(np.float32), b.astype(np.float32))
    return bool(area > 0.0)


def polygon_distance(a: F64, b: F64) -> float:
    """Least distance between two convex polygons (0 when they overlap)."""
    if polygons_overlap(a, b):
        return 0.0
    return min(_point_segment_distance(a, b), _point_segment_distance(b, a))
