"""The shipped model still scores its recorded accuracy on its recorded held-out split.

The crops are rebuilt from the in-project photos with the recorded build settings
(``models/default/train.toml``), exactly as the model card's command does.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from models.classifier import DEFAULT_MODEL, Classifier
from training.build import build_dataset
from training.config import BuildConfig, load_section
from training.evaluate import evaluate
from training.splits import load_split

ROOT = Path(__file__).resolve().parents[2]
MODEL_DIR = ROOT / "models" / "default"
PHOTOS = ROOT / "segmentation" / "synthetic" / "photos" / "fruits360_subset"


@pytest.fixture(scope="module")
def crops(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = load_section(BuildConfig, MODEL_DIR / "train.toml", "build")
    out = tmp_path_factory.mktemp("fruits") / "crops"
    build_dataset([PHOTOS / "Training", PHOTOS / "Validation"], out, config=cfg, progress=False)
    return out


def test_shipped_files_are_there_and_small() -> None:
    for name in ("model.onnx", "MODEL_CARD.md", "split.json", "metrics.json", "train.toml"):
        assert (MODEL_DIR / name).is_file(), name
    assert DEFAULT_MODEL.stat().st_size < 5_000_000


def test_shipped_model_scores_its_recorded_accuracy(crops: Path, tmp_path: Path) -> None:
    recorded = json.loads((MODEL_DIR / "metrics.json").read_text())
    split = load_split(MODEL_DIR / "split.json")
    assert not set(split.test) & set(split.train) and not set(split.test) & set(split.val)
    got = evaluate(DEFAULT_MODEL, crops, tmp_path / "report", split_file=MODEL_DIR / "split.json",
                   subset="test")
    assert got["n"] == recorded["n"] == len(split.test)
    assert got["accuracy"] >= recorded["accuracy"] - 1e-9
    assert recorded["accuracy"] >= 0.95
    meta = Classifier(DEFAULT_MODEL).metadata
    assert meta.arch == "fast" and meta.class_names == split.classes
    assert meta.metrics["accuracy"] == pytest.approx(recorded["accuracy"])
    assert (tmp_path / "report" / "confusion.png").is_file()
