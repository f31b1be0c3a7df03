"""Augmentation presets, the ``auto`` choice, and the digits bar with the defaults."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from segmentation.core.errors import ConfigError
from training.augment import augment, preset_augment, preset_offline_ops
from training.config import AugmentConfig, AugmentPreset, TrainConfig, load_section
from training.data import AUG_OPS

MakeDir = Callable[..., Path]


def test_symbols_and_none_restrict_the_objects_recipe() -> None:
    base = AugmentConfig(rotation_deg=30.0, hflip=True, vflip=True)
    sym = preset_augment(AugmentPreset.SYMBOLS, base, symbols_rotation_deg=10.0)
    assert (sym.hflip, sym.vflip, sym.rotation_deg) == (False, False, 10.0)
    assert sym.background_prob == base.background_prob
    assert preset_augment(AugmentPreset.SYMBOLS, sym, symbols_rotation_deg=10.0) == sym
    assert preset_augment(AugmentPreset.OBJECTS, base, symbols_rotation_deg=10.0) == base
    none = preset_augment(AugmentPreset.NONE, base, symbols_rotation_deg=10.0)
    img = np.random.default_rng(0).integers(0, 255, (40, 40, 3), dtype=np.uint8)
    assert np.array_equal(augment(img, none, np.random.default_rng(1)), img)
    assert preset_offline_ops(AugmentPreset.OBJECTS, offline_augment=True) == AUG_OPS
    assert preset_offline_ops(AugmentPreset.OBJECTS, offline_augment=False) == ()
    assert preset_offline_ops(AugmentPreset.SYMBOLS, offline_augment=True) == ()


def test_preset_from_toml_and_bad_values(tmp_path: Path) -> None:
    path = tmp_path / "t.toml"
    path.write_text('[train]\naugment_preset = "symbols"\nsymbols_rotation_deg = 5.0\n')
    cfg = load_section(TrainConfig, path, "train")
    assert cfg.augment_preset is AugmentPreset.SYMBOLS and cfg.symbols_rotation_deg == 5.0
    assert TrainConfig().augment_preset is AugmentPreset.AUTO
    path.write_text('[train]\naugment_preset = "mirror"\n')
    with pytest.raises(ConfigError,
                       match=r"augment_preset: got 'mirror'; accepted: one of \['auto', 'objects'"):
        load_section(TrainConfig, path, "train")
    with pytest.raises(ConfigError, match="auto_flip_keep"):
        TrainConfig(auto_flip_keep=1.5)


@pytest.mark.parametrize(("figures", "expected"), [
    ((0.70, 0.41, 0.31, 0.10), AugmentPreset.SYMBOLS),   # digits: mirrors lose the class
    ((0.88, 0.81, 0.84, 0.25), AugmentPreset.OBJECTS),   # fruit outlines
    ((0.97, 1.00, 0.90, 0.50), AugmentPreset.OBJECTS),   # faces, one upside-down miss
    ((0.15, 0.10, 0.10, 0.10), AugmentPreset.OBJECTS),   # too weak to tell: the default
])
def test_decide(figures: tuple[float, float, float, float], expected: AugmentPreset) -> None:
    from training.autoaugment import decide

    up, mir, ud, chance = figures
    preset, reason = decide(TrainConfig(), upright=up, mirrored=mir, upside_down=ud,
                            chance=chance)
    assert preset is expected
    assert f"{up:.2f} on upright" in reason


@pytest.mark.train
@pytest.mark.slow
def test_digits_with_the_defaults_reach_the_bar(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """``train DATA --out RUN`` + ``evaluate`` on load_digits (75/25), 8 epochs.

    The defaults but the length: 8 epochs and no time budget, so the result does not depend
    on the machine's load (~35 s on 2 idle cores).  The full default run (150 s) measured
    0.996-1.000 (bench/classifier.py); this short one gets a bar two points under 0.97."""
    pytest.importorskip("torch")
    pytest.importorskip("sklearn")
    from bench.classifier import write_digits
    from service.cli import main

    train_dir, test_dir = write_digits(tmp_path / "digits")
    run = tmp_path / "run"
    t0 = time.perf_counter()
    assert main(["train", str(train_dir), "--out", str(run), "--quiet", "--epochs", "8",
                 "--time-budget", "0"]) == 0
    out = capsys.readouterr().out
    assert "augment: symbols (chosen by auto:" in out
    assert main(["evaluate", str(run / "model.onnx"), str(test_dir), "--out",
                 str(tmp_path / "ev")]) == 0
    seconds = time.perf_counter() - t0
    held = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    trained = json.loads((run / "metrics.json").read_text())
    assert held["n"] == 450
    assert held["accuracy"] >= 0.95, (held["accuracy"], seconds)
    assert trained["augment_preset"] == "symbols"
    choice = trained["augment_choice"]
    assert choice["requested"] == "auto"
    assert choice["evidence"]["val_mirrored"] < choice["evidence"]["val_upright"]
    card = (run / "MODEL_CARD.md").read_text()
    assert "Preset **`symbols`** (chosen by `--augment auto`)" in card
    assert f"**{trained['accuracy']:.4f}**" in card
    config = (run / "config.toml").read_text()
    assert 'augment_preset = "symbols"' in config and "hflip = false" in config


@pytest.mark.train
def test_augment_flag_is_obeyed_and_resumed(tmp_path: Path, shapes_dir: MakeDir,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("torch")
    from service.cli import main

    data = shapes_dir(per_class=5, side=48)
    run = tmp_path / "run"
    assert main(["train", str(data), "--out", str(run), "--quiet", "--epochs", "1",
                 "--augment", "none"]) == 0
    assert "augment: none (as asked" in capsys.readouterr().out
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["augment_preset"] == "none" and metrics["augment_choice"]["evidence"] == {}
    assert "Preset **`none`** (as asked)" in (run / "MODEL_CARD.md").read_text()
    assert main(["train", str(data), "--out", str(run), "--quiet", "--resume",
                 "--epochs", "2"]) == 0
    assert "augment: none (as asked" in capsys.readouterr().out
    assert json.loads((run / "metrics.json").read_text())["epochs_run"] == 2
