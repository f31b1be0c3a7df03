"""Depth-to-color registration on a synthetic scene with a known extrinsic (a wall and a box
seen by two pinhole cameras), radial-to-z conversion and bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from segmentation.core.errors import ValidationError
from segmentation.frame import Intrinsics, z_to_radial
from segmentation.registration import (
    DepthModel,
    edge_alignment,
    pixel_rays,
    register_color,
    register_depth,
    to_z_depth,
    transform_from_quaternion,
    validate_transform,
)

WALL_Z = 2.0  # metres, a wall z = const in the color camera's frame
BOX = ((-0.25, 0.15), (-0.2, 0.2), (1.0, 1.3))  # an axis-aligned box (x, y, z ranges), color frame
BOX_FRONT = BOX[2][0]
KD = Intrinsics(70.0, 70.0, 39.5, 29.5, 80, 60)  # depth camera: coarser pixels, wider view
KC = Intrinsics(110.0, 110.0, 50.0, 37.0, 100, 75)  # color camera
BASELINE = np.array([-0.12, 0.01, 0.0])  # depth camera centre in the color frame


def depth_to_color() -> NDArray[np.float64]:
    half = np.radians(2.0) / 2  # a 2 degree yaw between the cameras
    return transform_from_quaternion(tuple(BASELINE), (0.0, np.sin(half), 0.0, np.cos(half)))


def raycast(origin: NDArray[np.float64], dirs: NDArray[np.float64]
            ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Ray parameter of the first hit (wall or box) for rays origin + t * dirs, and which hit the box."""
    t_wall = (WALL_Z - origin[2]) / dirs[..., 2]
    lo = np.full(dirs.shape[:-1], -np.inf)
    hi = np.full(dirs.shape[:-1], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, (a, b) in enumerate(BOX):
            t1, t2 = (a - origin[axis]) / dirs[..., axis], (b - origin[axis]) / dirs[..., axis]
            lo, hi = np.maximum(lo, np.minimum(t1, t2)), np.minimum(hi, np.maximum(t1, t2))
    box = (hi >= lo) & (lo > 0)
    return np.where(box, lo, t_wall), box


def rays_of(intr: Intrinsics) -> NDArray[np.float64]:
    r = pixel_rays(intr)
    return np.concatenate([r, np.ones((*r.shape[:2], 1))], axis=-1)


def scene(kd: Intrinsics = KD, kc: Intrinsics = KC) -> tuple[NDArray[np.float32], NDArray[np.float32],
                                                              NDArray[np.bool_], NDArray[np.bool_]]:
    """Depth seen by the depth camera, the truth in the color camera, the box in color, and the
    color pixels whose wall point the depth camera cannot see (hidden behind the box)."""
    t = depth_to_color()
    d_dirs = rays_of(kd) @ t[:3, :3].T  # depth rays in the color frame; z of the ray = 1 in depth frame
    t_d, _ = raycast(t[:3, 3], d_dirs)
    depth = t_d.astype(np.float32)  # ray parameter = z in the depth frame (ray z-component is 1)
    c_dirs = rays_of(kc)
    z_c, box = raycast(np.zeros(3), c_dirs)
    wall_pts = c_dirs * z_c[..., None]
    to_depth = wall_pts - t[:3, 3]  # from the depth centre towards the wall point
    t_hit, hits_box = raycast(t[:3, 3], to_depth)
    hidden = ~box & hits_box & (t_hit < 1.0 - 1e-6)
    return depth, z_c.astype(np.float32), box, hidden


def erode(mask: NDArray[np.bool_], px: int = 2) -> NDArray[np.bool_]:
    return cv2.erode(mask.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


def test_wall_and_box_register_to_the_truth() -> None:
    depth, truth, box, hidden = scene()
    reg = register_depth(depth, depth_intrinsics=KD, color_intrinsics=KC, depth_to_color=depth_to_color())
    assert reg.shape == (KC.height, KC.width) and reg.dtype == np.float32
    seen = erode(~hidden) & erode(np.ones_like(box))  # away from the image border and the shadow
    near_edge = cv2.dilate(cv2.Canny((box * 255).astype(np.uint8), 1, 1), np.ones((5, 5), np.uint8)) > 0
    ok = seen & ~near_edge
    assert np.isfinite(reg[ok]).mean() > 0.99
    assert np.nanmax(np.abs(reg[ok] - truth[ok])) < 0.01
    assert 0.9 * box.sum() < np.sum(np.abs(reg - BOX_FRONT) < 0.02) < 1.1 * box.sum()


def test_nearest_surface_wins() -> None:
    depth, _, box, _ = scene()
    t = depth_to_color()
    reg = register_depth(depth, depth_intrinsics=KD, color_intrinsics=KC, depth_to_color=t)
    # some wall pixels of the depth image land inside the box's silhouette in color: a real conflict
    wall_only = np.where(depth > WALL_Z - 0.05, depth, np.nan).astype(np.float32)
    behind = register_depth(wall_only, depth_intrinsics=KD, color_intrinsics=KC, depth_to_color=t)
    conflict = erode(box) & np.isfinite(behind)
    assert conflict.sum() > 20
    assert np.all(np.abs(reg[conflict] - BOX_FRONT) < 0.05)  # the box, never the wall behind it


def test_occlusion_shadow_stays_empty() -> None:
    depth, _, _, hidden = scene()
    reg = register_depth(depth, depth_intrinsics=KD, color_intrinsics=KC, depth_to_color=depth_to_color())
    shadow = erode(hidden, 1)
    assert shadow.sum() > 30
    assert np.isnan(reg[shadow]).mean() > 0.95  # not smeared with the box or the wall
    holey = depth.copy()
    holey[20:30, 5:15] = np.nan  # invalid depth: a hole in the output, not filled
    out = register_depth(holey, depth_intrinsics=KD, color_intrinsics=KC, depth_to_color=depth_to_color())
    assert np.isnan(out).sum() > np.isnan(reg).sum() + 50


def test_distortion_on_both_cameras() -> None:
    kd = Intrinsics(70.0, 70.0, 39.5, 29.5, 80, 60, (-0.12, 0.03, 0.001, -0.0005, 0.0))
    kc = Intrinsics(110.0, 111.0, 50.0, 37.0, 100, 75, (0.08, -0.02, 0.0, 0.0005, 0.0))
    depth, truth, box, hidden = scene(kd, kc)
    reg = register_depth(depth, depth_intrinsics=kd, color_intrinsics=kc, depth_to_color=depth_to_color())
    ok = erode(~hidden) & ~(cv2.dilate(box.astype(np.uint8), np.ones((7, 7), np.uint8)) > erode(box, 3))
    assert np.isfinite(reg[ok]).mean() > 0.98
    assert np.nanmedian(np.abs(reg[ok] - truth[ok])) < 0.005
    undistorted = register_depth(depth, depth_intrinsics=Intrinsics(70.0, 70.0, 39.5, 29.5, 80, 60),
                                 color_intrinsics=kc, depth_to_color=depth_to_color())
    assert np.nanmean(np.abs(undistorted[ok] - truth[ok])) > np.nanmean(np.abs(reg[ok] - truth[ok]))


def test_identity_is_a_no_op() -> None:
    depth, *_ = scene()
    same = register_depth(depth, depth_intrinsics=KD, color_intrinsics=KD, depth_to_color=np.eye(4))
    np.testing.assert_allclose(same, depth, rtol=1e-6)


def test_color_to_depth() -> None:
    depth, _, box, _ = scene()
    color = np.zeros((KC.height, KC.width, 3), np.uint8)
    color[box] = (0, 0, 255)  # box red, wall black but for a green border
    color[~box] = (0, 200, 0)
    out, valid = register_color(color, depth, depth_intrinsics=KD, color_intrinsics=KC,
                                depth_to_color=depth_to_color())
    assert out.shape == (KD.height, KD.width, 3)
    box_in_depth = erode(np.abs(depth - BOX_FRONT) < 0.01)
    assert valid[box_in_depth].all() and np.all(out[box_in_depth] == (0, 0, 255))
    assert (~valid).sum() > 0 and np.all(out[~valid] == 0)  # hidden from color or outside its view


def test_radial_to_z() -> None:
    k = Intrinsics(70.0, 70.0, 39.5, 29.5, 80, 60)
    z = np.full((60, 80), 1.5, np.float32)
    np.testing.assert_allclose(to_z_depth(z_to_radial(z, k), k, "radial"), z, rtol=1e-6)
    assert np.array_equal(to_z_depth(z, k, DepthModel.Z), z) and np.array_equal(to_z_depth(z, k), z)
    kd = Intrinsics(70.0, 70.0, 39.5, 29.5, 80, 60, (-0.2, 0.05, 0.0, 0.0, 0.0))
    rays = pixel_rays(kd)
    radial = (z * np.sqrt(rays[..., 0] ** 2 + rays[..., 1] ** 2 + 1)).astype(np.float32)
    np.testing.assert_allclose(to_z_depth(radial, kd, "radial"), z, rtol=1e-5)
    with pytest.raises(ValidationError, match="depth_model"):
        to_z_depth(z, k, "disparity")


def test_edge_alignment_prefers_registered() -> None:
    depth, _, box, _ = scene()
    color = np.where(box[..., None], 200, 40).astype(np.uint8).repeat(3, axis=2)
    reg = register_depth(depth, depth_intrinsics=KD, color_intrinsics=KC, depth_to_color=depth_to_color())
    good = edge_alignment(reg, color)
    bad = edge_alignment(np.roll(reg, (6, 6), axis=(0, 1)), color)
    assert good.edge_pixels > 20 and good.score > 0.9 > 0.3 > bad.score
    assert good.chamfer_px < bad.chamfer_px


def test_bad_input() -> None:
    depth, *_ = scene()
    with pytest.raises(ValidationError, match="depth_to_color"):
        register_depth(depth, depth_intrinsics=KD, color_intrinsics=KC, depth_to_color=np.eye(3))
    skew = np.eye(4)
    skew[0, 1] = 0.5
    with pytest.raises(ValidationError, match="rigid"):
        validate_transform(skew)
    with pytest.raises(ValidationError, match="depth intrinsics"):
        register_depth(depth[:-1], depth_intrinsics=KD, color_intrinsics=KC, depth_to_color=np.eye(4))
    with pytest.raises(ValidationError, match="float"):
        register_depth(depth.astype(np.uint16), depth_intrinsics=KD, color_intrinsics=KC,
                       depth_to_color=np.eye(4))
    with pytest.raises(ValidationError, match="quaternion"):
        transform_from_quaternion((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))
