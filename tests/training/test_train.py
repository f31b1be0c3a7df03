"""Training smoke test (tiny real folder, fast arch), resume, export, evaluate, the CLI."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from models.classifier import Classifier  # noqa: E402
from service.cli import main  # noqa: E402
from training.config import AugmentConfig, DatasetError, NegativesConfig, TrainConfig  # noqa: E402
from training.train import train  # noqa: E402

pytestmark = pytest.mark.train
MakeDir = Callable[..., Path]


def _per_class_ok(metrics: dict[str, object], classes: set[str]) -> None:
    per = metrics["per_class"]
    assert isinstance(per, dict) and set(per) == classes
    for row in per.values():
        assert set(row) >= {"precision", "recall", "f1", "support"}
    assert isinstance(metrics["accuracy"], float)


def test_train_resume_export_evaluate(tmp_path: Path, shapes_dir: MakeDir,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    data = shapes_dir(per_class=6, side=64)
    run = tmp_path / "run"
    cfg = TrainConfig(epochs=1, batch_size=16, threads=1, seed=3,
                      augment=AugmentConfig(background_prob=0.5))
    first = train(data, run, cfg, progress=False)
    for name in ("model.onnx", "metrics.json", "config.toml", "split.json", "history.csv",
                 "learning_curve.png", "last.pt", "best.pt", "confusion.png", "confusion.json",
                 "worst.png", "predictions.csv"):
        assert (run / name).is_file(), name
    metrics = json.loads((run / "metrics.json").read_text())
    _per_class_ok(metrics, {"circle", "square", "triangle"})
    assert metrics["accuracy"] == pytest.approx(metrics["torch_accuracy"])
    assert first.epochs_run == 1
    with pytest.raises(DatasetError, match="already holds a run"):
        train(data, run, cfg, progress=False)
    again = train(data, run, resume=True, epochs=2, progress=False)
    rows = list(csv.DictReader((run / "history.csv").open()))
    assert [r["epoch"] for r in rows] == ["1", "2"] and again.epochs_run == 2
    clf = Classifier(run / "model.onnx")
    assert clf.classes == ("circle", "square", "triangle")
    # open set: an unknown output, calibrated, its threshold in the file and the reports
    open_set = clf.metadata.open_set
    assert open_set is not None and clf.metadata.num_outputs == 4
    assert clf.min_confidence == pytest.approx(open_set.threshold)
    assert open_set.threshold >= 0.5
    reported = metrics["open_set"]
    assert reported["threshold"] == pytest.approx(open_set.threshold)
    assert reported["temperature"] == pytest.approx(open_set.temperature)
    assert reported["negatives_n"] > 0 and 0.0 <= reported["false_accept_rate"] <= 1.0
    assert set(reported["negatives_per_side"]) == {"train", "val", "test"}
    for name in ("open_set.png", "false_accepts.png"):
        assert (run / name).stat().st_size > 1000, name
    card = (run / "MODEL_CARD.md").read_text()
    assert "## Unknown objects" in card and f"{open_set.threshold:.3f}" in card
    assert clf.metadata.training_config["seed"] == 3
    assert clf.metadata.dataset_fingerprint == metrics["dataset_fingerprint"]
    assert "accuracy" in clf.metadata.metrics

    capsys.readouterr()
    assert main(["export", str(run / "best.pt"), "--out", str(tmp_path / "x.onnx")]) == 0
    assert "parity max abs diff" in capsys.readouterr().out
    assert Classifier(tmp_path / "x.onnx").classes == clf.classes
    assert main(["evaluate", str(run / "model.onnx"), str(data), "--out",
                 str(tmp_path / "ev")]) == 0
    _per_class_ok(json.loads((tmp_path / "ev" / "metrics.json").read_text()),
                  {"circle", "square", "triangle"})


def test_cli_bad_input_messages(tmp_path: Path, shapes_dir: MakeDir,
                                capsys: pytest.CaptureFixture[str]) -> None:
    one = shapes_dir("one", classes=("circle",), per_class=3)
    assert main(["train", str(one), "--out", str(tmp_path / "r1"), "--quiet"]) == 1
    assert "rgbd-detect train: error:" in capsys.readouterr().err
    assert not (tmp_path / "r1").exists()
    other = shapes_dir("other", classes=("circle", "hexagon"), per_class=3)
    model = Path(__file__).resolve().parents[2] / "models" / "default" / "model.onnx"
    assert main(["evaluate", str(model), str(other), "--out", str(tmp_path / "ev")]) == 1
    err = capsys.readouterr().err
    assert "are not classes of the model" in err and "hexagon" in err
    assert not (tmp_path / "ev").exists()
    assert main(["export", str(tmp_path / "nope.pt")]) == 1
    assert "checkpoint" in capsys.readouterr().err
    (tmp_path / "fake.pt").write_bytes(b"garbage")
    assert main(["export", str(tmp_path / "fake.pt")]) == 1
    assert "not a readable torch checkpoint" in capsys.readouterr().err
    assert main(["train", str(other), "--out", str(tmp_path / "r2"), "--resume"]) == 1
    assert "nothing to resume" in capsys.readouterr().err


def test_resume_after_interruption_matches_uninterrupted_run(
        tmp_path: Path, shapes_dir: MakeDir, monkeypatch: pytest.MonkeyPatch) -> None:
    import training.train as train_mod

    data = shapes_dir(per_class=5, side=48)
    cfg = TrainConfig(epochs=2, batch_size=8, seed=5, offline_augment=False)
    straight = train(data, tmp_path / "a", cfg, progress=False)
    real = train_mod._write_history
    calls = {"n": 0}

    def crash_once(*args: object) -> None:
        calls["n"] += 1
        if calls["n"] == 1:
            raise KeyboardInterrupt  # killed right after the epoch-1 checkpoint
        real(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(train_mod, "_write_history", crash_once)
    with pytest.raises(KeyboardInterrupt):
        train(data, tmp_path / "b", cfg, progress=False)
    assert not (tmp_path / "b" / "model.onnx").exists()
    resumed = train(data, tmp_path / "b", resume=True, progress=False)
    keys = ("train_loss", "train_accuracy", "val_loss", "val_accuracy")
    a = [[r[k] for k in keys] for r in csv.DictReader((tmp_path / "a" / "history.csv").open())]
    b = [[r[k] for k in keys] for r in csv.DictReader((tmp_path / "b" / "history.csv").open())]
    assert a == b and resumed.metrics["accuracy"] == straight.metrics["accuracy"]


def test_closed_set_run_without_negatives(tmp_path: Path, shapes_dir: MakeDir) -> None:
    data = shapes_dir(per_class=6, side=64)
    cfg = TrainConfig(epochs=1, batch_size=16, threads=1, negatives=NegativesConfig(enabled=False))
    train(data, tmp_path / "run", cfg, progress=False)
    clf = Classifier(tmp_path / "run" / "model.onnx")
    assert clf.metadata.open_set is None and clf.metadata.num_outputs == 3
    assert clf.min_confidence == 0.4
    assert "open_set" not in json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert "closed set" in (tmp_path / "run" / "MODEL_CARD.md").read_text()
