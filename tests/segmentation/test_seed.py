"""The seed preset against a reference written straight from the original's steps."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from segmentation.core.errors import ValidationError
from segmentation.frame import Frame
from segmentation.seed import SeedSettings, seed_watershed
from segmentation.segment import segment
from tests.conftest import DATA, box_iou
from tests.segmentation.desk_labels import DESK_OBJECTS


def reference_boxes(img: np.ndarray) -> list[tuple[int, int, int, int]]:
    """The original pipeline, step by step, as the student code wrote it."""
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    _ret, thresh = cv2.threshold(gray, 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    kernel = np.ones((3, 3), np.uint8)
    opening = cv2.morphologyEx(thresh, cv2.MORPH_OPEN, kernel, iterations=2)
    sure_bg = cv2.dilate(opening, kernel, iterations=3)
    dist_transform = cv2.distanceTransform(opening, cv2.DIST_L2, 5)
    _ret, sure_fg = cv2.threshold(dist_transform, 0.4 * dist_transform.max(), 255, 0)
    sure_fg = np.uint8(sure_fg)
    unknown = cv2.subtract(sure_bg, sure_fg)
    _ret, markers = cv2.connectedComponents(sure_fg)
    markers = markers + 1
    markers[unknown == 255] = 0
    markers = cv2.watershed(img.copy(), markers)
    objects = np.uint8(markers > 1) * 255
    contours, hierarchy = cv2.findContours(objects, cv2.RETR_TREE, cv2.CHAIN_APPROX_SIMPLE)
    boxes = []
    for contour, h in zip(contours, hierarchy[0] if hierarchy is not None else [], strict=True):
        if h[3] >= 0:
            continue  # a hole inside an object
        poly = cv2.approxPolyDP(contour, 3, True)
        x, y, w, hh = cv2.boundingRect(poly)
        if w and hh:
            boxes.append((x, y, w, hh))
    return boxes


def _dark_objects_on_bright_table() -> np.ndarray:
    img = np.full((240, 320, 3), 225, np.uint8)
    cv2.circle(img, (80, 120), 30, (40, 30, 20), -1)
    cv2.rectangle(img, (150, 60), (210, 180), (60, 50, 50), -1)
    cv2.circle(img, (260, 80), 20, (20, 20, 90), -1)
    rng = np.random.default_rng(1)
    return np.clip(img + rng.normal(0, 4, img.shape), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("source", ["synthetic", "desk1", "fruit"])
def test_seed_matches_reference(source: str) -> None:
    if source == "synthetic":
        img = _dark_objects_on_bright_table()
    elif source == "desk1":
        img = cv2.imread(str(DATA / "slambook_rgbd" / "ch7" / "1.png"))
    else:
        img = cv2.imread(str(DATA / "open3d_rgbd" / "TUM_color.png"))
    regions = seed_watershed(img)
    assert [tuple(b) for b in regions.boxes.tolist()] == reference_boxes(img)
    side = np.maximum(regions.boxes[:, 2], regions.boxes[:, 3])
    margin = round(75 / 1920 * img.shape[1])
    np.testing.assert_array_equal(regions.squares[:, 2], side + 2 * margin)


def test_seed_finds_dark_objects_on_bright_table() -> None:
    regions = seed_watershed(_dark_objects_on_bright_table())
    assert len(regions) == 3
    assert sorted(regions.boxes[:, 0].tolist()) == pytest.approx([50, 150, 240], abs=3)


def test_seed_result_on_desk_frames_recorded(desk_frames: dict[int, Frame]) -> None:
    """The gap the rgbd preset closes: the seed preset finds none of the desk objects."""
    found = {}
    for idx, frame in desk_frames.items():
        regions = segment(frame, preset="seed")
        for name, box in DESK_OBJECTS[idx].items():
            best = max((box_iou(box, b) for b in regions.boxes), default=0.0)
            found[(idx, name)] = best >= 0.5
    assert sum(found.values()) == 0, found  # recorded: none of the 10 found


def test_seed_settings_validation() -> None:
    with pytest.raises(ValidationError, match="foreground_fraction: got 1.5"):
        SeedSettings(foreground_fraction=1.5)
    with pytest.raises(ValidationError, match="image: got array of shape"):
        seed_watershed(np.zeros((4, 4), np.uint8))
