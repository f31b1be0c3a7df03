"""Footprints of 3D components on the plane perpendicular to 'up', and supports' extents
there (convex hulls): what :mod:`segmentation.objects3d` ties components with."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.supports import Support

__all__ = ["FOOT_STEP", "Footprints", "inside_hull", "plane_axes"]

FOOT_STEP = 2  # footprints and centroids are taken on every second pixel in each direction


def plane_axes(up: NDArray[np.float64]) -> NDArray[np.float64]:
    """Two unit axes (2, 3) spanning the plane perpendicular to ``up``."""
    a = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = np.cross(up, a)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(up, e1)])


class Footprints:
    """Component pixels on the plane perpendicular to 'up' (every ``FOOT_STEP``-th pixel:
    footprints are coarse), and each support's extent there, computed once."""

    def __init__(self, points: NDArray[np.float32], height: NDArray[np.float32],
                 comp: NDArray[np.int32], n: int, supports: list[Support],
                 up: NDArray[np.float64]) -> None:
        self.axes = plane_axes(up).astype(np.float32)
        self.points = points.reshape(-1, 3)
        sub = np.zeros(comp.shape, bool)
        sub[::FOOT_STEP, ::FOOT_STEP] = True
        flat = comp.ravel()
        idx = np.flatnonzero((flat > 0) & sub.ravel())
        ab = self.points[idx] @ self.axes.T  # plane coordinates (m)
        ok = np.isfinite(ab).all(axis=1)
        self.ab, idx = ab[ok], idx[ok]
        self.comp = flat[idx].astype(np.int64)
        self.height = height.ravel()[idx]
        self.n = n
        self.lowest = min(sup.level for sup in supports)
        self._hulls: dict[int, NDArray[np.float32] | None] = {}

    def hull(self, sup: Support) -> NDArray[np.float32] | None:
        """The support's extent: the convex hull of its points, with the camera's foot when it
        is the lowest support (that runs on under the camera, which stands on it)."""
        key = id(sup)
        if key not in self._hulls:
            # a plane's points map to it by a projective map, which keeps convex hulls: the
            # hull of the support's image outline, its vertices taken to the plane, is its extent
            contours, _ = cv2.findContours(sup.mask.view(np.uint8), cv2.RETR_EXTERNAL,
                                           cv2.CHAIN_APPROX_SIMPLE)
            pts = np.zeros((0, 3), np.float32)
            if contours:
                outline = np.asarray(cv2.convexHull(np.concatenate(contours)), np.int64).reshape(-1, 2)
                width = sup.mask.shape[1]
                pts = self.points[outline[:, 1] * width + outline[:, 0]]
            pts = pts[np.isfinite(pts).all(axis=1)]
            hull = None
            if len(pts) >= 3:
                foot = (pts @ self.axes.T).astype(np.float32)
                if sup.level == self.lowest:
                    foot = np.concatenate([foot, np.zeros((1, 2), np.float32)])
                hull = np.asarray(cv2.convexHull(foot), np.float32)
            self._hulls[key] = hull
        return self._hulls[key]

    def centroids(self, sel: NDArray[np.bool_]) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                         NDArray[np.int64]]:
        """Per component: the mean plane coordinates of its selected pixels, and their count."""
        c = self.comp[sel]
        cnt = np.bincount(c, minlength=self.n)
        safe = np.maximum(cnt, 1)
        return (np.bincount(c, weights=self.ab[sel, 0], minlength=self.n) / safe,
                np.bincount(c, weights=self.ab[sel, 1], minlength=self.n) / safe, cnt)


def inside_hull(hull: NDArray[np.float32] | None, ca: NDArray[np.float64], cb: NDArray[np.float64],
            cand: NDArray[np.int64], margin: float = 0.0) -> NDArray[np.int64]:
    """The candidates whose centroid lies in the convex ``hull``, or within ``margin`` of it
    (on the inner side of every edge's line, less the margin; vectorised)."""
    if hull is None or len(cand) == 0:
        return np.zeros(0, np.int64)
    v = hull.reshape(-1, 2).astype(np.float64)
    e = np.roll(v, -1, axis=0) - v  # (m, 2) edges
    length = np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-12)[:, None]
    px, py = ca[cand][None, :] - v[:, :1], cb[cand][None, :] - v[:, 1:]  # (m, k)
    side = (e[:, :1] * py - e[:, 1:] * px) / length  # signed distance to each edge's line
    inside = (side >= -margin).all(axis=0) | (side <= margin).all(axis=0)
    return cand[inside]
