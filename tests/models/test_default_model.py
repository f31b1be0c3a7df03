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


# the real frames issue 15 names (TUM desk and office, NYU, rtabmap, uois tabletop): no fruit
REAL_NEGATIVE_SCENES = ("desk_1", "desk_2", "tum_office", "nyu", "rtabmap_17", "rtabmap_154",
                        "uois_1", "uois_2")
MAX_FALSE_ACCEPTS = 0.05


def test_shipped_model_rejects_regions_of_real_scenes_without_its_classes() -> None:
    """Issue 15: through the service's pipeline, at most 5 % of the regions of real scenes
    that hold none of the model's classes get a class (before open-set training: 98 %)."""
    from service.pipeline import Pipeline, PipelineSettings
    from tests.segmentation.real_scenes import load_scene

    pipe = Pipeline(PipelineSettings(track=False))
    assert pipe.classifier is not None and pipe.classifier.metadata.open_set is not None
    total = accepted = 0
    for name in REAL_NEGATIVE_SCENES:
        det = pipe(load_scene(name))
        total += len(det)
        accepted += int((det.class_ids >= 0).sum())
    assert total >= 100  # the frames give regions to judge
    assert accepted <= MAX_FALSE_ACCEPTS * total, f"{accepted} of {total} regions got a class"
