"""Negative crops: the shipped photos, textures, generated clutter, a user's folder; split."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from training.config import DatasetError, NegativesConfig, TrainConfig
from training.negatives import NEGATIVE_PHOTOS, negative_crops, photo_files, texture
from training.trainset import split_negatives

FEW = NegativesConfig(squares_per_photo=2, regions_per_photo=2, textures=12, scenes=2)


def test_shipped_photos_have_their_attribution() -> None:
    files = photo_files([NEGATIVE_PHOTOS])
    assert len(files) >= 15
    sources = (NEGATIVE_PHOTOS / "SOURCES.md").read_text()
    for f in files:
        assert f.name in sources, f"{f.name} is not in SOURCES.md"


def test_negative_crops_kinds_sources_and_seed() -> None:
    negs = negative_crops(("apple_red_1", "banana"), FEW, seed=0)
    kinds = {n.source.split("/")[0] for n in negs}
    assert kinds == {"photo", "texture", "scene"}
    assert sum(n.source.startswith("texture/") for n in negs) == 12
    assert all(n.image.dtype == np.uint8 and n.image.ndim == 3 and min(n.image.shape[:2]) >= 16
               for n in negs)
    again = negative_crops(("apple_red_1", "banana"), FEW, seed=0)
    assert [n.source for n in again] == [n.source for n in negs]
    assert all(np.array_equal(a.image, b.image) for a, b in zip(again, negs, strict=True))
    other = negative_crops(("apple_red_1", "banana"), FEW, seed=1)
    assert not all(np.array_equal(a.image, b.image) for a, b in zip(other, negs, strict=False))


def test_generated_objects_of_the_models_classes_are_not_negatives() -> None:
    cfg = NegativesConfig(shipped_photos=False, textures=0, scenes=4)
    fruit_model = negative_crops(("apple_red_1", "banana", "lemon", "orange"), cfg, seed=0)
    box_model = negative_crops(("box", "can", "apple_red_1", "banana", "lemon", "orange"), cfg,
                               seed=0)
    assert len(box_model) < len(fruit_model)  # boxes and cans are negatives of a fruit model


def test_user_folder_crops_are_used_whole_and_photos_cut(tmp_path: Path) -> None:
    own = tmp_path / "mine"
    own.mkdir()
    cv2.imwrite(str(own / "crop.png"), np.full((80, 80, 3), 40, np.uint8))
    big = np.random.default_rng(0).integers(0, 255, (480, 640, 3)).astype(np.uint8)
    cv2.imwrite(str(own / "room.jpg"), big)
    cfg = NegativesConfig(shipped_photos=False, textures=0, scenes=0, squares_per_photo=3,
                          regions_per_photo=0, dirs=(str(own),))
    negs = negative_crops(("a", "b"), cfg, seed=0)
    crops = [n for n in negs if n.source == "photo/crop.png"]
    assert len(crops) == 1 and crops[0].image.shape == (80, 80, 3)
    assert sum(n.source == "photo/room.jpg" for n in negs) == 3
    with pytest.raises(DatasetError, match="negatives folder .*missing"):
        negative_crops(("a", "b"), NegativesConfig(dirs=(str(tmp_path / "missing"),)), seed=0)
    (own / "broken.png").write_bytes(b"not a png")
    with pytest.raises(DatasetError, match="broken.png cannot be read"):
        negative_crops(("a", "b"), cfg, seed=0)


def test_split_keeps_each_source_on_one_side() -> None:
    negs = negative_crops(("apple_red_1",), FEW, seed=0)
    sides = split_negatives(negs, TrainConfig())
    assert sum(len(v) for v in sides.values()) == len(negs)
    assert sides["val"] and sides["train"] and sides["test"]
    where: dict[str, set[str]] = {}
    for name, members in sides.items():
        for n in members:
            where.setdefault(n.source, set()).add(name)
    assert all(len(s) == 1 for s in where.values())
    with pytest.raises(DatasetError, match="1 source"):
        split_negatives([negs[0]], TrainConfig())


@pytest.mark.parametrize("kind", range(8))
def test_textures_are_images(kind: int) -> None:
    img = texture(kind, 48, np.random.default_rng(kind))
    assert img.shape == (48, 48, 3) and img.dtype == np.uint8
