"""``--augment auto``: choose the augmentation recipe from evidence on the validation side.

A quick model is trained without flips (the ``symbols`` recipe) for ``auto_probe_steps``
batches of the training crops, then scored on the validation crops upright, mirrored left
to right and turned upside down.  Where a mirror image is still the same object (fruit,
faces, tools), the flipped crops are recognised almost as often as the upright ones and
the ``objects`` recipe (flips, 30-degree turns, backgrounds) is kept; where a mirror image
is another class or no class (digits, letters), the flipped crops lose their class and the
``symbols`` recipe (no flips, small turns) is chosen.  The measure is the share of the
upright skill (accuracy above chance) that survives on the flipped crops, averaged over the
two flips (``auto_flip_keep``).  Everything derives from the seed:
the same data and seed give the same choice.
"""

from __future__ import annotations

import dataclasses
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch.nn import functional as F  # noqa: N812
from tqdm import tqdm

from models.nets import ClassifierNet, build
from training.augment import preset_augment, preset_offline_ops
from training.config import AugmentPreset, TrainConfig
from training.trainset import TrainData, class_weights

__all__ = ["AugmentChoice", "choose_preset", "decide", "resolve_augment"]

_PROBE_SEED = 0x5EED  # second RNG key of the probe (the training epochs use 1, 2, ...)


@dataclass(frozen=True, slots=True)
class AugmentChoice:
    """The recipe a run trains with, what was asked for and why."""

    preset: AugmentPreset
    requested: AugmentPreset
    reason: str
    evidence: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"preset": self.preset.value, "requested": self.requested.value,
                "reason": self.reason, "evidence": dict(self.evidence)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AugmentChoice:
        return cls(AugmentPreset(data["preset"]), AugmentPreset(data["requested"]),
                   str(data["reason"]), {k: float(v) for k, v in data["evidence"].items()})

    def summary(self) -> str:
        """One line for the run's output."""
        how = "chosen by auto" if self.requested is AugmentPreset.AUTO else "as asked"
        return f"augment: {self.preset.value} ({how}: {self.reason})"


def _probe_batches(candidates: NDArray[np.int64], cfg: TrainConfig) -> list[NDArray[np.int64]]:
    """Index batches of the probe: seeded permutations of ``candidates``, repeated as needed."""
    rng = np.random.default_rng([cfg.seed, _PROBE_SEED])
    n = len(candidates)
    bs = min(cfg.batch_size, n)
    order = np.concatenate([candidates[rng.permutation(n)]
                            for _ in range(math.ceil(cfg.auto_probe_steps * bs / n))])
    return [order[k * bs:(k + 1) * bs] for k in range(cfg.auto_probe_steps)]


@torch.no_grad()
def _accuracy(model: ClassifierNet, x: NDArray[np.float32], y: NDArray[np.int64]) -> float:
    model.eval()
    hits = 0
    for i in range(0, len(x), 256):
        logits = model.logits(torch.from_numpy(np.ascontiguousarray(x[i:i + 256])))
        hits += int((logits.argmax(1).numpy() == y[i:i + 256]).sum())
    return hits / max(1, len(y))


def _quick_model(data: TrainData, cfg: TrainConfig, *, progress: bool) -> ClassifierNet:
    """A model trained briefly on the photos of the classes (no offline copies, no other
    crops) with the symbols recipe."""
    c = len(data.classes)
    tags = data.train_ops + (None,) * (len(data.train_images) - len(data.train_ops))
    photos = np.asarray([i for i, (op, label) in enumerate(zip(tags, data.train_labels,
                                                               strict=True))
                         if op is None and label < c], np.int64)
    probe_cfg = dataclasses.replace(cfg, augment=preset_augment(
        AugmentPreset.SYMBOLS, cfg.augment, symbols_rotation_deg=cfg.symbols_rotation_deg))
    batches = _probe_batches(photos, cfg)
    rng = np.random.default_rng([cfg.seed, _PROBE_SEED, 1])
    torch.manual_seed(cfg.seed * 100_003 + _PROBE_SEED)
    model = build(cfg.arch, c)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps = len(batches)
    warm = max(1, steps // 10)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min(
        (s + 1) / warm, 0.5 * (1.0 + math.cos(math.pi * min(1.0, s / steps)))))
    weights = (torch.from_numpy(class_weights(data.train_labels[photos], c))
               if cfg.balance == "weights" else None)
    model.train()
    pool = ThreadPoolExecutor(max_workers=1)  # the next batch is augmented meanwhile
    try:
        pending = pool.submit(data.batch, batches[0], probe_cfg, rng)
        bar = tqdm(range(steps), desc="augment auto check", unit="batch", leave=False,
                   disable=not progress)
        for b in bar:
            x, y = pending.result()
            if b + 1 < steps:
                pending = pool.submit(data.batch, batches[b + 1], probe_cfg, rng)
            loss = F.cross_entropy(model.logits(torch.from_numpy(x)), torch.from_numpy(y),
                                   weight=weights, label_smoothing=cfg.label_smoothing)
            opt.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            opt.step()
            sched.step()
        bar.close()
    finally:
        pool.shutdown()
    return model


def choose_preset(data: TrainData, cfg: TrainConfig, *, progress: bool = True) -> AugmentChoice:
    """The recipe for ``data``: ``cfg.augment_preset`` unless it is ``auto``, then the check
    of the module docstring."""
    if cfg.augment_preset is not AugmentPreset.AUTO:
        return AugmentChoice(cfg.augment_preset, cfg.augment_preset, "given by --augment or "
                             "train.augment_preset")
    t0 = time.perf_counter()
    model = _quick_model(data, cfg, progress=progress)
    known = data.val_y < len(data.classes)  # the classes' crops (not negatives, if any)
    x, y = data.val_x[known], data.val_y[known]
    upright = _accuracy(model, x, y)
    mirrored = _accuracy(model, x[..., ::-1], y)
    upside_down = _accuracy(model, x[:, :, ::-1, :], y)
    chance = float(np.bincount(y).max()) / max(1, len(y))  # always answering the largest class
    preset, reason = decide(cfg, upright=upright, mirrored=mirrored, upside_down=upside_down,
                            chance=chance)
    evidence = {"val_upright": upright, "val_mirrored": mirrored, "val_upside_down": upside_down,
                "chance": chance, "val_n": float(len(y)), "steps": float(cfg.auto_probe_steps),
                "seconds": time.perf_counter() - t0}
    return AugmentChoice(preset, AugmentPreset.AUTO, reason, evidence)


def decide(cfg: TrainConfig, *, upright: float, mirrored: float, upside_down: float,
           chance: float) -> tuple[AugmentPreset, str]:
    """``objects`` or ``symbols`` from the quick model's validation accuracies, and why."""
    figures = (f"a quick model trained without flips scores {upright:.2f} on upright validation "
               f"crops, {mirrored:.2f} mirrored, {upside_down:.2f} upside down (chance "
               f"{chance:.2f})")
    skill = (upright - chance) / max(1e-9, 1.0 - chance)
    if skill < cfg.auto_min_skill:
        return AugmentPreset.OBJECTS, f"{figures}: too weak to tell, kept the objects default"
    kept = ((mirrored + upside_down) / 2.0 - chance) / max(1e-9, upright - chance)
    if kept >= cfg.auto_flip_keep:
        return AugmentPreset.OBJECTS, (f"{figures}: flipped crops keep {kept:.0%} of the upright "
                                       "skill, flips keep the class")
    return AugmentPreset.SYMBOLS, (f"{figures}: flipped crops keep only {kept:.0%} of the upright "
                                   f"skill (below {cfg.auto_flip_keep:.0%}), a mirror image is "
                                   "another class: no flips, small rotations")


def resolve_augment(data: TrainData, cfg: TrainConfig, *, progress: bool = True,
                    ) -> tuple[TrainConfig, TrainData, AugmentChoice]:
    """The configuration with the chosen preset applied (its ``augment`` table restricted),
    the training data with only the preset's offline copies, and the choice."""
    choice = choose_preset(data, cfg, progress=progress)
    resolved = dataclasses.replace(
        cfg, augment_preset=choice.preset,
        augment=preset_augment(choice.preset, cfg.augment,
                               symbols_rotation_deg=cfg.symbols_rotation_deg))
    ops = preset_offline_ops(choice.preset, offline_augment=cfg.offline_augment)
    return resolved, data.with_offline_ops(ops), choice
