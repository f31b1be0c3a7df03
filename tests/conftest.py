"""Shared fixtures: real frames copied into tests/data (see tests/data/*/SOURCES.md)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from segmentation.frame import Frame, Intrinsics, depth_to_metres

DATA = Path(__file__).parent / "data"
DESK_DIR = DATA / "slambook_rgbd" / "ch7"
#: TUM freiburg2 calibration, as used by slambook's pose_estimation_3d2d.cpp
DESK_K = (520.9, 521.0, 325.1, 249.7)


def load_desk(index: int) -> Frame:
    """One of the two real TUM freiburg2 desk frames (depth = value / 5000 m)."""
    color = cv2.imread(str(DESK_DIR / f"{index}.png"), cv2.IMREAD_COLOR)
    raw = cv2.imread(str(DESK_DIR / f"{index}_depth.png"), cv2.IMREAD_UNCHANGED)
    if color is None or raw is None:
        raise FileNotFoundError(DESK_DIR)
    h, w = color.shape[:2]
    fx, fy, cx, cy = DESK_K
    return Frame(color, depth_to_metres(raw, "tum"), Intrinsics(fx, fy, cx, cy, w, h),
                 sequence=index, source="tum_desk")


@pytest.fixture(scope="session")
def desk_frames() -> dict[int, Frame]:
    return {1: load_desk(1), 2: load_desk(2)}


def box_iou(a: tuple[int, int, int, int] | np.ndarray, b: tuple[int, int, int, int] | np.ndarray) -> float:
    """IoU of two (x, y, w, h) boxes."""
    ax, ay, aw, ah = (int(v) for v in a)
    bx, by, bw, bh = (int(v) for v in b)
    iw = max(0, min(ax + aw, bx + bw) - max(ax, bx))
    ih = max(0, min(ay + ah, by + bh) - max(ay, by))
    inter = iw * ih
    return inter / float(aw * ah + bw * bh - inter)
