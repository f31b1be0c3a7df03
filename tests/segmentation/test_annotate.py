"""Pictures of results: labels placed without hiding each other, marks, validation."""

from __future__ import annotations

import numpy as np
import pytest

from segmentation.annotate import annotate, place_labels
from segmentation.core.errors import ValidationError


def overlapping(spots: list[tuple[int, int]], sizes: list[tuple[int, int]]) -> list[tuple[int, int]]:
    bad = []
    for i in range(len(spots)):
        for j in range(i + 1, len(spots)):
            (ax, ay), (aw, ah) = spots[i], sizes[i]
            (bx, by), (bw, bh) = spots[j], sizes[j]
            if ax < bx + bw and bx < ax + aw and ay < by + bh and by < ay + ah:
                bad.append((i, j))
    return bad


def test_labels_of_crowded_boxes_never_overlap_and_stay_inside() -> None:
    rng = np.random.default_rng(0)
    xy = rng.integers(0, 200, (30, 2))
    boxes = np.concatenate([xy, np.full((30, 2), 40)], axis=1).astype(np.int64)
    sizes = [(int(w), 14) for w in rng.integers(60, 160, 30)]
    spots = place_labels(boxes, sizes, (480, 640))
    assert overlapping(spots, sizes) == []
    assert all(x >= 0 and x + w < 640 and y >= 0 and y + h < 480
               for (x, y), (w, h) in zip(spots, sizes, strict=True))


def test_a_label_goes_above_its_box_when_free_and_below_a_neighbours_otherwise() -> None:
    boxes = np.array([[100, 100, 50, 50], [110, 104, 50, 50]], np.int64)  # 4 px lower
    spots = place_labels(boxes, [(80, 14), (80, 14)], (480, 640))
    assert spots[0] == (100, 100 - 14 - 1)  # above the first box
    assert spots[1][1] >= spots[0][1] + 14  # not on top of the first label
    assert overlapping(spots, [(80, 14), (80, 14)]) == []


def test_the_old_layout_would_have_overlapped() -> None:
    """The layout above the box alone (the old rule) puts these two labels on each other."""
    boxes = np.array([[100, 100, 50, 50], [110, 104, 50, 50]], np.int64)
    naive = [(int(x), int(y) - 15) for x, y, _, _ in boxes]
    assert overlapping(naive, [(80, 14), (80, 14)]) != []


def test_marks_are_drawn_at_the_label_start() -> None:
    img = np.full((120, 200, 3), 255, np.uint8)
    out = annotate(img, [[50, 60, 60, 40]], texts=["#1 mug"], marks=[(0, 0, 255)])
    exact = (out == np.array([0, 0, 255], np.uint8)).all(axis=2)
    ys, xs = np.nonzero(exact)
    assert len(ys) >= 4 and ys.max() < 60 and xs.min() >= 50  # in the label above the box
    plain = annotate(img, [[50, 60, 60, 40]], texts=["#1 mug"])
    assert not (plain == np.array([0, 0, 255], np.uint8)).all(axis=2).any()


def test_bad_arguments_are_named() -> None:
    img = np.zeros((10, 10, 3), np.uint8)
    with pytest.raises(ValidationError, match="texts: got 2 texts; accepted: one per box"):
        annotate(img, [[0, 0, 2, 2]], texts=["a", "b"])
    with pytest.raises(ValidationError, match="marks: got 0 marks; accepted: one per box"):
        annotate(img, [[0, 0, 2, 2]], texts=["a"], marks=[])
    with pytest.raises(ValidationError, match="image: got"):
        annotate(np.zeros((10, 10), np.uint8), [])
