"""Flat scenes and frames without depth: the rgbd preset falls back to the color path."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from segmentation.frame import Frame, Intrinsics
from segmentation.rgbd import segment_rgbd
from segmentation.segment import segment
from tests.conftest import DATA

COINS = DATA / "skimage_coins" / "coins.png"
N_COINS = 24


def _coins(depth: str) -> Frame:
    """The coins photo with a depth map: constant, none at all, or a tilted plane."""
    color = cv2.imread(str(COINS), cv2.IMREAD_COLOR)
    assert color is not None
    h, w = color.shape[:2]
    intr = Intrinsics(300.0, 300.0, (w - 1) / 2, (h - 1) / 2, w, h)
    if depth == "constant":
        z = np.full((h, w), 0.8, np.float32)
    elif depth == "none":
        z = np.full((h, w), np.nan, np.float32)
    else:  # a table seen from above at 30 degrees: the plane z (cos t + sin t * y_n) = d
        t = np.radians(30.0)
        yn = (np.arange(h, dtype=np.float64) - intr.cy) / intr.fy
        z = (0.8 / (np.cos(t) + np.sin(t) * yn))[:, None].repeat(w, axis=1).astype(np.float32)
    return Frame(color, z, intr)


@pytest.mark.parametrize("depth", ["constant", "none", "tilted"])
def test_coins_one_region_each(depth: str, caplog: pytest.LogCaptureFixture) -> None:
    """One region per coin within 2 of the 24, whatever the flat depth; the note says why."""
    with caplog.at_level(logging.INFO, logger="segmentation.rgbd"):
        result = segment_rgbd(_coins(depth))
    assert abs(len(result.regions) - N_COINS) <= 2, len(result.regions)
    assert "regions from color" in result.note
    assert any("regions from color" in m for m in caplog.messages)
    side = np.maximum(result.regions.boxes[:, 2], result.regions.boxes[:, 3])
    assert side.min() >= 25 and side.max() <= 75  # each region is one coin


def test_no_depth_is_no_error_through_segment() -> None:
    regions = segment(_coins("none"))
    assert abs(len(regions) - N_COINS) <= 2
    assert float(regions.valid_depth.max()) == 0.0  # found, though none can be measured


def test_objects_in_depth_keep_the_depth_path(desk_frames: dict[int, Frame]) -> None:
    result = segment_rgbd(desk_frames[1])
    assert result.note == "" and len(result.regions) >= 10


def test_a_blank_flat_scene_gives_nothing() -> None:
    h, w = 240, 320
    frame = Frame(np.full((h, w, 3), 128, np.uint8), np.full((h, w), 1.0, np.float32),
                  Intrinsics(300.0, 300.0, (w - 1) / 2, (h - 1) / 2, w, h))
    assert len(segment_rgbd(frame).regions) == 0
