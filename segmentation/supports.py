"""Support surfaces, plural: the horizontal planes objects stand on (floor, table tops, shelves).

Gravity comes from the dominant plane's normal when that plane is a support, or from the
frame's pose.  Surface normals of the organized point cloud (central differences of a
box-smoothed depth) mark the horizontal pixels; a histogram of their heights along gravity
gives the levels (floor, table top, shelf); at each level, the connected pixels within the
noise tolerance that hold enough horizontal seeds and cover at least ``min_area_m2`` are a
support.  Each support keeps its level (height above the dominant plane) and its pixel mask;
objects are later tied to the support they stand on (:mod:`segmentation.objects3d`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError
from segmentation.frame import Intrinsics
from segmentation.plane import Plane, PlaneSettings, fit_plane_lsq, height_map, plane_tolerance

__all__ = ["Support", "SupportSettings", "find_supports", "horizontal_mask", "organized_points", "pixel_area",
           "reuse_supports", "up_from_pose"]

_K3 = np.ones((3, 3), np.uint8)
_SMOOTH = np.array([1.0, 2.0, 1.0]) / 4.0  # histogram smoothing kernel
_LEVEL_RANGE_M = 4.0  # levels are searched this far below and above the dominant plane
_MIN_LEVEL_GAP_M = 0.08  # levels closer than this to one already taken are the same surface
_MIN_FIT_POINTS = 20  # a support's own plane needs this many pixels
_FIT_POINTS = 2000  # ...and is fitted to at most this many of them
_FAR_SEED_SHARE = 0.3  # patches at a level that holds a support need this share of its seed share
_COARSE = 2  # the level search runs on every second depth-analysis pixel
_MIN_VIEW_COSINE = 0.05  # grazing views count as this oblique at most (bounded area gain)


@dataclass(frozen=True, slots=True, kw_only=True)
class SupportSettings:
    """Settings of the search for further support surfaces (beyond the dominant plane)."""

    enabled: bool = True
    """Look for supports besides the dominant plane (a table top above the floor, the floor
    below the table); off reproduces the single-plane behaviour."""
    horizontal_max_deg: float = 20.0
    """A pixel whose normal is within this angle of gravity's 'up' is horizontal; wider finds
    noisy far surfaces and takes sloped object tops for supports."""
    normal_window_px: int = 2
    """Half-width (depth-analysis pixels) of the central differences that give normals;
    larger is smoother and blurs small objects into their support."""
    level_bin_m: float = 0.01
    """Height histogram bin; finer parts close levels, coarser merges a shelf with its stack."""
    min_level_fraction: float = 0.01
    """A level needs this share of the horizontal pixels; lower finds small shelves and noise."""
    min_area_m2: float = 0.3
    """A horizontal patch covering at least this much (m²) is a support; smaller ones are parts
    of objects (a chair seat, a box lid).  Lower finds small side tables and may take a chair
    seat for a table."""
    min_seed_fraction: float = 0.3
    """...and at least this share of its pixels must have horizontal normals (a wall's foot
    crosses a level too, but is not horizontal)."""

    def __post_init__(self) -> None:
        if not 0.0 < self.horizontal_max_deg < 90.0:
            raise ValidationError("supports.horizontal_max_deg", self.horizontal_max_deg,
                                  "an angle in degrees, 0 < a < 90")
        if self.normal_window_px < 1:
            raise ValidationError("supports.normal_window_px", self.normal_window_px, "an integer >= 1")
        for name in ("level_bin_m", "min_area_m2"):
            if getattr(self, name) <= 0:
                raise ValidationError(f"supports.{name}", getattr(self, name), "a number > 0")
        for name in ("min_level_fraction", "min_seed_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValidationError(f"supports.{name}", getattr(self, name), "0 <= f <= 1")


@dataclass(frozen=True, slots=True, eq=False)
class Support:
    """One support surface: its level (m above the dominant plane, negative below it), its
    pixels on the depth-analysis grid and its area (m²); ``dominant`` for the dominant plane."""

    level: float
    mask: NDArray[np.bool_]
    area_m2: float
    dominant: bool = False
    height: NDArray[np.float32] | None = None
    """Each grid pixel's height above the support's own plane (None: above the dominant
    plane less ``level``)."""
    plane: Plane | None = None
    """The support's own plane (None for the dominant one, and where the fit failed)."""

    def heights(self, dominant_height: NDArray[np.float32]) -> NDArray[np.float32]:
        """Heights above this support, given the heights above the dominant plane."""
        if self.height is not None:
            return self.height
        return (dominant_height - np.float32(self.level)).astype(np.float32, copy=False)


def up_from_pose(pose: NDArray[np.float64] | None) -> NDArray[np.float64] | None:
    """World 'up' (+z, ROS REP 103) in the camera frame of a camera-to-world ``pose``."""
    if pose is None:
        return None
    up = np.asarray(pose, np.float64)[2, :3]  # R^T @ (0, 0, 1): the third row of R
    norm = float(np.linalg.norm(up))
    return up / norm if norm > 0 else None


def _rays(intr: Intrinsics, h: int, w: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """The normalised ray coordinates x_n (w,) and y_n (h,) of an h x w pixel grid."""
    xn = (np.arange(w, dtype=np.float32) - np.float32(intr.cx)) / np.float32(intr.fx)
    yn = (np.arange(h, dtype=np.float32) - np.float32(intr.cy)) / np.float32(intr.fy)
    return xn, yn


def _points(z: NDArray[np.float32], intr: Intrinsics) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    xn, yn = _rays(intr, *z.shape)
    return z * xn[None, :], z * yn[:, None]


def organized_points(z: NDArray[np.float32], intr: Intrinsics) -> NDArray[np.float32]:
    """The organized cloud (h, w, 3) of camera-frame points (NaN where ``z`` is NaN)."""
    x, y = _points(z, intr)
    return np.asarray(np.stack([x, y, z], axis=-1), np.float32)  # float32 already: no copy


def horizontal_mask(z: NDArray[np.float32], valid: NDArray[np.bool_], intr: Intrinsics,
                    up: NDArray[np.float64], *, window: int, max_deg: float,
                    jump: NDArray[np.float32]) -> NDArray[np.bool_]:
    """Pixels whose surface normal is within ``max_deg`` of ``up``.

    Normals are the cross product of central differences ``window`` pixels apart over the
    organized cloud; differences across a depth step larger than ``jump`` (per pixel) or
    touching an invalid pixel give no normal.
    """
    x, y = _points(z, intr)
    r = window
    h, w = z.shape
    out = np.zeros((h, w), bool)
    if h <= 2 * r or w <= 2 * r:
        return out
    zc = np.where(valid, z, np.float32(np.nan))

    def diff(a: NDArray[np.float32], axis: int) -> NDArray[np.float32]:
        if axis == 1:
            return a[r:-r, 2 * r:] - a[r:-r, : -2 * r]
        return a[2 * r:, r:-r] - a[: -2 * r, r:-r]

    du = [diff(c, 1) for c in (x, y, zc)]
    dv = [diff(c, 0) for c in (x, y, zc)]
    nx = du[1] * dv[2] - du[2] * dv[1]
    ny = du[2] * dv[0] - du[0] * dv[2]
    nz = du[0] * dv[1] - du[1] * dv[0]
    norm = np.sqrt(nx * nx + ny * ny + nz * nz)
    u = up.astype(np.float32)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.abs(nx * u[0] + ny * u[1] + nz * u[2]) / norm
        j = jump[r:-r, r:-r] * np.float32(2 * r)
        smooth = (np.abs(du[2]) < j) & (np.abs(dv[2]) < j)
        out[r:-r, r:-r] = smooth & (cos > np.float32(math.cos(math.radians(max_deg))))
    return out & valid


def pixel_area(z: NDArray[np.float32], intr: Intrinsics) -> NDArray[np.float32]:
    """Area (m²) a grid pixel covers on a surface facing the camera: z² / (fx fy) per pixel."""
    return (z * z * np.float32(1.0 / (intr.fx * intr.fy))).astype(np.float32, copy=False)


def find_supports(z: NDArray[np.float32], valid: NDArray[np.bool_], intr: Intrinsics, plane: Plane,
                  height: NDArray[np.float32], *, settings: SupportSettings,
                  plane_settings: PlaneSettings, jump: NDArray[np.float32]) -> list[Support]:
    """The supports in view: the dominant ``plane`` (a support) first, then the other levels.

    ``height`` is the height of every grid pixel above ``plane`` (its normal is 'up');
    ``z``/``intr`` are on the depth-analysis grid.  The levels are searched on every
    ``_COARSE``-th grid pixel (supports are large); their masks are then taken at grid
    resolution.
    """
    tol = plane_tolerance(z, plane_settings)
    with np.errstate(invalid="ignore"):
        on_plane = valid & (np.abs(height) < tol)
    dominant = Support(0.0, on_plane, float(pixel_area(z, intr)[on_plane].sum()), dominant=True)
    if not settings.enabled:
        return [dominant]
    c = _COARSE
    zc = np.ascontiguousarray(z[::c, ::c])
    vc = np.ascontiguousarray(valid[::c, ::c])
    hc = np.ascontiguousarray(height[::c, ::c])
    tc = np.ascontiguousarray(tol[::c, ::c])
    ic = Intrinsics(intr.fx / c, intr.fy / c, intr.cx / c, intr.cy / c, zc.shape[1], zc.shape[0])
    up = np.asarray(plane.normal, np.float64)
    taken = np.ascontiguousarray(on_plane[::c, ::c])
    horiz = horizontal_mask(zc, vc, ic, up, window=max(1, settings.normal_window_px // c),
                            max_deg=settings.horizontal_max_deg,
                            jump=np.ascontiguousarray(jump[::c, ::c]) * np.float32(c)) & ~taken
    hs = hc[horiz]
    if len(hs) == 0:
        return [dominant]
    bins = np.arange(-_LEVEL_RANGE_M, _LEVEL_RANGE_M + settings.level_bin_m, settings.level_bin_m)
    hist = np.convolve(np.histogram(hs, bins=bins)[0].astype(np.float64), _SMOOTH, mode="same")
    min_count = max(settings.min_level_fraction * float(horiz.sum()), 4.0)
    inner = hist[1:-1]
    peaks = (np.flatnonzero((inner >= min_count) & (inner >= hist[:-2]) & (inner > hist[2:])) + 1)
    # the area each grid pixel covers on a horizontal surface: z² / (fx fy), divided by the
    # cosine between its viewing ray and 'up' (a surface seen obliquely covers more)
    area_px = pixel_area(zc, ic) / np.maximum(_ray_cosine(ic, up), np.float32(_MIN_VIEW_COSINE))
    out = [dominant]
    levels = [0.0]
    for i in sorted(peaks.tolist(), key=lambda k: -hist[k]):
        near = horiz & (hc >= bins[max(i - 1, 0)]) & (hc < bins[min(i + 2, len(bins) - 1)])
        # a support's seeds are min_seed_fraction of it at least: too few to reach min_area_m2
        # (box lids, a seat) are not worth the search
        if float(area_px[near].sum()) < settings.min_seed_fraction * settings.min_area_m2:
            continue
        level = float(np.median(hc[near]))
        if min(abs(level - v) for v in levels) < _MIN_LEVEL_GAP_M:
            continue
        with np.errstate(invalid="ignore"):
            at_level = vc & ~taken & (np.abs(hc - np.float32(level)) < tc)
        n, comp = cv2.connectedComponents(at_level.view(np.uint8), connectivity=8)
        if n <= 1:
            continue
        flat = comp.ravel()
        total = np.bincount(flat, minlength=n).astype(np.float64)  # the areas alone: counted
        seeds = np.bincount(flat, weights=horiz.ravel().astype(np.float64), minlength=n)
        area = np.bincount(flat, weights=area_px.ravel().astype(np.float64), minlength=n)
        keep = (seeds >= settings.min_seed_fraction * total) & (area >= settings.min_area_m2)
        keep[0] = False
        if not keep.any():
            continue
        # once a level holds a support, its other large patches join it with fewer horizontal
        # seeds (the far floor behind a table, where depth noise tilts the normals)
        keep |= (seeds >= _FAR_SEED_SHARE * settings.min_seed_fraction * total) \
            & (area >= settings.min_area_m2)
        keep[0] = False
        coarse = keep[comp]
        taken |= coarse
        levels.append(level)
        up_mask = cv2.dilate(coarse.view(np.uint8), _K3)
        full = cv2.resize(up_mask, (z.shape[1], z.shape[0]), interpolation=cv2.INTER_NEAREST) > 0
        with np.errstate(invalid="ignore"):
            mask = full & valid & ~on_plane & (np.abs(height - np.float32(level)) < tol)
        own_plane = _own_plane(z, intr, mask, up)
        own = (height - np.float32(level)).astype(np.float32, copy=False) if own_plane is None \
            else height_map(z, intr, own_plane)
        with np.errstate(invalid="ignore"):  # its own plane reaches where the dominant plane's
            grown = valid & ~on_plane & (np.abs(own) < tol)  # tilt has drifted (far floor)
        out.append(Support(level, _touching(grown, mask), float(area[keep].sum()), height=own,
                           plane=own_plane))
    return out


def reuse_supports(z: NDArray[np.float32], valid: NDArray[np.bool_], intr: Intrinsics,
                   plane: Plane, height: NDArray[np.float32], prior: tuple[tuple[float, Plane], ...],
                   *, settings: SupportSettings, plane_settings: PlaneSettings) -> list[Support]:
    """The supports of a video's previous frame (level, own plane) on this frame, while the
    camera holds still: their pixels found again (the parts of at least ``min_area_m2``),
    their planes not searched for again."""
    tol = plane_tolerance(z, plane_settings)
    with np.errstate(invalid="ignore"):
        on_plane = valid & (np.abs(height) < tol)
    area_px = pixel_area(z, intr)
    out = [Support(0.0, on_plane, float(area_px[on_plane].sum()), dominant=True)]
    up = np.asarray(plane.normal, np.float64)
    oblique = area_px / np.maximum(_ray_cosine(intr, up), np.float32(_MIN_VIEW_COSINE))
    for level, own_plane in prior:
        own = height_map(z, intr, own_plane)
        with np.errstate(invalid="ignore"):
            mask = valid & ~on_plane & (np.abs(own) < tol)
        n, comp = cv2.connectedComponents(mask.view(np.uint8), connectivity=8)
        area = np.bincount(comp.ravel(), weights=np.nan_to_num(oblique).ravel(), minlength=n)
        keep = area >= settings.min_area_m2
        keep[0] = False
        mask = np.asarray(keep[comp])
        out.append(Support(level, mask, float(area[keep].sum()), height=own, plane=own_plane))
    return out


def _own_plane(z: NDArray[np.float32], intr: Intrinsics, mask: NDArray[np.bool_],
               up: NDArray[np.float64]) -> Plane | None:
    """A support's own plane, fitted by least squares to its pixels (None with too few), its
    normal along ``up`` (a table above the camera, seen from below, still has its top up)."""
    vs, us = np.nonzero(mask)
    if len(vs) < _MIN_FIT_POINTS:
        return None
    pick = np.linspace(0, len(vs) - 1, min(len(vs), _FIT_POINTS)).astype(np.int64)
    pts = intr.deproject(us[pick].astype(np.float64), vs[pick].astype(np.float64),
                         z[vs[pick], us[pick]].astype(np.float64))
    n, d = fit_plane_lsq(pts)
    if float(n @ up) < 0:
        n, d = -n, -d
    return Plane((float(n[0]), float(n[1]), float(n[2])), d, 1.0)


def _touching(grown: NDArray[np.bool_], seed: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """The connected parts of ``grown`` that hold a pixel of ``seed``."""
    n, lab = cv2.connectedComponents((grown | seed).view(np.uint8), connectivity=8)
    hit = np.zeros(n, bool)
    hit[np.unique(lab[seed])] = True
    hit[0] = False
    return np.asarray(hit[lab])


def _ray_cosine(intr: Intrinsics, up: NDArray[np.float64]) -> NDArray[np.float32]:
    """|cos| between 'up' and every pixel's viewing ray, (h, w)."""
    xn, yn = _rays(intr, intr.height, intr.width)
    u = up.astype(np.float32)
    dot = u[0] * xn[None, :] + u[1] * yn[:, None] + u[2]
    norm = np.sqrt(xn[None, :] ** 2 + yn[:, None] ** 2 + 1.0)
    return np.asarray(np.abs(dot) / norm, np.float32)
