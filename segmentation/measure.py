"""3D measurement of regions from the depth image and intrinsics, vectorised over pixels.

For each region: a depth statistic over its valid depth pixels (median by default), the
3D point by pinhole deprojection of the region's mean valid pixel at that depth, the
distance from the camera (Euclidean norm of that point, the original's definition), the
z-depth, and the count and fraction of valid pixels.  No per-pixel Python loop: pixels
of each region are taken from its bounding box at once with numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.arrays import read_only_view
from segmentation.core.errors import ValidationError, describe
from segmentation.frame import Frame
from segmentation.regions import Regions

__all__ = ["DepthStatistic", "MeasureSettings", "Measurements", "measure"]

_SPREAD_PERCENTILE = 5.0  # the depth extent is measured between these percentiles (noise-robust)
_MIN_SPREAD_PIXELS = 5  # fewer valid pixels give no depth extent


class DepthStatistic(StrEnum):
    """How a region's depth pixels become one depth."""

    MEDIAN = "median"  # robust to edge pixels and holes; the default
    TRIMMED_MEAN = "trimmed_mean"  # mean of the central quantiles; smoother over time than median
    MINIMUM = "minimum"  # nearest surface (a low percentile, not the raw minimum, to survive noise)


@dataclass(frozen=True, slots=True, kw_only=True)
class MeasureSettings:
    """Settings of the measurement stage."""

    statistic: DepthStatistic = DepthStatistic.MEDIAN
    """Depth statistic; median is robust, trimmed mean smoother, minimum the nearest surface."""
    min_depth_m: float = 0.3
    """Depths below this are ignored; raise it to drop sensor near-range garbage."""
    max_depth_m: float = 8.0
    """Depths beyond this are ignored; lower it to drop far, noisy readings."""
    trim_fraction: float = 0.2
    """Trimmed mean drops this fraction at each end; more is more robust, less uses more data."""
    minimum_percentile: float = 2.0
    """The ``minimum`` statistic is this percentile; 0 is the raw minimum, noise-prone."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "statistic", DepthStatistic(self.statistic))
        if not (math.isfinite(self.min_depth_m) and self.min_depth_m >= 0):
            raise ValidationError("min_depth_m", self.min_depth_m, "a finite number >= 0")
        if not (math.isfinite(self.max_depth_m) and self.max_depth_m > self.min_depth_m):
            raise ValidationError("max_depth_m", self.max_depth_m, f"a finite number > min_depth_m "
                                  f"({self.min_depth_m})")
        if not 0.0 <= self.trim_fraction < 0.5:
            raise ValidationError("trim_fraction", self.trim_fraction, "0 <= f < 0.5")
        if not 0.0 <= self.minimum_percentile < 50.0:
            raise ValidationError("minimum_percentile", self.minimum_percentile, "0 <= p < 50")


@dataclass(frozen=True, slots=True)
class Measurements:
    """Per-region 3D measurements, n first.  NaN where a region has no valid depth.

    depth_m: (n,) the depth statistic (z, metres); xyz_m: (n, 3) camera-frame point
    (x right, y down, z forward); distance_m: (n,) ||xyz||; valid_count: (n,) valid depth
    pixels used; valid_fraction: (n,) valid_count / area; extent_m: (n, 3) approximate
    metric size — box width and height at the region's depth, and the 5-95 percentile spread
    of its depths.
    """

    depth_m: NDArray[np.float64]
    xyz_m: NDArray[np.float64]
    distance_m: NDArray[np.float64]
    valid_count: NDArray[np.int64]
    valid_fraction: NDArray[np.float64]
    extent_m: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        n = len(self.depth_m)
        for name, arr, shape in (("depth_m", self.depth_m, (n,)), ("xyz_m", self.xyz_m, (n, 3)),
                                 ("distance_m", self.distance_m, (n,)),
                                 ("valid_count", self.valid_count, (n,)),
                                 ("valid_fraction", self.valid_fraction, (n,)),
                                 ("extent_m", self.extent_m if self.extent_m is not None
                                  else np.full((n, 3), np.nan), (n, 3))):
            if not isinstance(arr, np.ndarray) or arr.shape != shape:
                raise ValidationError(name, describe(arr), f"an array of shape {shape}")
            object.__setattr__(self, name, read_only_view(arr))

    def __len__(self) -> int:
        return len(self.depth_m)


def _statistic(d: NDArray[np.float32], s: MeasureSettings, *, spread: bool) -> tuple[float, float]:
    """The configured statistic of one region's valid depths (non-empty), and (with
    ``spread``) their spread between the ``_SPREAD_PERCENTILE`` percentiles, else NaN."""
    m = len(d)
    spread = spread and m >= _MIN_SPREAD_PIXELS
    lo_k = int((m - 1) * _SPREAD_PERCENTILE / 100.0)
    hi_k = m - 1 - lo_k
    if s.statistic is DepthStatistic.MEDIAN:  # one partition for median (and spread)
        ks = {(m - 1) // 2, m // 2} | ({lo_k, hi_k} if spread else set())
        part = np.partition(d, sorted(ks))
        z = 0.5 * (float(part[(m - 1) // 2]) + float(part[m // 2]))
    else:
        part = np.sort(d)
        if s.statistic is DepthStatistic.MINIMUM:
            z = float(part[int(np.floor((m - 1) * s.minimum_percentile / 100.0))])
        else:
            cut = int(np.floor(m * s.trim_fraction))
            z = float(part[cut:m - cut].astype(np.float64).mean())
    return z, (float(part[hi_k]) - float(part[lo_k]) if spread else float("nan"))


def measure(frame: Frame, regions: Regions, *, settings: MeasureSettings | None = None,
            with_extent: bool = False) -> Measurements:
    """Measure every region of ``regions`` in ``frame`` (see the module docstring).

    ``with_extent`` also estimates each region's metric size (``extent_m``; NaN otherwise),
    which costs a little more per region.

    Each region is measured inside its bounding box only, so the cost follows the objects'
    size, not the image's.
    """
    s = settings or MeasureSettings()
    if regions.shape != frame.shape:
        raise ValidationError("regions", f"label image of shape {regions.shape}",
                              f"the frame's shape {frame.shape}")
    n = len(regions)
    z = np.full(n, np.nan)
    uv = np.full((n, 2), np.nan)
    counts = np.zeros(n, np.int64)
    spread = np.full(n, np.nan)
    lo, hi = np.float32(s.min_depth_m), np.float32(s.max_depth_m)
    for i, (x, y, w, h) in enumerate(regions.boxes.tolist()):  # per region, never per pixel
        d = frame.depth[y:y + h, x:x + w]
        ok = cv2.inRange(d, float(lo), float(hi))  # 255 inside [lo, hi]; NaN is outside
        sel = (regions.labels[y:y + h, x:x + w] == i + 1) & (ok > 0)
        mom = cv2.moments(sel.view(np.uint8), binaryImage=True)  # count and centroid, one C pass
        if mom["m00"] == 0:
            continue
        counts[i] = round(mom["m00"])
        z[i], spread[i] = _statistic(d[sel], s, spread=with_extent)
        uv[i] = (mom["m10"] / mom["m00"] + x, mom["m01"] / mom["m00"] + y)
    xyz = frame.intrinsics.deproject(uv[:, 0], uv[:, 1], z).reshape(n, 3)
    dist = np.linalg.norm(xyz, axis=1)
    frac = counts / np.maximum(regions.areas, 1)
    k = frame.intrinsics
    wh = regions.boxes[:, 2:4].astype(np.float64)
    extent = np.stack([wh[:, 0] * z / k.fx, wh[:, 1] * z / k.fy, spread], axis=1).reshape(n, 3)
    return Measurements(z, xyz, dist, counts, frac.astype(np.float64), extent)
