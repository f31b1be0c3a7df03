"""``evaluate`` on a data folder with an ``unknown/`` folder: the false-accept rate."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from models.classifier import DEFAULT_MODEL
from training.evaluate import evaluate
from training.negatives import NEGATIVE_PHOTOS, texture

PHOTOS = Path(__file__).resolve().parents[2] / "segmentation" / "synthetic" / "photos" / \
    "fruits360_subset" / "Validation"


def test_unknown_folder_gives_the_false_accept_rate(tmp_path: Path) -> None:
    import cv2

    data = tmp_path / "data"
    (data / "banana").mkdir(parents=True)
    for f in sorted((PHOTOS / "banana").iterdir())[:3]:
        shutil.copy(f, data / "banana" / f.name)
    neg = data / "unknown" / "room"
    neg.mkdir(parents=True)
    for k in range(4):
        cv2.imwrite(str(neg / f"t{k}.png"), texture(k, 96, np.random.default_rng(k)))
    shutil.copy(NEGATIVE_PHOTOS / "skimage_coffee.jpg", data / "unknown" / "coffee.jpg")
    m = evaluate(DEFAULT_MODEL, data, tmp_path / "report")
    assert m["n"] == 3 and m["negatives_n"] == 5  # unknown/ is not a class; sub-folders count
    assert 0.0 <= m["false_accept_rate"] <= 1.0 and m["open_set_model"] is True
    assert len(m["confusion_with_unknown"][0]) == 5  # four classes and unknown
    assert (tmp_path / "report" / "confusion.png").is_file()
