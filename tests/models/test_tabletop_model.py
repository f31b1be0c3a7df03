"""The demo's tabletop model still scores its recorded accuracy on scenes it never saw."""

from __future__ import annotations

from pathlib import Path

import cv2

from models.classifier import TABLETOP_MODEL, Classifier
from segmentation.synthetic import PhotoSplit
from training.scenes import harvest

RECORDED = 0.90  # models/tabletop/MODEL_CARD.md: 40 scenes from seed 200000, "unknown" counted wrong
MARGIN = 0.08  # this test looks at fewer scenes


def test_tabletop_model_on_unseen_scenes(tmp_path: Path) -> None:
    counts = harvest(tmp_path, scenes=15, first_seed=200_000, photo_split=PhotoSplit.VALIDATION)
    assert sum(counts.values()) >= 50
    clf = Classifier(TABLETOP_MODEL)
    assert set(clf.classes) == {"apple_red_1", "banana", "box", "can", "lemon", "orange"}
    right = total = 0
    for cls in counts:
        crops = [cv2.imread(str(p)) for p in sorted((tmp_path / cls).glob("*.png"))]
        labels = clf.classify(crops).labels
        right += int((labels == cls).sum())
        total += len(crops)
    assert right / total >= RECORDED - MARGIN, f"{right}/{total}"
