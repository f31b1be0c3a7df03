"""Random scene layouts: camera, table, light and objects placed on the table in view.

Objects never overlap; a configurable fraction is pushed into contact with another object
(footprints touching); the rest keep ``min_gap_m`` of clearance.  Every object is fully in
the image, on the table and within ``distance_range`` of the camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ConfigError
from segmentation.synthetic.config import SceneConfig
from segmentation.synthetic.geometry import (
    Shape,
    ShapeKind,
    camera_intrinsics,
    camera_pose,
    footprint_polygon,
    polygons_overlap,
)
from segmentation.synthetic.photos import Photo, photos_by_class
from segmentation.synthetic.textures import (
    FLOOR_COLORS,
    TABLE_COLORS,
    WALL_COLORS,
    Appearance,
    NoiseTexture,
    sample_appearance,
    sample_surface_style,
)
from segmentation.synthetic.workspace import TableSpec, Workspace

__all__ = ["LightSpec", "ObjectKind", "ObjectSpec", "SceneSpec", "sample_scene"]

F64 = NDArray[np.float64]
PLACEMENT_TRIES = 150
"""Random positions tried per object before it is dropped."""
LAYOUT_TRIES = 20
"""Whole layouts (new camera) tried before giving up on reaching the minimum object count."""
TOUCH_GAP_M = 0.001
"""Largest footprint gap (m) of objects placed in contact."""
TOUCH_TOLERANCE_M = 0.003
"""Footprints closer than this count as touching in the truth."""
BISECTION_STEPS = 16
"""Bisection steps finding the contact distance (precision ~ size / 2**steps)."""
FLUSH_BOX_PROBABILITY = 0.7
"""Probability a box touching a box is aligned flush with it (side by side)."""
TABLE_NEAR_EDGE_RANGE = (0.2, 0.5)
TABLE_FAR_EDGE_RANGE = (1.5, 2.5)
TABLE_HALF_WIDTH_RANGE = (0.8, 1.3)
ENDLESS_TABLE_M = 30.0
"""Half size of a table whose edges are out of sensor range."""
TABLE_HEIGHT_RANGE = (0.70, 0.78)
"""Table top above the floor (m)."""
WALL_GAP_RANGE = (0.1, 0.8)
"""Wall distance behind a visible far table edge (m)."""
WALL_DISTANCE_RANGE = (1.8, 3.0)
"""Wall distance when the table runs up to it (m)."""


class ObjectKind(StrEnum):
    """Object families; fruits take their class from the photo folder."""

    FRUIT = "fruit"
    BOX = "box"
    CAN = "can"


@dataclass(frozen=True, slots=True)
class ObjectSpec:
    """One object of a scene: its shape at frame 0, look and motion."""

    id: int
    kind: ObjectKind
    label: str
    shape: Shape
    photo: int
    appearance: Appearance | None
    moving: bool = False
    speed: float = 0.0
    heading: float = 0.0
    turn_rate: float = 0.0


@dataclass(frozen=True, slots=True)
class LightSpec:
    """Directional light (unit vector towards it), ambient share and lighting drift."""

    direction: tuple[float, float, float]
    ambient: float
    exposure: float
    gain_amplitude: float
    gain_period_s: float
    gain_phase: float
    temperature_amplitude: float
    temperature_period_s: float
    temperature_phase: float

    def at(self, t: float) -> tuple[float, float]:
        """(overall gain, colour temperature shift) at time ``t`` seconds."""
        gain = self.exposure * (1.0 + self.gain_amplitude * math.sin(
            2.0 * math.pi * t / self.gain_period_s + self.gain_phase))
        temp = self.temperature_amplitude * math.sin(
            2.0 * math.pi * t / self.temperature_period_s + self.temperature_phase)
        return gain, temp


@dataclass(frozen=True, slots=True, eq=False)
class SceneSpec:
    """Everything fixed for a sequence: camera, table, light, objects and a noise texture."""

    workspace: Workspace
    light: LightSpec
    objects: tuple[ObjectSpec, ...]
    noise: NoiseTexture = field(repr=False)
    dropped: tuple[bool, ...] = ()


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1])) if bounds[1] > bounds[0] else float(bounds[0])


def _sample_table(cfg: SceneConfig, rng: np.random.Generator) -> TableSpec:
    near = -_uniform(rng, TABLE_NEAR_EDGE_RANGE)
    if rng.random() < cfg.table_edge_probability:
        far, half = _uniform(rng, TABLE_FAR_EDGE_RANGE), _uniform(rng, TABLE_HALF_WIDTH_RANGE)
    else:
        far, half = ENDLESS_TABLE_M, ENDLESS_TABLE_M
    wall: float | None = None
    if rng.random() < cfg.back_wall_probability:
        wall = far + _uniform(rng, WALL_GAP_RANGE) if far < ENDLESS_TABLE_M \
            else _uniform(rng, WALL_DISTANCE_RANGE)
        far = min(far, wall)
    floor_z = -_uniform(rng, TABLE_HEIGHT_RANGE)
    table_style = sample_surface_style(rng, TABLE_COLORS, wood=bool(rng.random() < 0.75))
    floor_style = sample_surface_style(rng, FLOOR_COLORS, wood=bool(rng.random() < 0.3))
    wall_style = sample_surface_style(rng, WALL_COLORS, wood=False)
    return TableSpec((-half, half), (near, far), floor_z, wall, table_style, floor_style,
                     wall_style)


def _sample_light(cfg: SceneConfig, rng: np.random.Generator) -> LightSpec:
    elev = math.radians(_uniform(rng, cfg.light_elevation_deg_range))
    azim = float(rng.uniform(0.0, 2.0 * math.pi))
    direction = (math.cos(elev) * math.cos(azim), math.cos(elev) * math.sin(azim), math.sin(elev))
    return LightSpec(direction, _uniform(rng, cfg.ambient_range), _uniform(rng, cfg.exposure_range),
                     cfg.lighting_gain_amplitude * float(rng.uniform(0.5, 1.0)),
                     _uniform(rng, cfg.lighting_period_s_range), float(rng.uniform(0, 2 * math.pi)),
                     cfg.color_temperature_amplitude * float(rng.uniform(0.5, 1.0)),
                     _uniform(rng, cfg.lighting_period_s_range), float(rng.uniform(0, 2 * math.pi)))


def _facing_yaw(ws: Workspace, x: float, y: float) -> float:
    """Yaw putting a fruit proxy's long axis across the line of sight (the photo's view)."""
    cam = ws.camera_position
    return math.atan2(y - cam[1], x - cam[0]) + math.pi / 2


def _sample_object(obj_id: int, cfg: SceneConfig, rng: np.random.Generator,
                   photos: tuple[Photo, ...]) -> ObjectSpec:
    """Kind, size and look; the position is set later by placement."""
    if photos and rng.random() < cfg.photo_fraction:
        by_class = photos_by_class(photos)
        label = sorted(by_class)[int(rng.integers(len(by_class)))]
        index = by_class[label][int(rng.integers(len(by_class[label])))]
        size, aspect = _uniform(rng, cfg.fruit_size_range), photos[index].aspect
        width, height = (size, size * aspect) if aspect <= 1.0 else (size / aspect, size)
        half = (width / 2, min(width, height) / 2, height / 2)
        shape = Shape(ShapeKind.ELLIPSOID, half, (0.0, 0.0, half[2]), 0.0)
        return ObjectSpec(obj_id, ObjectKind.FRUIT, label, shape, index, None)
    dark = bool(rng.random() < cfg.dark_fraction)
    app = sample_appearance(rng, dark=dark, patterned=bool(rng.random() < cfg.pattern_fraction))
    yaw = float(rng.uniform(0.0, math.pi))
    if rng.random() < cfg.can_fraction:
        r = _uniform(rng, cfg.can_diameter_range) / 2
        hz = _uniform(rng, cfg.can_height_range) / 2
        shape = Shape(ShapeKind.CYLINDER, (r, r, hz), (0.0, 0.0, hz), yaw)
        return ObjectSpec(obj_id, ObjectKind.CAN, ObjectKind.CAN.value, shape, -1, app)
    hx, hy, hz = (_uniform(rng, cfg.box_size_range) / 2 for _ in range(3))
    shape = Shape(ShapeKind.BOX, (hx, hy, hz), (0.0, 0.0, hz), yaw)
    return ObjectSpec(obj_id, ObjectKind.BOX, ObjectKind.BOX.value, shape, -1, app)


def _contact(partner: Shape, shape: Shape, start: F64, direction: F64) -> Shape | None:
    """``shape`` slid from ``start`` along ``direction`` until its footprint just clears ``partner``."""
    target = footprint_polygon(partner)
    base = footprint_polygon(shape.moved(float(start[0]), float(start[1])))

    def overlapping(d: float) -> bool:
        return polygons_overlap(base + d * direction, target)

    if not overlapping(0.0):
        return None
    lo = 0.0
    hi = partner.circumradius_xy + shape.circumradius_xy + float(np.linalg.norm(start - np.asarray(
        partner.center[:2])))
    for _ in range(BISECTION_STEPS):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if overlapping(mid) else (lo, mid)
    p = start + hi * direction
    return shape.moved(float(p[0]), float(p[1]))


def _touching_candidate(spec: ObjectSpec, partner: ObjectSpec, ws: Workspace,
                        rng: np.random.Generator) -> Shape | None:
    shape, pshape = spec.shape, partner.shape
    pc = np.asarray(pshape.center[:2])
    angle = float(rng.uniform(0.0, 2.0 * math.pi))
    start = pc
    if shape.kind is ShapeKind.BOX and pshape.kind is ShapeKind.BOX \
            and rng.random() < FLUSH_BOX_PROBABILITY:
        shape = Shape(shape.kind, shape.half, shape.center, pshape.yaw)
        angle = pshape.yaw + float(rng.integers(4)) * math.pi / 2
        side = np.array([-math.sin(angle), math.cos(angle)])
        slide = min(min(shape.half[:2]), min(pshape.half[:2]))
        start = pc + side * float(rng.uniform(-slide, slide))
    elif shape.kind is ShapeKind.ELLIPSOID:
        shape = Shape(shape.kind, shape.half, shape.center,
                      _facing_yaw(ws, float(pc[0]), float(pc[1])))
    direction = np.array([math.cos(angle), math.sin(angle)])
    placed = _contact(pshape, shape, start, direction)
    if placed is None:
        return None
    gap = float(rng.uniform(0.0, TOUCH_GAP_M))
    c = np.asarray(placed.center[:2]) + gap * direction
    return placed.moved(float(c[0]), float(c[1]))


def _free_candidate(spec: ObjectSpec, ws: Workspace, rng: np.random.Generator) -> Shape | None:
    intr, pose = ws.intrinsics, ws.pose
    u = rng.uniform(0.0, intr.width - 1.0)
    v = rng.uniform(0.0, intr.height - 1.0)
    ray = pose[:3, :3] @ np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0])
    if ray[2] >= 0.0:
        return None
    t = -pose[2, 3] / ray[2]
    x, y = float(pose[0, 3] + t * ray[0]), float(pose[1, 3] + t * ray[1])
    shape = spec.shape.moved(x, y)
    if shape.kind is ShapeKind.ELLIPSOID:
        shape = Shape(shape.kind, shape.half, shape.center, _facing_yaw(ws, x, y))
    return shape


def _place(specs: list[ObjectSpec], ws: Workspace, rng: np.random.Generator) -> list[ObjectSpec]:
    """Place ``specs`` in order; an object that finds no room is dropped (stops early once the
    minimum count is out of reach)."""
    cfg = ws.config
    placed: list[ObjectSpec] = []
    for index, spec in enumerate(specs):
        if len(placed) + len(specs) - index < cfg.n_objects[0]:
            break
        for _ in range(PLACEMENT_TRIES):
            others = [p.shape for p in placed]
            touching = bool(placed) and rng.random() < cfg.touching_fraction
            if touching:
                partner = placed[int(rng.integers(len(placed)))]
                shape = _touching_candidate(spec, partner, ws, rng)
                rest = [p.shape for p in placed if p.id != partner.id]
            else:
                shape = _free_candidate(spec, ws, rng)
                rest = others
            if shape is None or not ws.fits(shape) or not ws.clear_of(shape, rest, cfg.min_gap_m) \
                    or not ws.occlusion_ok(shape, others):
                continue
            placed.append(ObjectSpec(spec.id, spec.kind, spec.label, shape, spec.photo,
                                     spec.appearance))
            break
    return placed


def _with_motion(spec: ObjectSpec, cfg: SceneConfig, rng: np.random.Generator) -> ObjectSpec:
    moving = bool(rng.random() < cfg.moving_fraction)
    slow = bool(rng.random() < cfg.slow_fraction)
    speed = _uniform(rng, cfg.slow_speed_range if slow else cfg.fast_speed_range)
    heading = float(rng.uniform(0.0, 2.0 * math.pi))
    curving = bool(rng.random() < cfg.curve_fraction)
    turn = float(rng.uniform(-cfg.max_turn_rate, cfg.max_turn_rate)) if curving else 0.0
    if not moving or speed <= 0.0:
        return spec
    return ObjectSpec(spec.id, spec.kind, spec.label, spec.shape, spec.photo, spec.appearance,
                      True, speed, heading, turn)


def sample_scene(cfg: SceneConfig, rng: np.random.Generator, photos: tuple[Photo, ...]
                 ) -> SceneSpec:
    """A full random scene: camera, table, light, placed objects with motion, lighting drift."""
    intr = camera_intrinsics(cfg.width, cfg.height, cfg.focal_px)
    n_min, n_max = cfg.n_objects
    for _ in range(LAYOUT_TRIES):
        pose = camera_pose(
            height_m=_uniform(rng, cfg.camera_height_range),
            tilt_rad=math.radians(_uniform(rng, cfg.camera_tilt_deg_range)),
            roll_rad=math.radians(_uniform(rng, cfg.camera_roll_deg_range)),
            yaw_rad=math.radians(_uniform(rng, cfg.camera_yaw_deg_range)))
        ws = Workspace(intr, pose, _sample_table(cfg, rng), cfg)
        n = int(rng.integers(n_min, n_max + 1))
        specs = [_sample_object(i + 1, cfg, rng, photos) for i in range(n)]
        placed = _place(specs, ws, rng)
        if len(placed) >= n_min:
            break
    else:
        raise ConfigError(
            f"n_objects: could not place {n_min} objects in {LAYOUT_TRIES} random layouts; "
            "lower n_objects, widen distance_range or the camera ranges, or shrink the objects")
    objects = tuple(_with_motion(s, cfg, rng) for s in placed)
    objects = tuple(ObjectSpec(i + 1, s.kind, s.label, s.shape, s.photo, s.appearance, s.moving,
                               s.speed, s.heading, s.turn_rate) for i, s in enumerate(objects))
    light = _sample_light(cfg, rng)
    noise = NoiseTexture(rng)
    dropped = tuple(bool(x) for x in rng.random(cfg.n_frames) < cfg.dropout_probability)
    return SceneSpec(ws, light, objects, noise, dropped)
