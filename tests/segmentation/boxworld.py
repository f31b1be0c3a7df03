"""A tiny ray caster for test scenes made of a floor and axis-aligned boxes (world y up).

Made for what the tabletop generator cannot show: a small table standing in a room with the
floor around and under it, its legs, a chair whose seat hangs over its legs.  Each pixel's
ray is intersected with the floor (y = 0) and every box (slab method, vectorised); the
nearest hit gives the depth and the surface's color (with a little texture), and its index
the truth label.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from segmentation.frame import Frame, Intrinsics


@dataclass(frozen=True)
class Box:
    """An axis-aligned box [x0, x1] x [y0, y1] x [z0, z1] (m, y up) and its BGR color; ``object``
    names the labelled object it belongs to ("" for furniture)."""

    x0: float
    x1: float
    y0: float
    y1: float
    z0: float
    z1: float
    color: tuple[int, int, int]
    object: str = ""


def table(x: float, z: float, *, width: float, depth: float, height: float,
          color: tuple[int, int, int] = (90, 140, 190)) -> list[Box]:
    """A table top on four legs, centred at (x, z) on the floor."""
    t, leg = 0.03, 0.04
    out = [Box(x - width / 2, x + width / 2, height - t, height, z - depth / 2, z + depth / 2, color)]
    for sx in (-1, 1):
        for sz in (-1, 1):
            lx, lz = x + sx * (width / 2 - leg), z + sz * (depth / 2 - leg)
            out.append(Box(lx - leg / 2, lx + leg / 2, 0.0, height - t, lz - leg / 2, lz + leg / 2,
                           (40, 40, 40)))
    return out


def chair(x: float, z: float, *, color: tuple[int, int, int] = (40, 40, 170)) -> list[Box]:
    """A chair: a seat and a back on four thin legs (one labelled object)."""
    s, h, leg = 0.42, 0.45, 0.03
    out = [Box(x - s / 2, x + s / 2, h - 0.05, h, z - s / 2, z + s / 2, color, "chair"),
           Box(x - s / 2, x + s / 2, h, h + 0.45, z + s / 2 - 0.04, z + s / 2, color, "chair")]
    for sx in (-1, 1):
        for sz in (-1, 1):
            lx, lz = x + sx * (s / 2 - leg), z + sz * (s / 2 - leg)
            out.append(Box(lx - leg / 2, lx + leg / 2, 0.0, h - 0.05, lz - leg / 2, lz + leg / 2,
                           (30, 30, 30), "chair"))
    return out


def office_chair(x: float, z: float, *, color: tuple[int, int, int] = (40, 40, 170)) -> list[Box]:
    """An office chair whose column the sensor does not see (thin, dark: no depth): a seat
    and a back over a star base of four low arms, nothing in between (one labelled object)."""
    s, h, arm, w = 0.36, 0.48, 0.3, 0.05
    out = [Box(x - s / 2, x + s / 2, h - 0.08, h, z - s / 2, z + s / 2, color, "chair"),
           Box(x - s / 2, x + s / 2, h, h + 0.5, z + s / 2 - 0.05, z + s / 2, color, "chair")]
    base = (30, 30, 30)
    out += [Box(x - arm, x + arm, 0.05, 0.12, z - w / 2, z + w / 2, base, "chair"),
            Box(x - w / 2, x + w / 2, 0.05, 0.12, z - arm, z + arm, base, "chair")]
    return out


def render(boxes: list[Box], *, camera_height: float, pitch_deg: float, width: int = 640,
           height: int = 480, focal: float = 525.0, noise_m: float = 0.001,
           seed: int = 0) -> tuple[Frame, NDArray[np.int32], list[str]]:
    """The frame, a truth label image (0 none, i + 1 for object ``names[i]``) and the names."""
    rng = np.random.default_rng(seed)
    intr = Intrinsics(focal, focal, (width - 1) / 2, (height - 1) / 2, width, height)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    xc, yc = (u - intr.cx) / focal, (v - intr.cy) / focal
    th = math.radians(pitch_deg)
    # camera right, down and forward in world coordinates (y up), pitched down by th
    right, down, fwd = np.array([1.0, 0, 0]), np.array([0, -math.cos(th), -math.sin(th)]), \
        np.array([0, -math.sin(th), math.cos(th)])
    ray = xc[..., None] * right + yc[..., None] * down + fwd  # t along it is the camera z
    origin = np.array([0.0, camera_height, 0.0])
    best = np.full((height, width), np.inf)
    hit = np.full((height, width), -1, np.int64)  # -1 floor, i box i, -2 nothing
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = -origin[1] / ray[..., 1]
    ok = t_floor > 0
    best[ok] = t_floor[ok]
    hit[~ok] = -2
    for i, b in enumerate(boxes):
        lo, hi = np.array([b.x0, b.y0, b.z0]), np.array([b.x1, b.y1, b.z1])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - origin) / ray, (hi - origin) / ray
        tn = np.nanmax(np.minimum(t1, t2), axis=-1)
        tf = np.nanmin(np.maximum(t1, t2), axis=-1)
        m = (tn <= tf) & (tn > 0) & (tn < best)
        best[m] = tn[m]
        hit[m] = i
    depth = np.where(np.isfinite(best), best, np.nan).astype(np.float32)
    depth += rng.normal(0, noise_m, depth.shape).astype(np.float32)
    color = np.full((height, width, 3), (150, 160, 170), np.float64)  # the floor
    names = sorted({b.object for b in boxes if b.object})
    truth = np.zeros((height, width), np.int32)
    for i, b in enumerate(boxes):
        color[hit == i] = b.color
        if b.object:
            truth[hit == i] = names.index(b.object) + 1
    color += rng.normal(0, 4, color.shape)
    bgr = np.clip(color, 0, 255).astype(np.uint8)
    return Frame(bgr, depth, intr), truth, names
