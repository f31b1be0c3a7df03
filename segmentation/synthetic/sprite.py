"""Fruits as relief sprites: the photo's exact silhouette, facing the camera, bulging towards it.

A fruit is drawn on the plane through its centre perpendicular to the line of sight, kept
upright (the photos are side views), spanning the photo's silhouette box.  Its surface is
displaced towards the camera by the photo's relief (a circular profile of the distance to
the outline), so a round silhouette gives exactly the front half of a sphere resting on
the table, and the depth at every pixel follows the fruit's shape.  The displacement is
applied along the plane normal at the ray's plane hit (parallax mapping), which is exact
at the centre and off by well under a millimetre at the rim for fruit sizes and ranges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from segmentation.synthetic.config import FruitTexture
from segmentation.synthetic.geometry import Shape
from segmentation.synthetic.photos import Photo
from segmentation.synthetic.textures import sample_points

__all__ = ["Sprite", "SpriteHit", "make_sprite"]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
PARALLEL_EPS = 1e-9
"""Rays this close to parallel to the sprite plane miss it."""
MIN_ALPHA = 1e-3
"""Texture alpha below which a premultiplied colour is not divided."""
OUTSIDE_TEXEL = -2.0
"""Texel coordinate standing for "no sample" (reads alpha 0)."""
WORLD_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True, slots=True)
class SpriteHit:
    """Per-ray results: z-depth ``t`` (inf = miss), silhouette ``alpha``, colour, normal."""

    t: F64
    alpha: F32
    color: F32
    normal: F64


@dataclass(frozen=True, slots=True)
class Sprite:
    """A fruit photo on the plane through ``center`` with unit ``normal`` towards the camera."""

    center: F64
    normal: F64
    right: F64
    up: F64
    half_w: float
    half_h: float
    photo: Photo
    level: int

    def _texels(self, rel: F64, ok: NDArray[np.bool_]) -> tuple[F64, F64]:
        """Texel coordinates at the current level of plane points ``center + rel``."""
        _, mask = self.photo.levels[self.level]
        th, tw = mask.shape
        tx = (rel @ self.right / self.half_w + 1.0) * 0.5 * tw - 0.5
        ty = (1.0 - rel @ self.up / self.half_h) * 0.5 * th - 0.5
        return np.where(ok, tx, OUTSIDE_TEXEL), np.where(ok, ty, OUTSIDE_TEXEL)

    def _plane(self, origins: F64, dirs: F64, *, front_only: bool
               ) -> tuple[F64, F64, F64, F64, F64]:
        """(numerator, denominator, plane t or inf, texel x, texel y) of rays vs the plane."""
        denom = dirs @ self.normal
        num = np.broadcast_to((self.center - origins) @ self.normal, denom.shape)
        ok = denom < -PARALLEL_EPS if front_only else np.abs(denom) > PARALLEL_EPS
        t = np.where(ok, num / np.where(ok, denom, -1.0), np.inf)
        ok &= t > 0.0
        t = np.where(ok, t, np.inf)
        rel = origins + np.where(ok, t, 0.0)[:, None] * dirs - self.center
        tx, ty = self._texels(rel, ok)
        return num, denom, t, tx, ty

    def cast(self, origin: F64, dirs: F64, mode: FruitTexture) -> SpriteHit:
        """Camera rays from ``origin`` (3,) along ``dirs`` (n, 3) against the relief."""
        num, denom, t_plane, tx, ty = self._plane(origin, dirs, front_only=True)
        color_tex, mask_tex = self.photo.texture(self.level, mode)
        alpha = sample_points(mask_tex, tx, ty)
        premult = sample_points(color_tex, tx, ty)
        height, gx, gy = (sample_points(m, tx, ty) for m in self.photo.relief(self.level))
        th, tw = mask_tex.shape
        metres_x, metres_y = 2.0 * self.half_w / tw, 2.0 * self.half_h / th
        inside = np.isfinite(t_plane)
        t = np.where(inside, (num + height * metres_x) / np.where(inside, denom, -1.0), np.inf)
        normal = (self.normal[None, :] - gx[:, None] * self.right[None, :]
                  + (gy * (metres_x / metres_y))[:, None] * self.up[None, :])
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        color = np.clip(premult / np.maximum(alpha, MIN_ALPHA)[:, None], 0.0, 1.0)
        return SpriteHit(t, alpha, color.astype(np.float32), normal)

    def blocks(self, origins: F64, dirs: F64, *, threshold: float) -> NDArray[np.bool_]:
        """Whether rays (origins (n, 3) along dirs (n, 3)) cross the silhouette (shadows)."""
        _, _, t, tx, ty = self._plane(origins, dirs, front_only=False)
        _, mask_tex = self.photo.levels[self.level]
        return np.asarray(np.isfinite(t) & (sample_points(mask_tex, tx, ty) >= threshold))


def make_sprite(shape: Shape, photo: Photo, camera: F64, focal_px: float) -> Sprite:
    """The sprite of a fruit whose proxy ``shape`` stands at its place, seen from ``camera``."""
    center = np.asarray(shape.center, dtype=np.float64)
    to_cam = camera - center
    dist = float(np.linalg.norm(to_cam))
    normal = to_cam / dist
    up = WORLD_UP - (WORLD_UP @ normal) * normal
    norm = float(np.linalg.norm(up))
    up = up / norm if norm > PARALLEL_EPS else np.array([0.0, 1.0, 0.0])
    right = np.cross(-normal, up)
    half_w, half_h = shape.half[0], shape.half[2]
    level = photo.level_for(2.0 * half_w * focal_px / dist)
    return Sprite(center, normal, right, up, half_w, half_h, photo, level)
