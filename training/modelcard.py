"""``MODEL_CARD.md`` of a run folder, in the shape of the shipped cards (models/*/MODEL_CARD.md).

Written by ``train`` after ``metrics.json``, atomically (temp file and ``os.replace``), from
the held-out metrics, the effective configuration and the training data: what the model
is, what it was trained on and with which augmentation recipe (and why), how to reproduce
it, and its per-class figures.
"""

from __future__ import annotations

import os
import sys
from collections import Counter
from pathlib import Path
from typing import Any

from models.archs import ARCH_SPECS, Arch
from models.metadata import software_version
from segmentation.core.settings import atomic_write_text
from training.config import TrainConfig
from training.data import source_key
from training.trainset import TrainData

__all__ = ["MODEL_CARD", "model_card", "write_model_card"]

MODEL_CARD = "MODEL_CARD.md"

_ARCH_TEXT = {
    Arch.FAST: "conv+BN 16/32/64/128/128, global average pooling, softmax",
    Arch.SEED: "the original: conv3x3 16/32/64, dense 512, softmax",
}


def _counts(paths: tuple[str, ...]) -> Counter[str]:
    return Counter(source_key(p)[0].split("/", 1)[0] for p in paths)


def _data_section(data: TrainData, data_dir: str | os.PathLike[str], cfg: TrainConfig,
                  ) -> list[str]:
    sides = {s: _counts(getattr(data.split, s)) for s in ("train", "val", "test")}
    rows = ["| class | train | validation | test |", "| --- | --- | --- | --- |"]
    rows += [f"| {c} | {sides['train'][c]} | {sides['val'][c]} | {sides['test'][c]} |"
             for c in data.classes]
    return [
        "## Data", "",
        f"`{data_dir}`, {len(data.index)} images in {len(data.classes)} class folders, "
        f"fingerprint `{data.fingerprint}`.  Split (`split.json`, by source photo, stratified, "
        f"seed {data.split.seed}): {len(data.split.train)} train / {len(data.split.val)} "
        f"validation / {len(data.split.test)} test files; {len(data.epoch_labels(cfg))} training "
        "crops per epoch (negatives included), each re-augmented on the fly.", "", *rows, ""]


def _augment_section(metrics: dict[str, Any], cfg: TrainConfig) -> list[str]:
    choice = metrics["augment_choice"]
    a = cfg.augment
    flips = ", ".join(n for n, on in (("horizontal", a.hflip), ("vertical", a.vflip)) if on)
    how = "chosen by `--augment auto`" if choice["requested"] == "auto" else "as asked"
    lines = ["## Augmentation", "",
             f"Preset **`{choice['preset']}`** ({how}): {choice['reason']}.", "",
             f"On the fly: background replaced with probability {a.background_prob:g}, zoom "
             f"{a.scale[0]:g}-{a.scale[1]:g}, rotation ±{a.rotation_deg:g}°, shift "
             f"±{a.shift_fraction:g} of the side, flips: {flips or 'none'}, brightness/contrast "
             f"±{a.brightness:g}/±{a.contrast:g}, blur {a.blur_prob:g}, noise up to "
             f"{a.noise_std:g}.", ""]
    ev = choice.get("evidence", {})
    if ev:
        lines += [f"The check: {int(ev['steps'])} batches of a quick model without flips, "
                  f"then {int(ev['val_n'])} validation crops scored upright "
                  f"{ev['val_upright']:.3f}, mirrored {ev['val_mirrored']:.3f}, upside down "
                  f"{ev['val_upside_down']:.3f} (chance {ev['chance']:.3f}); "
                  f"{ev['seconds']:.1f} s, counted in the training time.", ""]
    return lines


def _open_set_row(metrics: dict[str, Any]) -> str:
    o = metrics.get("open_set")
    if not o:
        return ("| unknown | closed set (trained without negatives): every crop gets a class "
                f"unless its p is below {float(metrics['predict_percent']):g} |")
    return (f"| unknown | learned from negatives; calibrated p below **{o['threshold']:.3f}** "
            f"(temperature {o['temperature']:.3f}, chosen for "
            f"{o['target_false_accept_rate']:.1%} false accepts on validation negatives) |")


def _open_set_section(metrics: dict[str, Any]) -> list[str]:
    o = metrics.get("open_set")
    if not o:
        return []
    per = o["negatives_per_side"]
    v = o["val"]
    return [
        "## Unknown objects", "",
        f"Trained with an `unknown` output on negative crops ({per.get('train', 0)} train / "
        f"{per.get('val', 0)} validation / {per.get('test', 0)} test, split by source: the "
        "shipped negative photos, procedural textures, generated clutter and the data folder's "
        "`unknown/`; docs/training.md).  On the validation side the temperature "
        f"{o['temperature']:.3f} minimised the NLL, and the threshold {o['threshold']:.3f} "
        f"let {v['false_accept_rate']:.1%} of {v['negatives_n']} negatives through (target "
        f"{o['target_false_accept_rate']:.1%}) and accepted {v['known_accepted_rate']:.1%} of "
        f"{v['known_n']} known crops.", "",
        "| held-out | figure |", "| --- | --- |",
        f"| known crops given their class (a rejection counts as a mistake) | "
        f"**{o['known_accuracy']:.4f}** of {o['known_n']} |",
        f"| known crops accepted | {o['known_accepted_rate']:.1%} |",
        f"| {o['negatives_side']} negatives given a class (false accepts) | "
        f"**{o['false_accept_rate']:.1%}** of {o['negatives_n']} |", "",
        "`open_set.png` shows the calibrated confidence of known crops and negatives against "
        "the threshold, `false_accepts.png` the negatives that still got a class.", "",
        *([f"**Warning:** {v['warning']}.", ""] if v.get("warning") else [])]


def model_card(run_dir: str | os.PathLike[str], metrics: dict[str, Any], cfg: TrainConfig,
               data: TrainData, data_dir: str | os.PathLike[str]) -> str:
    """The Markdown text of the card of the run in ``run_dir``."""
    run = Path(run_dir)
    spec = ARCH_SPECS[cfg.arch]
    side = metrics.get("subset", "test")
    n, acc = int(metrics["n"]), float(metrics["accuracy"])
    right = round(acc * n)
    per = metrics["per_class"]
    lines = [
        f"# Model card: `{run / 'model.onnx'}`", "",
        f"Written by `rgbd-detect train` (rgbd-detect {software_version()}); every figure "
        f"below is from this run's `metrics.json`.", "",
        "| | |", "| --- | --- |",
        f"| architecture | `{cfg.arch.value}` ({spec.input_size}x{spec.input_size} "
        f"{spec.channel_order.value.upper()} input, {_ARCH_TEXT[cfg.arch]}) |",
        f"| parameters | {int(metrics['parameters']):,} |",
        f"| file | {int(metrics['onnx_bytes']):,} bytes, ONNX, dynamic batch, rgbd-detect "
        "metadata |",
        f"| classes | {', '.join(f'`{c}`' for c in data.classes)} |",
        f"| preprocessing | resize the crop to {spec.input_size}x{spec.input_size} (area), BGR -> "
        f"{spec.channel_order.value.upper()}, /255, (x - {spec.mean[0]:g}) / {spec.std[0]:g} |",
        f"| held-out {side} accuracy | **{acc:.4f}** ({right} of {n} crops), macro F1 "
        f"{float(metrics['macro_f1']):.3f} |",
        f"| training time | {float(metrics['train_seconds']):.1f} s, "
        f"{int(metrics['epochs_run'])} epochs (best epoch {int(metrics['best_epoch'])}), "
        f"{cfg.threads} torch thread(s) |",
        f"| augmentation | `{metrics['augment_preset']}` |",
        _open_set_row(metrics),
        f"| parity torch vs onnxruntime | max abs difference "
        f"{float(metrics['parity_max_abs_diff']):.1e} |", "",
        *_data_section(data, data_dir, cfg),
        *_augment_section(metrics, cfg),
        *_open_set_section(metrics),
        "## Reproduce", "",
        "```",
        f"rgbd-detect train {data_dir} --config {run / 'config.toml'} --split "
        f"{run / 'split.json'} --out NEW_RUN_DIR",
        "```", "",
        "`config.toml` holds the effective settings (the chosen preset included), so the run "
        "repeats without the check; the seed fixes the split, the weights, the sampling and "
        "the augmentation"
        + (f"; the time budget ({cfg.time_budget_s:g} s) can end it at another epoch on a "
           "slower machine." if cfg.time_budget_s else "."), "",
        f"## Metrics ({side} side, {n} crops)", "",
        "| class | precision | recall | F1 | support |", "| --- | --- | --- | --- | --- |",
        *[f"| {c} | {r['precision']:.3f} | {r['recall']:.3f} | {r['f1']:.3f} | {r['support']} |"
          for c, r in per.items()], "",
        f"Confusion (rows true, columns predicted, order as above): `{metrics['confusion']}`. "
        "`confusion.png`, `worst.png` (the most confident mistakes), `learning_curve.png` and "
        "`history.csv` are beside this card.", "",
        "## Limits", "",
        f"* {n} held-out crops from the same folder as the training crops: one crop is "
        f"{100.0 / max(1, n):.1f} points of accuracy, and crops of other objects, cameras or "
        "backgrounds than the folder's may score lower.",
        f"* Python {sys.version_info.major}.{sys.version_info.minor}; the figures were measured "
        "on the machine that trained.", ""]
    return "\n".join(lines)


def write_model_card(run_dir: str | os.PathLike[str], metrics: dict[str, Any], cfg: TrainConfig,
                     data: TrainData, data_dir: str | os.PathLike[str]) -> Path:
    """Write ``run_dir/MODEL_CARD.md`` atomically; its path."""
    path = Path(run_dir) / MODEL_CARD
    atomic_write_text(path, model_card(run_dir, metrics, cfg, data, data_dir))
    return path
