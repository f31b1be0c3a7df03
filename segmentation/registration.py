"""Register depth to color (and color to depth) for cameras whose depth is not aligned.

Given the depth camera's and the color camera's intrinsics (with OpenCV distortion) and the
rigid 4x4 transform ``depth_to_color`` (a point in depth-camera coordinates times it gives the
same point in color-camera coordinates, i.e. ``T_color_depth``), :func:`register_depth`

1. back-projects every valid depth pixel's footprint: the two diagonal corners of the pixel
   (u -/+ 0.5, v -/+ 0.5), undistorted once per intrinsics into a cached ray map, scaled by z;
2. transforms both corners into the color camera and projects them (with distortion);
3. fills the color pixels whose centres fall inside the projected footprint (widened by a
   quarter pixel against gaps from depth noise), keeping the nearest surface per color pixel
   (a z-buffer with ``np.minimum.at``).

Footprints tile the color image without gaps where the surface is continuous, so no
up-sampling holes appear when the color image has the finer pixels; color pixels that no
depth pixel sees (occlusion shadows behind a near object, invalid depth) stay NaN rather
than being smeared with a neighbour's depth.

:func:`register_color` does the converse (color resampled into the depth image, occluded
points black).  :func:`to_z_depth` turns radial distances (time-of-flight sensors) into
z-depth (:class:`DepthModel`).  :func:`edge_alignment` scores how well depth discontinuities
line up with color edges, to check a calibration.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError, describe
from segmentation.frame import Intrinsics, radial_to_z

__all__ = [
    "DepthModel",
    "EdgeAlignment",
    "color_edges",
    "depth_edges",
    "edge_alignment",
    "pixel_rays",
    "register_color",
    "register_depth",
    "to_z_depth",
    "transform_from_quaternion",
    "validate_transform",
]

DepthImage = NDArray[np.float32]
ColorImage = NDArray[np.uint8]
Transform = NDArray[np.float64]

MIN_Z_M = 1e-3  # points closer to (or behind) the target camera's plane than this are dropped
MAX_FOOTPRINT_PX = 8  # a projected depth pixel covers at most this many target pixels per axis
FOOTPRINT_MARGIN_PX = 0.25  # projected footprints are widened by this much on each side
ROTATION_TOLERANCE = 1e-4  # allowed deviation of R^T R from I (and of det R from 1)
FOV_MARGIN = 1.25  # distorted projection is trusted up to this multiple of the image's ray extent
UNDISTORT_ITERATIONS = 20  # cv2.undistortPoints iteration cap (its default 5 is coarse)
UNDISTORT_EPS = 1e-10  # cv2.undistortPoints convergence threshold
OCCLUSION_ABS_M = 0.01  # register_color: a point this much behind the z-buffer is occluded ...
OCCLUSION_REL = 0.02  # ... or this fraction of its depth, whichever is larger
EDGE_JUMP_ABS_M = 0.05  # edge_alignment: a depth step is an edge when larger than this ...
EDGE_JUMP_REL = 0.04  # ... and than this fraction of the nearer depth
EDGE_TOLERANCE_PX = 2.0  # edge_alignment: a depth edge pixel this close to a color edge counts
EDGE_DISTANCE_CAP_PX = 10.0  # edge_alignment: chamfer distances are capped here (outliers)
CANNY_LOW, CANNY_HIGH = 50, 150  # edge_alignment: Canny thresholds on the blurred gray image
BLUR_KSIZE = 5  # edge_alignment: Gaussian blur before Canny
HOLE_FILL_PASSES = 3  # edge_alignment: holes are filled with the farther neighbour this often


class DepthModel(StrEnum):
    """What a depth sensor's value measures."""

    Z = "z"  # distance along the optical axis (structured light, stereo, most ROS drivers)
    RADIAL = "radial"  # distance along the pixel's ray (many time-of-flight sensors)


def validate_transform(matrix: object, *, field: str = "depth_to_color") -> Transform:
    """``matrix`` as a float64 4x4 rigid transform, or a :class:`ValidationError` naming ``field``."""
    try:
        m = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValidationError(field, describe(matrix), "a 4x4 rigid transform") from err
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise ValidationError(field, describe(matrix), "a finite 4x4 rigid transform")
    r = m[:3, :3]
    if not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0)) or \
            not np.allclose(r.T @ r, np.eye(3), atol=ROTATION_TOLERANCE) or \
            abs(float(np.linalg.det(r)) - 1.0) > ROTATION_TOLERANCE:
        raise ValidationError(field, "a matrix that is not a rotation plus translation",
                              "a 4x4 rigid transform [[R, t], [0, 0, 0, 1]] with R orthonormal")
    return m


def transform_from_quaternion(translation: tuple[float, float, float],
                              quaternion_xyzw: tuple[float, float, float, float]) -> Transform:
    """A 4x4 transform from a translation and a (normalised here) x, y, z, w quaternion."""
    q = np.asarray(quaternion_xyzw, dtype=np.float64)
    n = float(np.linalg.norm(q))
    if q.shape != (4,) or not math.isfinite(n) or n < 1e-9:
        raise ValidationError("rotation", describe(quaternion_xyzw), "a non-zero quaternion x, y, z, w")
    x, y, z, w = q / n
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, 3] = translation
    return validate_transform(m, field="translation/rotation")


def _normalise(u: NDArray[np.float64], v: NDArray[np.float64], intr: Intrinsics) -> NDArray[np.float64]:
    """Pixel coordinates to undistorted normalised image coordinates (..., 2)."""
    if not intr.distortion:
        return np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy], axis=-1)
    pts = np.stack([u.ravel(), v.ravel()], axis=-1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, UNDISTORT_ITERATIONS, UNDISTORT_EPS)
    out = cv2.undistortPoints(pts, intr.matrix, np.asarray(intr.distortion), criteria=criteria)
    return np.asarray(out, dtype=np.float64).reshape(*u.shape, 2)


def _readonly(a: NDArray[Any]) -> NDArray[Any]:
    a.flags.writeable = False
    return a


@functools.lru_cache(maxsize=16)
def pixel_rays(intr: Intrinsics, *, corners: bool = False) -> NDArray[np.float64]:
    """Undistorted normalised rays (x, y) of every pixel centre, (H, W, 2), cached per intrinsics.

    With ``corners`` the rays of the pixel corners instead, (H + 1, W + 1, 2): entry [v, u] is
    the corner at (u - 0.5, v - 0.5).  The arrays are read-only (they are shared).
    """
    off = 0.5 if corners else 0.0
    n = 1 if corners else 0
    u, v = np.meshgrid(np.arange(intr.width + n, dtype=np.float64) - off,
                       np.arange(intr.height + n, dtype=np.float64) - off)
    return _readonly(_normalise(u, v, intr))


@functools.lru_cache(maxsize=16)
def _ray_extent(intr: Intrinsics) -> tuple[float, float]:
    """Largest |x| and |y| of the image's normalised rays (its field of view), with a margin."""
    rays = pixel_rays(intr, corners=True)
    return (float(np.abs(rays[..., 0]).max()) * FOV_MARGIN, float(np.abs(rays[..., 1]).max()) * FOV_MARGIN)


Vec = NDArray[np.float64]


def _project(x: Vec, y: Vec, z: Vec, intr: Intrinsics) -> tuple[Vec, Vec]:
    """Camera-frame points to pixel coordinates (u, v) with distortion; NaN behind the camera
    (z <= ``MIN_Z_M``) or, with distortion, far outside the field of view."""
    with np.errstate(divide="ignore", invalid="ignore"):
        zz = np.where(z > MIN_Z_M, z, np.nan)
        xn, yn = x / zz, y / zz
    if not intr.distortion:
        return xn * intr.fx + intr.cx, yn * intr.fy + intr.cy
    ex, ey = _ray_extent(intr)
    with np.errstate(invalid="ignore"):
        inside = (np.abs(xn) <= ex) & (np.abs(yn) <= ey)  # the polynomial folds back far outside
    u, v = np.full(len(x), np.nan), np.full(len(x), np.nan)
    if inside.any():
        obj = np.stack([xn[inside], yn[inside], np.ones(int(inside.sum()))], axis=-1)
        img, _ = cv2.projectPoints(obj.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), intr.matrix,
                                   np.asarray(intr.distortion))
        uv = np.asarray(img, dtype=np.float64).reshape(-1, 2)
        u[inside], v[inside] = uv[:, 0], uv[:, 1]
    return u, v


def _check_depth(depth: NDArray[Any], intr: Intrinsics, name: str) -> NDArray[np.float32]:
    d = np.asarray(depth)
    if d.ndim != 2 or d.dtype.kind != "f":
        raise ValidationError(name, describe(depth), "an (H, W) float array in metres")
    if d.shape != (intr.height, intr.width):
        raise ValidationError(name, f"shape {d.shape}",
                              f"the depth intrinsics' size {(intr.height, intr.width)}")
    return d.astype(np.float32, copy=False)


def to_z_depth(depth: NDArray[np.floating[Any]], intr: Intrinsics,
               model: DepthModel | str = DepthModel.Z) -> DepthImage:
    """Depth of ``model`` (metres, in the camera of ``intr``) as z-depth; undistorted rays."""
    try:
        m = DepthModel(model)
    except ValueError as err:
        raise ValidationError("depth_model", repr(model),
                              "one of " + ", ".join(x.value for x in DepthModel)) from err
    d = _check_depth(np.asarray(depth, dtype=np.float32), intr, "depth")
    if m is DepthModel.Z:
        return d
    if not intr.distortion:
        return radial_to_z(d, intr)
    rays = pixel_rays(intr)
    norm = np.sqrt(rays[..., 0] ** 2 + rays[..., 1] ** 2 + 1.0)
    return (d / norm).astype(np.float32)


@functools.lru_cache(maxsize=16)
def _flat_rays(intr: Intrinsics, corner: int) -> tuple[Vec, Vec]:
    """Flat (H * W) x and y rays of every pixel's centre (corner -1), top-left corner (0) or
    bottom-right corner (1); contiguous, read-only, cached."""
    if corner < 0:
        r = pixel_rays(intr)
    else:
        c = pixel_rays(intr, corners=True)
        r = c[:-1, :-1] if corner == 0 else c[1:, 1:]
    return (_readonly(np.ascontiguousarray(r[..., 0]).ravel()),
            _readonly(np.ascontiguousarray(r[..., 1]).ravel()))


def _moved(z: Vec, valid: NDArray[np.bool_], src: Intrinsics, dst: Intrinsics, t: Transform,
           corner: int) -> tuple[Vec, Vec, Vec]:
    """Depth pixels (flat ``valid`` mask, their z) along one ray of each pixel, moved into the
    target camera and projected: (target z, u, v).  Per component rather than (n, 3) @ R.T,
    which goes through BLAS threads and is much slower here."""
    rx, ry = _flat_rays(src, corner)
    x, y = rx[valid] * z, ry[valid] * z
    p = [t[i, 0] * x + t[i, 1] * y + t[i, 2] * z + t[i, 3] for i in range(3)]
    u, v = _project(p[0], p[1], p[2], dst)
    return p[2], u, v


def _pixel_span(a: NDArray[np.float64], b: NDArray[np.float64]
                ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """First and last (inclusive) target pixel whose centre lies in the footprint between a
    and b widened by ``FOOTPRINT_MARGIN_PX`` (so neighbours whose shared corner moved apart by
    depth noise still touch; the z-buffer settles the small overlap).  A footprint holding no
    centre (a finer depth than color image) takes the nearest one."""
    lo = np.minimum(a, b) - FOOTPRINT_MARGIN_PX
    hi = np.maximum(a, b) + FOOTPRINT_MARGIN_PX
    first, last = np.ceil(lo), np.ceil(hi) - 1
    nearest = np.floor(0.5 * (lo + hi) + 0.5)
    empty = last < first
    return (np.where(empty, nearest, first).astype(np.int64),
            np.where(empty, nearest, last).astype(np.int64))


def register_depth(depth: NDArray[np.floating[Any]], *, depth_intrinsics: Intrinsics,
                   color_intrinsics: Intrinsics, depth_to_color: NDArray[np.floating[Any]]
                   ) -> DepthImage:
    """Depth (metres, z in the depth camera; NaN/0 = none) as z-depth in the color image.

    Returns a (color H, color W) float32 image, NaN where no depth pixel lands (occlusion
    shadows, invalid depth, outside the depth camera's view).  The nearest surface wins.
    """
    d = _check_depth(depth, depth_intrinsics, "depth")
    t = validate_transform(depth_to_color)
    dst = color_intrinsics
    flat = d.ravel()
    valid = np.isfinite(flat) & (flat > 0)
    z = flat[valid].astype(np.float64)
    z0, ua, va = _moved(z, valid, depth_intrinsics, dst, t, 0)
    z1, ub, vb = _moved(z, valid, depth_intrinsics, dst, t, 1)
    zc = 0.5 * (z0 + z1)
    ok = np.isfinite(ua) & np.isfinite(va) & np.isfinite(ub) & np.isfinite(vb)
    x0, x1 = _pixel_span(ua[ok], ub[ok])
    y0, y1 = _pixel_span(va[ok], vb[ok])
    zc = zc[ok]
    x0, y0 = np.maximum(x0, 0), np.maximum(y0, 0)
    x1, y1 = np.minimum(x1, dst.width - 1), np.minimum(y1, dst.height - 1)
    nx = np.minimum(x1 - x0 + 1, MAX_FOOTPRINT_PX)
    ny = np.minimum(y1 - y0 + 1, MAX_FOOTPRINT_PX)
    keep = (nx > 0) & (ny > 0)
    x0, y0, nx, ny, zc = x0[keep], y0[keep], nx[keep], ny[keep], zc[keep]
    buf = np.full(dst.width * dst.height, np.inf)
    for dy in range(int(ny.max(initial=0))):
        for dx in range(int(nx.max(initial=0))):
            sel = (dx < nx) & (dy < ny)
            np.minimum.at(buf, (y0[sel] + dy) * dst.width + x0[sel] + dx, zc[sel])
    buf[np.isinf(buf)] = np.nan
    return buf.reshape(dst.height, dst.width).astype(np.float32)


def register_color(color: NDArray[np.uint8], depth: NDArray[np.floating[Any]], *,
                   depth_intrinsics: Intrinsics, color_intrinsics: Intrinsics,
                   depth_to_color: NDArray[np.floating[Any]]) -> tuple[ColorImage, NDArray[np.bool_]]:
    """The color image resampled into the depth image (bilinear), and where it is valid.

    Depth pixels without depth, outside the color view, or hidden from the color camera by a
    nearer surface (tested against :func:`register_depth`'s z-buffer) are black and invalid.
    """
    c = np.asarray(color)
    w, h = color_intrinsics.width, color_intrinsics.height
    if c.dtype != np.uint8 or c.ndim != 3 or c.shape[:2] != (h, w):
        raise ValidationError("color", describe(color), f"an (H, W, 3) uint8 image of {w}x{h}")
    d = _check_depth(depth, depth_intrinsics, "depth")
    t = validate_transform(depth_to_color)
    flat = d.ravel()
    valid = np.isfinite(flat) & (flat > 0)
    zc, u, v = _moved(flat[valid].astype(np.float64), valid, depth_intrinsics, color_intrinsics, t, -1)
    with np.errstate(invalid="ignore"):
        xi, yi = np.rint(u), np.rint(v)
        inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)  # False for NaN
    zbuf = register_depth(d, depth_intrinsics=depth_intrinsics, color_intrinsics=color_intrinsics,
                          depth_to_color=t)
    zi = zbuf[yi[inside].astype(np.intp), xi[inside].astype(np.intp)]
    tol = np.maximum(OCCLUSION_ABS_M, OCCLUSION_REL * zc[inside])
    seen = np.zeros(len(zc), dtype=bool)
    seen[inside] = ~(zi < zc[inside] - tol)  # NaN z-buffer (should not happen) counts as seen
    idx = np.flatnonzero(valid)[seen]
    map_x = np.full(d.size, -1.0, dtype=np.float32)
    map_y = np.full(d.size, -1.0, dtype=np.float32)
    map_x[idx], map_y[idx] = u[seen], v[seen]
    out = cv2.remap(np.ascontiguousarray(c), map_x.reshape(d.shape), map_y.reshape(d.shape),
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
    valid_out = np.zeros(d.shape, dtype=bool)
    valid_out.ravel()[idx] = True  # a view: d.shape is C-contiguous
    out[~valid_out] = 0
    return np.asarray(out, dtype=np.uint8), valid_out


@dataclass(frozen=True, slots=True)
class EdgeAlignment:
    """How well depth discontinuities line up with color edges.

    score: fraction of depth-edge pixels within ``tolerance_px`` of a color (Canny) edge;
    chamfer_px: their mean distance to the nearest color edge (capped at
    ``EDGE_DISTANCE_CAP_PX``); edge_pixels: how many depth-edge pixels were tested.
    """

    score: float
    chamfer_px: float
    edge_pixels: int
    tolerance_px: float


def _fill_far(depth: DepthImage) -> DepthImage:
    """Holes filled with the farthest valid 3x3 neighbour, a few passes (for edge finding)."""
    d = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(HOLE_FILL_PASSES):
        grown = cv2.dilate(d, kernel)
        d = np.where(d > 0, d, grown)
    return d


def depth_edges(depth: NDArray[np.floating[Any]]) -> NDArray[np.bool_]:
    """Foreground pixels of depth discontinuities (their 4-neighbour, or the surface beyond a
    hole, is farther by more than ``EDGE_JUMP_ABS_M`` and ``EDGE_JUMP_REL`` of the depth)."""
    d = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    f = _fill_far(d)
    edge = np.zeros(d.shape, dtype=bool)
    z = np.where(valid, d, np.inf)
    thr = np.maximum(EDGE_JUMP_ABS_M, EDGE_JUMP_REL * z)
    for axis in (0, 1):
        for shift in (1, -1):
            nb = np.roll(f, shift, axis=axis)
            edge |= valid & (nb > 0) & (nb - z > thr)
    edge[[0, -1], :] = False
    edge[:, [0, -1]] = False
    return edge


def color_edges(color_bgr: NDArray[np.uint8]) -> NDArray[np.bool_]:
    """Canny edges of the blurred gray image."""
    gray = cv2.cvtColor(np.ascontiguousarray(color_bgr), cv2.COLOR_BGR2GRAY)
    gray = cv2.GaussianBlur(gray, (BLUR_KSIZE, BLUR_KSIZE), 0)
    return np.asarray(cv2.Canny(gray, CANNY_LOW, CANNY_HIGH) > 0)


def edge_alignment(depth: NDArray[np.floating[Any]], color_bgr: NDArray[np.uint8], *,
                   tolerance_px: float = EDGE_TOLERANCE_PX) -> EdgeAlignment:
    """Score depth-edge / color-edge alignment of a depth image in the color image's pixels."""
    d = np.asarray(depth)
    if d.shape != np.asarray(color_bgr).shape[:2]:
        raise ValidationError("depth", f"shape {d.shape}", f"the color image's {color_bgr.shape[:2]}")
    de = depth_edges(d)
    ce = color_edges(color_bgr)
    dist = cv2.distanceTransform((~ce).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    at = np.asarray(dist, dtype=np.float64)[de]
    if len(at) == 0:
        return EdgeAlignment(math.nan, math.nan, 0, tolerance_px)
    return EdgeAlignment(float(np.mean(at <= tolerance_px)),
                         float(np.mean(np.minimum(at, EDGE_DISTANCE_CAP_PX))), len(at), tolerance_px)
