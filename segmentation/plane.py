"""The dominant support plane (table, floor or wall) of a depth image, found robustly.

RANSAC over a grid sample of valid depth points, every hypothesis scored at once
(vectorised), refined by least squares on its inliers.  A plane found in the previous
frame is reused while it still fits, so a video costs one scoring pass a frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError
from segmentation.frame import Intrinsics

__all__ = ["Plane", "PlaneSettings", "find_backdrop", "find_plane", "fit_plane_lsq", "height_map",
           "plane_tolerance"]

_DEGENERATE = 1e-9  # cross products smaller than this come from (nearly) collinear samples
_REFINE_ROUNDS = 2  # least-squares refinements of the RANSAC winner
_EXTENT_PERCENTILE = 5.0  # a backdrop's extent is measured between these percentiles
_BACKDROP_DENSER = 3  # the backdrop search samples this much denser (walls may be thin strips)
_MAX_BEHIND = 0.05  # a backdrop has at most this fraction of the points above the table behind it
_COVERAGE_BIN_M = 0.05  # a backdrop's coverage is counted in bins this wide along it


@dataclass(frozen=True, slots=True, kw_only=True)
class PlaneSettings:
    """Settings of the support-plane search."""

    sample_step: int = 6
    """Grid stride (pixels at working resolution) of the points RANSAC sees; smaller is slower."""
    iterations: int = 64
    """RANSAC hypotheses; more finds small planes more reliably and costs linearly."""
    backdrop_iterations: int = 32
    """Hypotheses of the wall search (two points each, so fewer are needed); more finds thin
    strips of wall more reliably and costs linearly."""
    tolerance_m: float = 0.008
    """Inlier distance at zero range; plus the sensor-noise term below."""
    noise_k: float = 0.0045
    """Noise term, metres per m² of depth (3 sigma of a Kinect-class sensor: 1.5 mm at 1 m)."""
    min_inlier_fraction: float = 0.15
    """A plane must hold this fraction of valid points, else there is no plane in view."""
    reuse_fraction: float = 0.85
    """Reuse the previous plane while it keeps this fraction of its inlier share; lower reuses
    longer (cheaper) but follows a moving camera later."""
    score_points: int = 1000
    """Points each RANSAC hypothesis is scored on (the winner is refined on all)."""
    seed: int = 0
    """RANSAC seed: the same frame gives the same plane."""

    def __post_init__(self) -> None:
        if self.sample_step < 1:
            raise ValidationError("plane.sample_step", self.sample_step, "an integer >= 1")
        for name in ("iterations", "backdrop_iterations"):
            if getattr(self, name) < 1:
                raise ValidationError(f"plane.{name}", getattr(self, name), "an integer >= 1")
        if self.tolerance_m <= 0 or self.noise_k < 0:
            raise ValidationError("plane.tolerance_m", (self.tolerance_m, self.noise_k),
                                  "tolerance_m > 0 and noise_k >= 0")
        for name in ("min_inlier_fraction", "reuse_fraction"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                raise ValidationError(f"plane.{name}", v, "0 < f <= 1")


@dataclass(frozen=True, slots=True)
class Plane:
    """Plane n·p + d = 0 in the camera frame, unit n oriented so the camera side is positive."""

    normal: tuple[float, float, float]
    offset: float
    inlier_fraction: float
    reused: bool = False

    def signed_distance(self, points: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
        """Height of camera-frame points (n, 3) above the plane (positive on the camera side)."""
        return np.asarray(np.asarray(points, np.float64) @ np.asarray(self.normal) + self.offset,
                          np.float64)


def plane_tolerance(z: NDArray[np.floating[Any]], s: PlaneSettings) -> NDArray[np.float32]:
    """Inlier tolerance at depth ``z``: ``tolerance_m + noise_k * z²``."""
    zz = np.asarray(z, np.float32)
    return (np.float32(s.tolerance_m) + np.float32(s.noise_k) * zz * zz).astype(np.float32, copy=False)


def _grid_points(depth: NDArray[np.float32], intr: Intrinsics, step: int,
                 valid: NDArray[np.bool_]) -> NDArray[np.float64]:
    off = step // 2
    z = depth[off::step, off::step]
    ok = valid[off::step, off::step]
    vs, us = np.nonzero(ok)
    return intr.deproject((us * step + off).astype(np.float64), (vs * step + off).astype(np.float64),
                          z[vs, us])


def _fit_lsq(points: NDArray[np.float64], keep: NDArray[np.bool_]) -> tuple[NDArray[np.float64], float]:
    """Least-squares plane of ``points[keep]``: the scatter matrix's least eigenvector."""
    sel = points.compress(keep, axis=0)
    centre = sel.mean(axis=0)
    scatter = sel.T @ sel - len(sel) * np.outer(centre, centre)
    _, vecs = np.linalg.eigh(scatter)
    n = vecs[:, 0]
    d = -float(n @ centre)
    if d < 0:
        n, d = -n, -d
    return n, d


def fit_plane_lsq(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """The least-squares plane (unit n, d with n·p + d = 0, d >= 0) of points (n, 3)."""
    return _fit_lsq(points, np.ones(len(points), bool))


def _orient(n: NDArray[np.float64], d: float) -> tuple[NDArray[np.float64], float]:
    return (n, d) if d >= 0 else (-n, -d)


def _score(points: NDArray[np.float64], tol: NDArray[np.float32], n: NDArray[np.float64],
           d: float) -> NDArray[np.bool_]:
    return np.asarray(np.abs(points @ n + d) < tol)


def find_plane(
    depth: NDArray[np.float32], intr: Intrinsics, valid: NDArray[np.bool_], *,
    settings: PlaneSettings | None = None, prior: Plane | None = None,
) -> Plane | None:
    """The dominant plane of ``depth`` (metres) over ``valid`` pixels, or None if there is none."""
    s = settings or PlaneSettings()
    pts = _grid_points(depth, intr, s.sample_step, valid)
    m = len(pts)
    if m < 3 * max(1, int(1 / s.min_inlier_fraction)):
        return None
    tol = plane_tolerance(pts[:, 2], s)
    if prior is not None:
        n0 = np.asarray(prior.normal)
        inl = _score(pts, tol, n0, prior.offset)
        frac = float(inl.mean())
        if frac >= max(s.min_inlier_fraction, s.reuse_fraction * prior.inlier_fraction):
            n, d = _fit_lsq(pts, inl)
            frac = float(_score(pts, tol, n, d).mean())
            return Plane((float(n[0]), float(n[1]), float(n[2])), d, frac, reused=True)
    return _ransac(pts, tol, s, min_count=s.min_inlier_fraction * m)


def _ransac(pts: NDArray[np.float64], tol: NDArray[np.float32], s: PlaneSettings, *,
            min_count: float, upright: NDArray[np.float64] | None = None,
            iterations: int | None = None) -> Plane | None:
    """Best plane of ``pts`` by RANSAC (hypotheses scored at once), refined by least squares.

    With ``upright`` (a unit normal of the support), hypotheses are planes containing that
    direction (walls): two points each, so thin strips of wall still give good normals, and
    points behind a hypothesis count against it (a wall has the room in front of it).
    """
    m = len(pts)
    rng = np.random.default_rng(s.seed)
    idx = rng.integers(0, m, size=(iterations or s.iterations, 3))
    p0, p1, p2 = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    normals = np.cross(p1 - p0, p2 - p0) if upright is None else np.cross(p1 - p0, upright[None, :])
    norms = np.linalg.norm(normals, axis=1)
    good = norms > _DEGENERATE
    if not good.any():
        return None
    normals = normals[good] / norms[good, None]
    offsets = -np.einsum("ij,ij->i", normals, p0[good])
    flip = offsets < 0  # the camera side positive, so "behind" means the same for every hypothesis
    normals[flip] *= -1.0
    offsets[flip] *= -1.0
    sub = rng.permutation(m)[: s.score_points] if m > s.score_points else np.arange(m)
    signed = pts[sub] @ normals.T + offsets[None, :]  # (m', k)
    counts = (np.abs(signed) < tol[sub, None]).sum(axis=0)
    if upright is not None:  # a backdrop: penalise hypotheses with points behind them
        counts = counts - (signed < -tol[sub, None]).sum(axis=0)
    best = int(np.argmax(counts))
    if counts[best] < min_count * len(sub) / m:
        return None
    n, d = _orient(normals[best], float(offsets[best]))
    for _ in range(_REFINE_ROUNDS):  # least squares on inliers, re-score
        inl = _score(pts, tol, n, d)
        if inl.sum() < 3:
            return None
        n, d = _fit_lsq(pts, inl)
    inl = _score(pts, tol, n, d)
    if inl.sum() < min_count:
        return None
    return Plane((float(n[0]), float(n[1]), float(n[2])), d, float(inl.mean()))


def find_backdrop(
    depth: NDArray[np.float32], intr: Intrinsics, mask: NDArray[np.bool_], support: Plane, *,
    settings: PlaneSettings | None = None, min_points: int, min_extent_m: float, max_cos: float,
    min_coverage: float = 0.0,
) -> Plane | None:
    """A wall-like plane among ``mask`` pixels: nearly perpendicular to ``support``, with at
    least ``min_points`` sampled inliers spanning ``min_extent_m`` along the support."""
    s = settings or PlaneSettings()
    pts = _grid_points(depth, intr, max(1, s.sample_step // _BACKDROP_DENSER), mask)
    if len(pts) < max(3, min_points):
        return None
    tol = plane_tolerance(pts[:, 2], s)
    ns = np.asarray(support.normal)
    plane = _ransac(pts, tol, s, min_count=float(min_points), upright=ns,
                    iterations=s.backdrop_iterations)
    if plane is None:
        return None
    n = np.asarray(plane.normal)
    if abs(float(n @ ns)) > max_cos:
        return None
    behind = pts @ n + plane.offset < -tol  # a wall has (almost) nothing behind it
    if behind.mean() > _MAX_BEHIND:
        return None
    along = np.cross(ns, n)
    along /= max(float(np.linalg.norm(along)), _DEGENERATE)
    proj = pts.compress(_score(pts, tol, n, plane.offset), axis=0) @ along
    lo, hi = np.percentile(proj, [_EXTENT_PERCENTILE, 100 - _EXTENT_PERCENTILE])
    if float(hi - lo) < min_extent_m:
        return None
    # a wall is one surface: its inliers fill its extent; objects that happen to stand in a
    # row leave gaps between them
    inside = proj[(proj >= lo) & (proj <= hi)]
    n_bins = max(1, math.ceil(float(hi - lo) / _COVERAGE_BIN_M))
    filled = np.unique(np.minimum(((inside - lo) / _COVERAGE_BIN_M).astype(np.int64), n_bins - 1))
    return plane if len(filled) >= min_coverage * n_bins else None


def height_map(depth: NDArray[np.float32], intr: Intrinsics, plane: Plane) -> NDArray[np.float32]:
    """Per-pixel height above ``plane`` (metres, NaN where depth is NaN), vectorised.

    height = z * (n · (xn, yn, 1)) + d, with (xn, yn) the normalised ray of each pixel.
    """
    nx, ny, nz = plane.normal
    h, w = depth.shape
    xn = ((np.arange(w, dtype=np.float32) - np.float32(intr.cx)) / np.float32(intr.fx))
    yn = ((np.arange(h, dtype=np.float32) - np.float32(intr.cy)) / np.float32(intr.fy))
    a = np.float32(nx) * xn[None, :] + (np.float32(ny) * yn[:, None] + np.float32(nz))
    return (depth * a + np.float32(plane.offset)).astype(np.float32, copy=False)
