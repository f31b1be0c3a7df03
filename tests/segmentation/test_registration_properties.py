"""Properties of the registration: identity extrinsics leave depth (and color) where it was,
and a shifted camera sees a fronto-parallel wall at the same depth, moved by f * t / z pixels."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from segmentation.frame import Intrinsics
from segmentation.registration import register_color, register_depth

FAST = settings(max_examples=40, deadline=None)


@st.composite
def intrinsics(draw: st.DrawFn, *, distorted: bool = True) -> Intrinsics:
    """A camera of at most ~100 degrees across (the focal length at least 0.6 x the larger
    side, the principal point near the centre), with mild distortion or none."""
    w, h = draw(st.integers(2, 40)), draw(st.integers(2, 30))
    f = draw(st.floats(0.6, 1.5)) * max(w, h)
    dist: tuple[float, ...] = ()
    if distorted and draw(st.booleans()):
        dist = tuple(draw(st.floats(-b, b)) for b in (0.1, 0.02, 0.002, 0.002, 0.005))
    off = draw(st.floats(-0.05, 0.05))
    return Intrinsics(f, f * draw(st.floats(0.95, 1.05)), (w - 1) / 2 + off * w,
                      (h - 1) / 2 + off * h, w, h, dist)


def _depth(intr: Intrinsics, seed: int, holes: float) -> np.ndarray:
    """Any depth in 0.2-8 m, with holes as NaN or 0."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.2, 8.0, (intr.height, intr.width)).astype(np.float32)
    d[rng.random(d.shape) < holes] = np.nan
    d[rng.random(d.shape) < holes / 2] = 0.0
    return d


@FAST
@given(intr=intrinsics(), seed=st.integers(0, 2**32 - 1), holes=st.floats(0, 0.5))
def test_identity_extrinsics_leave_depth_where_it_was(intr: Intrinsics, seed: int,
                                                      holes: float) -> None:
    d = _depth(intr, seed, holes)
    out = register_depth(d, depth_intrinsics=intr, color_intrinsics=intr, depth_to_color=np.eye(4))
    expected = np.where(d > 0, d, np.nan)  # 0 = no reading: NaN out
    np.testing.assert_array_equal(out, expected)


@FAST
@given(intr=intrinsics(), seed=st.integers(0, 2**32 - 1), holes=st.floats(0, 0.5))
def test_identity_extrinsics_leave_color_where_it_was(intr: Intrinsics, seed: int,
                                                      holes: float) -> None:
    d = _depth(intr, seed, holes)
    color = np.random.default_rng(seed + 1).integers(0, 256, (intr.height, intr.width, 3), np.uint8)
    out, valid = register_color(color, d, depth_intrinsics=intr, color_intrinsics=intr,
                                depth_to_color=np.eye(4))
    seen = np.isfinite(d) & (d > 0)
    np.testing.assert_array_equal(valid, seen)
    np.testing.assert_array_equal(out, np.where(seen[..., None], color, 0))


@FAST
@given(intr=intrinsics(distorted=False), z=st.floats(0.5, 5.0), shift_px=st.integers(-6, 6))
def test_a_wall_seen_from_a_shifted_camera_keeps_its_depth_and_moves(intr: Intrinsics, z: float,
                                                                      shift_px: int) -> None:
    # the color camera sits t to the side: a point at x in the depth camera is at x + t in it,
    # so a wall at depth z moves by fx * t / z pixels (here a whole number of them)
    t = np.eye(4)
    t[0, 3] = shift_px * z / intr.fx
    d = np.full((intr.height, intr.width), z, np.float32)
    out = register_depth(d, depth_intrinsics=intr, color_intrinsics=intr, depth_to_color=t)
    np.testing.assert_allclose(out[np.isfinite(out)], z, rtol=1e-6)
    covered = np.isfinite(out).all(axis=0)
    cols = np.arange(intr.width)
    expected = (cols - shift_px >= 0) & (cols - shift_px < intr.width)  # columns the wall reaches
    np.testing.assert_array_equal(covered, expected)
    assert not np.isfinite(out[:, ~expected]).any()
