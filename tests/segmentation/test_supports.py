"""Support surfaces, plural: a table top above the floor, the floor below a table."""

from __future__ import annotations

import math

import numpy as np
import pytest

from segmentation.core.errors import ValidationError
from segmentation.depthmaps import step_threshold
from segmentation.frame import Frame
from segmentation.plane import PlaneSettings, find_plane, height_map
from segmentation.rgbdsettings import RgbdSettings
from segmentation.segment import Segmenter, segment
from segmentation.supports import (
    SupportSettings,
    find_supports,
    horizontal_mask,
    organized_points,
    up_from_pose,
)
from tests.conftest import box_iou
from tests.segmentation.boxworld import Box, render, table
from tests.segmentation.real_scenes import load_scene


def _supports(frame: Frame, settings: SupportSettings | None = None) -> list[tuple[float, float]]:
    """(level, area) of every support of ``frame`` on the rgbd preset's grid."""
    s = RgbdSettings()
    z = np.ascontiguousarray(frame.depth[::2, ::2])
    i = frame.intrinsics
    intr = type(i)(i.fx / 2, i.fy / 2, i.cx / 2, i.cy / 2, z.shape[1], z.shape[0])
    valid = np.isfinite(z) & (z >= s.min_depth_m) & (z <= s.max_depth_m)
    plane = find_plane(z, intr, valid, settings=s.plane)
    assert plane is not None
    sups = find_supports(z, valid, intr, plane, height_map(z, intr, plane),
                         settings=settings or SupportSettings(), plane_settings=PlaneSettings(),
                         jump=step_threshold(z, s))
    assert sups[0].dominant and sups[0].level == 0.0
    return [(x.level, x.area_m2) for x in sups]


def test_a_table_top_above_the_floor_is_a_second_support() -> None:
    frame, _, _ = render(table(0.0, 1.8, width=1.0, depth=0.7, height=0.72),
                         camera_height=1.3, pitch_deg=35)
    (_, floor_area), *rest = _supports(frame)
    assert floor_area > 1.0
    assert len(rest) == 1
    level, area = rest[0]
    assert level == pytest.approx(0.72, abs=0.02)
    assert 0.4 < area < 0.9  # the visible part of the 0.7 m2 top


def test_off_gives_the_dominant_plane_only() -> None:
    frame, _, _ = render(table(0.0, 1.8, width=1.0, depth=0.7, height=0.72),
                         camera_height=1.3, pitch_deg=35)
    assert len(_supports(frame, SupportSettings(enabled=False))) == 1


def test_a_box_lid_is_not_a_support() -> None:
    """A 30 x 30 cm box on the floor: its lid is horizontal, but smaller than min_area_m2."""
    frame, _, _ = render([Box(-0.15, 0.15, 0.0, 0.3, 1.6, 1.9, (40, 160, 40), "box")],
                         camera_height=1.3, pitch_deg=35)
    assert len(_supports(frame)) == 1


@pytest.mark.parametrize(("name", "level"), [("tum_office", 0.70), ("desk_1", -0.76),
                                             ("desk_2", -0.76)])
def test_real_frames(name: str, level: float) -> None:
    """The TUM office: the floor dominates, the desk stands 0.7 m above it; the TUM desk
    frames: the desk top dominates, the floor lies 0.76 m below."""
    levels = [lv for lv, _ in _supports(load_scene(name))[1:]]
    assert any(abs(lv - level) < 0.05 for lv in levels), levels


def test_horizontal_mask_follows_up() -> None:
    z = np.full((40, 60), 2.0, np.float32)  # a wall facing the camera
    frame, _, _ = render([], camera_height=1.0, pitch_deg=30, width=64, height=48, focal=60.0)
    intr = frame.intrinsics
    jump = np.full(z.shape, 0.05, np.float32)
    valid = np.ones(z.shape, bool)
    intr40 = type(intr)(60.0, 60.0, 29.5, 19.5, 60, 40)
    facing = horizontal_mask(z, valid, intr40, np.array([0.0, 0.0, -1.0]), window=2, max_deg=20,
                             jump=jump)
    across = horizontal_mask(z, valid, intr40, np.array([0.0, -1.0, 0.0]), window=2, max_deg=20,
                             jump=jump)
    assert facing[5:-5, 5:-5].all() and not across.any()
    pts = organized_points(z, intr40)
    assert pts.shape == (40, 60, 3) and np.allclose(pts[..., 2], 2.0)


def test_up_from_pose() -> None:
    assert up_from_pose(None) is None
    t = math.radians(30)  # a camera pitched down 30 deg; world: y forward, z up
    x_c, y_c, z_c = (1, 0, 0), (0, -math.sin(t), -math.cos(t)), (0, math.cos(t), -math.sin(t))
    pose = np.eye(4)
    pose[:3, :3] = np.array([x_c, y_c, z_c]).T  # camera axes as the rotation's columns
    up = up_from_pose(pose)
    assert up is not None  # up the image (-y) and a little back towards the camera (-z)
    np.testing.assert_allclose(up, [0, -math.cos(t), -math.sin(t)], atol=1e-9)


@pytest.mark.parametrize(("field", "value"), [("horizontal_max_deg", 95.0), ("normal_window_px", 0),
                                              ("min_area_m2", 0.0), ("min_seed_fraction", 1.5)])
def test_settings_validation(field: str, value: float) -> None:
    with pytest.raises(ValidationError, match=f"supports.{field}"):
        SupportSettings(**{field: value})  # type: ignore[arg-type]


def test_a_video_reuses_its_supports_while_the_camera_holds_still() -> None:
    """Frame 2 of a still camera: the desk is found again from its plane, not searched for,
    and the regions are the same as a fresh search gives."""
    frame = load_scene("tum_office")
    seg = Segmenter()
    first = seg(frame)
    second = seg(frame)
    assert seg.plane_reuses == 1 and seg.backdrop_searches == 1
    memory = seg._backdrops[frame.source]
    assert memory is not None and memory.age == 1 and memory.supports is not None
    assert [round(level, 1) for level, _ in memory.supports] == [0.7]
    np.testing.assert_array_equal(first.boxes, segment(frame).boxes)
    assert abs(len(second) - len(first)) <= 1
    matched = sum(max(box_iou(b, a) for a in first.boxes) >= 0.9 for b in second.boxes)
    assert matched >= len(first) - 1
