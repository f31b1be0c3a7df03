"""Ray casting of a scene into noiseless depth, linear colour and an object-slot image.

The background (table, floor, wall) is cast once per sequence for the whole image; each
object is cast only over its projected bounding box and merged through a z-buffer, so the
nearest surface wins and occlusion is exact.  Boxes and cans are exact primitives; fruits
are relief sprites (see ``sprite``).  Shading is Lambertian from one directional
light plus ambient; object shadows on the table are found by casting rays from table
points towards the light.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.synthetic.config import SceneConfig
from segmentation.synthetic.geometry import Hit, Shape, ShapeKind, intersect
from segmentation.synthetic.layout import ObjectKind, SceneSpec
from segmentation.synthetic.photos import Photo
from segmentation.synthetic.sprite import make_sprite
from segmentation.synthetic.textures import box_albedo, can_albedo
from segmentation.synthetic.workspace import MIN_CAMERA_Z_M

__all__ = ["Background", "Render", "render_background", "render_frame", "world_rays"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
VOID_ALBEDO = (0.45, 0.45, 0.45)
"""Colour where no surface is hit (beyond everything)."""
SHADOW_OFFSET_M = 1e-4
"""Shadow rays start this far above the table (self-intersection guard)."""
SHADOW_BLUR_SIGMA_PX = 1.2
"""Penumbra softness of shadows in pixels."""
MASK_THRESHOLD = 0.5
"""Sampled photo-mask value from which a pixel belongs to the fruit."""
LUMA_WEIGHTS = (0.114, 0.587, 0.299)
"""BGR luminance weights (Rec. 601)."""
TABLE_TEXTURE_STEP = 2
"""The table's procedural colour is evaluated every this many pixels and interpolated
(the grain is many pixels wide, so this loses nothing visible and saves most of the cost)."""
MIN_GRAZING_COS = 0.05
"""Cosine floor of the incidence angle when estimating the pixel footprint."""
BOX_PAD_PX = 1
"""Pixels added around projected boxes so no silhouette pixel is cut off."""

SURFACE_NONE, SURFACE_TABLE, SURFACE_FLOOR, SURFACE_WALL = 0, 1, 2, 3


@dataclass(frozen=True, slots=True, eq=False)
class Background:
    """Background of a static camera: z-depth (inf = nothing), albedo, n·L, world points, ids."""

    depth: F64
    albedo: F32
    lambert: F32
    points: F32
    surface: NDArray[np.uint8]


@dataclass(frozen=True, slots=True, eq=False)
class Render:
    """One noiseless frame: z-depth (inf = nothing), linear colour 0..1, object slots.

    ``slots``: 0 = background, i + 1 = scene object i.  ``absorbing``: pixels of dark
    procedural surfaces (the depth sensor loses some of them).  ``unoccluded``: (m,) pixels
    each object would cover with no other object in front of it.
    """

    depth: F64
    color: F32
    slots: NDArray[np.int32]
    absorbing: NDArray[np.bool_]
    unoccluded: NDArray[np.int64]


def world_rays(pose: F64, camera_rays: F64) -> F64:
    """(H, W, 3) world ray directions (camera-frame z = 1, so t is z-depth)."""
    return np.asarray(camera_rays @ pose[:3, :3].T)


def render_background(scene: SceneSpec, rays: F64) -> Background:
    """Cast every pixel against the table rectangle, the floor and the optional wall.

    Whole-image float32 planes (no gathers), since the table fills most of the image.
    """
    ws, table = scene.workspace, scene.workspace.table
    cx, cy, cz = (np.float32(v) for v in ws.camera_position)
    dx, dy, dz = (np.ascontiguousarray(rays[:, :, k], dtype=np.float32) for k in range(3))
    inf = np.float32(np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_dz = np.where(dz < 0.0, np.float32(1.0) / dz, np.float32(0.0))
        t_table = np.where(dz < 0.0, -cz * inv_dz, inf)
        tx, ty = cx + t_table * dx, cy + t_table * dy
        on = (tx >= table.x_range[0]) & (tx <= table.x_range[1]) \
            & (ty >= table.y_range[0]) & (ty <= table.y_range[1])
        t_floor = np.where(dz < 0.0, (np.float32(table.floor_z) - cz) * inv_dz, inf)
        depth = np.where(on, t_table, t_floor)
        surface = np.where(dz < 0.0, np.uint8(SURFACE_FLOOR), np.uint8(SURFACE_NONE))
        surface[on] = SURFACE_TABLE
        if table.wall_y is not None:
            t_wall = np.where(dy > 0.0, (np.float32(table.wall_y) - cy) / dy, inf)
            nearer = t_wall < depth
            depth = np.where(nearer, t_wall, depth)
            surface[nearer] = SURFACE_WALL
    finite = np.where(np.isfinite(depth), depth, np.float32(0.0))
    px, py, pz = cx + finite * dx, cy + finite * dy, cz + finite * dz
    # pixel size on the surface: range / focal, stretched by the grazing angle
    length = np.sqrt(dx * dx + dy * dy + dz * dz)
    range_px = finite * length / np.float32(ws.intrinsics.fx)
    light = np.asarray(scene.light.direction)
    h, w = depth.shape
    void = np.asarray(VOID_ALBEDO, dtype=np.float32)
    lambert = np.zeros((h, w), dtype=np.float32)
    is_table = surface == SURFACE_TABLE
    if is_table.any():  # the whole image at once: cheaper than gathering the table pixels
        cos_in = np.maximum(np.abs(dz) / length, np.float32(MIN_GRAZING_COS))
        step = TABLE_TEXTURE_STEP
        coarse = table.table_style.albedo(
            px[::step, ::step], py[::step, ::step], scene.noise,
            footprint=(range_px / cos_in)[::step, ::step] * np.float32(step))
        tab = np.asarray(cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR),
                         dtype=np.float32)
        albedo = np.where(is_table[:, :, None], tab, void[None, None, :])
        lambert[is_table] = max(0.0, light[2])
    else:
        albedo = np.broadcast_to(void, (h, w, 3)).copy()
    for sid, style, u, v, dn, n_dot_l in (
            (SURFACE_FLOOR, table.floor_style, px, py, dz, light[2]),
            (SURFACE_WALL, table.wall_style, px, pz, dy, -light[1])):
        sel = surface == sid
        if not sel.any():
            continue
        cos_sel = np.maximum(np.abs(dn[sel]) / length[sel], np.float32(MIN_GRAZING_COS))
        albedo[sel] = style.albedo(u[sel], v[sel], scene.noise, footprint=range_px[sel] / cos_sel)
        lambert[sel] = max(0.0, float(n_dot_l))
    points = np.stack([px, py, pz], axis=-1)  # only table points are used (shadow rays)
    return Background(depth.astype(np.float64), albedo, lambert, points, surface)


def _pixel_box(scene: SceneSpec, pts: F64) -> tuple[int, int, int, int] | None:
    """Clamped integer pixel bounds [x0, x1) x [y0, y1) of world points in front of the camera."""
    ws = scene.workspace
    cam = (pts - ws.pose[:3, 3]) @ ws.pose[:3, :3]
    cam = cam[cam[:, 2] > MIN_CAMERA_Z_M]
    if cam.shape[0] == 0:
        return None
    uv = ws.intrinsics.project(cam)
    x0 = max(0, math.floor(uv[:, 0].min()) - BOX_PAD_PX)
    y0 = max(0, math.floor(uv[:, 1].min()) - BOX_PAD_PX)
    x1 = min(ws.intrinsics.width, math.ceil(uv[:, 0].max()) + 1 + BOX_PAD_PX)
    y1 = min(ws.intrinsics.height, math.ceil(uv[:, 1].max()) + 1 + BOX_PAD_PX)
    return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None


def render_frame(scene: SceneSpec, shapes: list[Shape], bg: Background, rays: F64,
                 photos: tuple[Photo, ...], cfg: SceneConfig) -> Render:
    """Objects at ``shapes`` (one per scene object) over the background, shaded and shadowed."""
    depth = bg.depth.copy()
    albedo = bg.albedo.copy()
    shade = np.zeros(depth.shape, dtype=np.float32)
    slots = np.zeros(depth.shape, dtype=np.int32)
    absorbing = np.zeros(depth.shape, dtype=bool)
    light = np.asarray(scene.light.direction)
    ambient = scene.light.ambient
    cam = scene.workspace.camera_position
    fx = scene.workspace.intrinsics.fx
    luma = np.asarray(LUMA_WEIGHTS, dtype=np.float32)
    unoccluded = np.zeros(len(shapes), dtype=np.int64)
    for i, (spec, shape) in enumerate(zip(scene.objects, shapes, strict=True)):
        box = _pixel_box(scene, shape.corners())
        if box is None:
            continue
        x0, y0, x1, y1 = box
        bw = x1 - x0
        dirs = rays[y0:y1, x0:x1].reshape(-1, 3)
        tex_color: F32 | None = None
        if spec.kind is ObjectKind.FRUIT:
            sprite = make_sprite(shape, photos[spec.photo], cam, fx)
            cast = sprite.cast(cam, dirs, cfg.fruit_texture)
            hit = Hit(cast.t, cast.normal, np.zeros_like(dirs))
            tex_color = cast.color
            keep = np.isfinite(hit.t) & (cast.alpha >= MASK_THRESHOLD)
        else:
            hit = intersect(shape, cam, dirs)
            keep = np.isfinite(hit.t)
        if not keep.any():
            continue
        unoccluded[i] = int(keep.sum())
        region = depth[y0:y1, x0:x1]
        idx = np.flatnonzero(keep)
        idx = idx[hit.t[idx] < region.ravel()[idx]]
        if idx.size == 0:
            continue
        rows, cols = idx // bw + y0, idx % bw + x0
        depth[rows, cols] = hit.t[idx]
        slots[rows, cols] = i + 1
        lam = np.clip(hit.normal[idx] @ light, 0.0, 1.0).astype(np.float32)
        shade[rows, cols] = ambient + (1.0 - ambient) * lam
        if tex_color is not None:
            obj_albedo = tex_color[idx]
        elif shape.kind is ShapeKind.CYLINDER and spec.appearance is not None:
            obj_albedo = can_albedo(spec.appearance, hit.local[idx], shape.half[0], shape.half[2])
        elif spec.appearance is not None:
            obj_albedo = box_albedo(spec.appearance, hit.local[idx], shape.half)
        else:  # pragma: no cover - procedural objects always carry an appearance
            continue
        albedo[rows, cols] = obj_albedo
        if spec.kind is not ObjectKind.FRUIT:
            absorbing[rows, cols] = obj_albedo @ luma < cfg.dark_luminance
    bg_pixels = slots == 0
    shadow = _shadows(scene, shapes, bg, bg_pixels, photos) if cfg.shadows else None
    bg_direct = bg.lambert if shadow is None else bg.lambert * (
        1.0 - np.float32(cfg.shadow_strength) * shadow)
    shade[bg_pixels] = (ambient + (1.0 - ambient) * bg_direct)[bg_pixels]
    color = albedo * shade[:, :, None]
    return Render(depth, color, slots, absorbing, unoccluded)


def _shadows(scene: SceneSpec, shapes: list[Shape], bg: Background,
             bg_pixels: NDArray[np.bool_], photos: tuple[Photo, ...]) -> F32:
    """(H, W) soft shadow strength 0..1 on visible table pixels."""
    light = np.asarray(scene.light.direction)
    shadow = np.zeros(bg.depth.shape, dtype=np.float32)
    receivers = bg_pixels & (bg.surface == SURFACE_TABLE)
    cam = scene.workspace.camera_position
    fx = scene.workspace.intrinsics.fx
    for spec, shape in zip(scene.objects, shapes, strict=True):
        corners = shape.corners()
        cast = corners - (corners[:, 2:3] / light[2]) * light[None, :]
        box = _pixel_box(scene, np.vstack([corners, cast]))
        if box is None:
            continue
        x0, y0, x1, y1 = box
        sel = receivers[y0:y1, x0:x1]
        if not sel.any():
            continue
        origins = bg.points[y0:y1, x0:x1][sel].astype(np.float64)
        origins[:, 2] += SHADOW_OFFSET_M
        dirs = np.broadcast_to(light, origins.shape)
        if spec.kind is ObjectKind.FRUIT:
            sprite = make_sprite(shape, photos[spec.photo], cam, fx)
            blocked = sprite.blocks(origins, np.ascontiguousarray(dirs),
                                    threshold=MASK_THRESHOLD)
        else:
            blocked = np.isfinite(intersect(shape, origins, dirs).t)
        region = shadow[y0:y1, x0:x1]
        region[sel] = np.maximum(region[sel], blocked.astype(np.float32))
    if shadow.any():
        shadow = np.asarray(cv2.GaussianBlur(shadow, (0, 0), SHADOW_BLUR_SIGMA_PX),
                            dtype=np.float32)
    return shadow
