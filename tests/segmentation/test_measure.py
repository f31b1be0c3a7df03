from __future__ import annotations

import math

import numpy as np
import pytest

from segmentation.core.errors import ValidationError
from segmentation.frame import Frame, Intrinsics
from segmentation.measure import DepthStatistic, MeasureSettings, measure
from segmentation.regions import Regions

INTR = Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)


def per_pixel_reference(depth: np.ndarray, labels: np.ndarray, n: int, intr: Intrinsics,
                        lo: float, hi: float) -> list[tuple[float, float, float, float]]:
    """The original's approach: a Python loop over pixels (median depth, mean pixel)."""
    out = []
    for i in range(1, n + 1):
        zs, us, vs = [], [], []
        for v in range(depth.shape[0]):
            for u in range(depth.shape[1]):
                z = float(depth[v, u])
                if labels[v, u] == i and lo <= z <= hi:
                    zs.append(z)
                    us.append(u)
                    vs.append(v)
        z = float(np.median(zs))
        x = (sum(us) / len(us) - intr.cx) / intr.fx * z
        y = (sum(vs) / len(vs) - intr.cy) / intr.fy * z
        out.append((x, y, z, math.sqrt(x * x + y * y + z * z)))
    return out


def _scene() -> tuple[Frame, Regions]:
    rng = np.random.default_rng(3)
    depth = np.full((480, 640), 2.0, np.float32) + rng.normal(0, 0.005, (480, 640)).astype(np.float32)
    labels = np.zeros((480, 640), np.int32)
    labels[100:160, 50:130] = 1
    depth[100:160, 50:130] = 1.2 + rng.normal(0, 0.003, (60, 80))
    labels[300:420, 400:460] = 2
    depth[300:420, 400:460] = 0.9
    depth[300:340, 400:460] = np.nan  # holes
    depth[340:345, 400:460] = 0.1  # below range
    labels[10:20, 600:630] = 3
    depth[10:20, 600:630] = np.nan  # no valid depth at all
    frame = Frame(np.zeros((480, 640, 3), np.uint8), depth, INTR)
    return frame, Regions.from_labels(labels, valid=frame.valid_depth(), margin=0, preset="t")


def test_measure_matches_per_pixel_loop() -> None:
    frame, regions = _scene()
    s = MeasureSettings(min_depth_m=0.3, max_depth_m=8.0)
    m = measure(frame, regions, settings=s)
    sub = slice(80, 440), slice(30, 480)  # the loop is slow: run it on a crop holding regions 1-2
    ref = per_pixel_reference(frame.depth[sub], regions.labels[sub], 2,
                              Intrinsics(500, 500, 320 - 30, 240 - 80, 450, 360), 0.3, 8.0)
    for i in range(2):
        np.testing.assert_allclose(m.xyz_m[i], ref[i][:3], rtol=1e-6, atol=1e-9)
        assert m.distance_m[i] == pytest.approx(ref[i][3], rel=1e-6)
    assert m.valid_count.tolist()[:2] == [4800, 60 * 75]
    assert m.valid_fraction[1] == pytest.approx(75 / 120)
    assert math.isnan(m.distance_m[2]) and m.valid_count[2] == 0


def test_statistics_differ_as_documented() -> None:
    depth = np.full((4, 10), np.nan, np.float32)
    depth[0, :] = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0, 3.0, 7.0]
    labels = np.zeros((4, 10), np.int32)
    labels[0, :] = 1
    intr = Intrinsics(10, 10, 0, 0, 10, 4)
    frame = Frame(np.zeros((4, 10, 3), np.uint8), depth, intr)
    regions = Regions.from_labels(labels, valid=frame.valid_depth(), margin=0, preset="t")
    def z(stat: str, **kw: float) -> float:
        settings = MeasureSettings(statistic=DepthStatistic(stat), **kw)
        return float(measure(frame, regions, settings=settings).depth_m[0])
    assert z("median") == 1.0
    assert z("trimmed_mean", trim_fraction=0.2) == pytest.approx(np.mean([1, 1, 1, 1, 1, 2]))
    assert z("minimum", minimum_percentile=0.0) == 1.0
    assert z("median", max_depth_m=1.5) == 1.0
    assert z("median", min_depth_m=1.5) == pytest.approx(3.0)


def test_distance_is_euclidean_not_z() -> None:
    depth = np.full((480, 640), 1.0, np.float32)
    labels = np.zeros((480, 640), np.int32)
    labels[0:10, 0:10] = 1  # far off-axis: distance > z
    frame = Frame(np.zeros((480, 640, 3), np.uint8), depth, INTR)
    m = measure(frame, Regions.from_labels(labels, valid=None, margin=0, preset="t"))
    x, y = (4.5 - 320) / 500, (4.5 - 240) / 500
    assert m.depth_m[0] == 1.0
    assert m.distance_m[0] == pytest.approx(math.sqrt(x * x + y * y + 1))


def test_measure_validation() -> None:
    frame, _ = _scene()
    with pytest.raises(ValidationError, match="max_depth_m: got 0.2"):
        MeasureSettings(min_depth_m=0.3, max_depth_m=0.2)
    with pytest.raises(ValidationError, match="trim_fraction"):
        MeasureSettings(trim_fraction=0.5)
    with pytest.raises(ValidationError, match=r"regions: got label image of shape \(4, 4\)"):
        measure(frame, Regions.empty((4, 4)))
    empty = measure(frame, Regions.empty((480, 640)))
    assert len(empty) == 0 and empty.xyz_m.shape == (0, 3)
