"""The shipped fruit photo subset and the silhouettes cut from it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from segmentation.synthetic import PHOTO_ROOT, PhotoSplit, cut_silhouette, load_photos

CLASSES = ["apple_red_1", "banana", "lemon", "orange"]


@pytest.mark.parametrize(("split", "count"), [("Training", 40), ("Validation", 15)])
def test_layout_is_split_class_files(split: str, count: int) -> None:
    folders = sorted(p.name for p in (PHOTO_ROOT / split).iterdir() if p.is_dir())
    assert folders == CLASSES
    for name in folders:
        files = list((PHOTO_ROOT / split / name).glob("*.jpg"))
        assert len(files) == count


def test_sources_attribution() -> None:
    text = (PHOTO_ROOT / "SOURCES.md").read_text(encoding="utf-8")
    for needle in ("MIT", "Fruits-360", "Mihai Oltean", "Horea Muresan"):
        assert needle in text


def test_splits_load_with_labels() -> None:
    assert len(load_photos(PhotoSplit.VALIDATION)) == 60
    train = load_photos(PhotoSplit.TRAINING)
    assert len(train) == 160
    assert sorted({p.label for p in train}) == CLASSES
    assert all(p.path.startswith("Training/") for p in train)


def test_every_silhouette_is_one_plausible_blob() -> None:
    for photo in load_photos(PhotoSplit.ALL):
        full = cv2.imread(str(PHOTO_ROOT / photo.path))
        mask = cut_silhouette(full)
        fraction = mask.mean()
        assert 0.12 < fraction < 0.95, photo.path
        n, _ = cv2.connectedComponents(mask.astype(np.uint8))
        assert n == 2, photo.path  # background + one silhouette
        assert photo.mask.shape == photo.image.shape[:2]
        assert photo.levels[0][1].shape == photo.mask.shape


def test_cut_silhouette_of_an_open_outline() -> None:
    """A circle outline cut off by the image border is filled, the corners stay outside."""
    img = np.full((100, 100, 3), 255, np.uint8)
    cv2.circle(img, (50, 50), 55, (0, 0, 0), 1)
    mask = cut_silhouette(img)
    assert mask[50, 50] and mask[50, 2] and mask[2, 50]
    assert not mask[1, 1] and not mask[98, 98]
    yy, xx = np.mgrid[0:100, 0:100]
    disk = (xx - 50) ** 2 + (yy - 50) ** 2 <= 54 ** 2
    assert (mask == disk).mean() > 0.98
