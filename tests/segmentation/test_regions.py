from __future__ import annotations

import numpy as np
import pytest

from segmentation.core.errors import ValidationError
from segmentation.regions import Regions, crop_square, label_counts, label_lut, square_from_box


def test_square_from_box_larger_side_and_margin() -> None:
    sq = square_from_box(np.array([[10, 20, 30, 10], [0, 0, 5, 9]]), margin=4)
    assert sq.tolist() == [[6, 6, 38], [-6, -4, 17]]


def test_crop_square_pads_outside_the_image() -> None:
    img = np.full((20, 30, 3), 200, np.uint8)
    crop = crop_square(img, (-5, -5, 10))
    assert crop.shape == (10, 10, 3)
    assert crop[0, 0].tolist() == [0, 0, 0] and crop[9, 9].tolist() == [200, 200, 200]
    assert crop_square(img, (0, 0, 20), size=8).shape == (8, 8, 3)
    with pytest.raises(ValidationError, match="overlapping the 30x20 image"):
        crop_square(img, (100, 100, 5))


def test_from_labels_columns() -> None:
    lab = np.zeros((10, 12), np.int32)
    lab[1:4, 2:6] = 1
    lab[5:10, 8:10] = 2
    valid = np.ones((10, 12), bool)
    valid[1, 2:6] = False
    r = Regions.from_labels(lab, valid=valid, margin=1, preset="t")
    assert len(r) == 2
    assert r.boxes.tolist() == [[2, 1, 4, 3], [8, 5, 2, 5]]
    assert r.areas.tolist() == [12, 10]
    np.testing.assert_allclose(r.valid_depth, [8 / 12, 1.0])
    assert r.squares.tolist() == [[1, 0, 6], [6, 4, 7]]
    assert r.mask(1).sum() == 10
    sel = r.select(np.array([False, True]))
    assert len(sel) == 1 and int(sel.labels.max()) == 1 and sel.areas.tolist() == [10]
    with pytest.raises(ValidationError, match="keep"):
        r.select(np.array([True]))


def test_from_labels_window_gives_the_same_columns() -> None:
    rng = np.random.default_rng(3)
    lab = np.zeros((60, 80), np.int32)
    lab[10:20, 30:45] = 1
    lab[25:50, 20:28] = 3  # label 2 absent: its box stays zeros
    valid = rng.random(lab.shape) > 0.2
    full = Regions.from_labels(lab, valid=valid, margin=2, preset="t")
    win = Regions.from_labels(lab, valid=valid, margin=2, preset="t", window=(18, 8, 30, 44))
    assert win.boxes.tolist() == full.boxes.tolist() == [[30, 10, 15, 10], [0, 0, 0, 0], [20, 25, 8, 25]]
    for name in ("squares", "areas", "valid_depth"):
        np.testing.assert_array_equal(getattr(win, name), getattr(full, name))
    with pytest.raises(ValidationError, match=r"window.*inside the 80x60 label image"):
        Regions.from_labels(lab, valid=None, margin=0, preset="t", window=(70, 0, 20, 10))


def test_regions_validation_and_read_only() -> None:
    r = Regions.empty((4, 4))
    assert len(r) == 0
    with pytest.raises(ValidationError, match=r"boxes: got array of shape \(1, 3\)"):
        Regions(np.zeros((4, 4), np.int32), np.zeros((1, 3), np.int32), np.zeros((1, 3), np.int32),
                np.zeros(1, np.int64), np.zeros(1, np.float32))
    with pytest.raises(ValidationError, match="labels"):
        Regions(np.zeros((4, 4), np.int64), *[np.zeros((0, k), np.int32) for k in (4, 3)],
                np.zeros(0, np.int64), np.zeros(0, np.float32))
    with pytest.raises(ValueError, match="read-only"):
        r.labels[0, 0] = 1


@pytest.mark.parametrize("n", [3, 300])  # the 8-bit histogram and the bincount path
def test_label_counts_and_lut(n: int) -> None:
    labels = np.array([[-1, 0, 1, 2], [3, 300, 2, 2]], np.int32)
    mask = np.array([[1, 1, 1, 1], [1, 1, 0, 1]], bool)
    assert label_counts(labels, n)[:3].tolist() == [1, 1, 3]  # -1, 3 and 300 are outside 0..2
    assert label_counts(labels, n, mask)[:3].tolist() == [1, 1, 2]
    assert label_lut(4, np.array([False, True, False, True])).tolist() == [0, 1, 0, 2]
