"""In-memory training data: the checked data folder, its split, augmented batches.

Training crops are kept at a working side a little above the network input (so zoom and
rotation have pixels to work with) and expanded x6 by the original's offline operations;
each batch gets fresh random augmentation and then :func:`models.preprocess.preprocess`,
the function the classifier uses.  Held-out crops go through ``preprocess`` only.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from models.archs import ARCH_SPECS, ArchSpec
from models.preprocess import preprocess, resize_square
from training.augment import augment, offline_variants, preset_offline_ops
from training.config import DatasetError, TrainConfig
from training.data import DataIndex, fingerprint, load_images, negatives_dir, scan, source_key
from training.negatives import Negative, negative_crops
from training.splits import Split, load_split, make_split

__all__ = ["TrainData", "class_weights", "prepare", "split_negatives"]


@dataclass(frozen=True, slots=True)
class TrainData:
    """Everything one training run reads, prepared once."""

    index: DataIndex
    split: Split
    fingerprint: str
    spec: ArchSpec
    train_images: tuple[NDArray[np.uint8], ...]
    train_labels: NDArray[np.int64]
    val_x: NDArray[np.float32]
    val_y: NDArray[np.int64]
    test_x: NDArray[np.float32]
    test_y: NDArray[np.int64]
    train_ops: tuple[str | None, ...] = ()
    """Per training crop, the offline copy it is (an ``AUG_OPS`` name) or None for a photo."""
    val_negatives: tuple[NDArray[np.uint8], ...] = ()
    """Validation negative crops (also in ``val_x`` with label ``len(classes)``)."""
    test_negatives: tuple[NDArray[np.uint8], ...] = ()
    """Held-out negative crops, for the false-accept rate (not in ``test_x``)."""
    negative_counts: dict[str, int] | None = None
    """Negative crops per split side (train, val, test); None: trained without negatives."""
    val_negative_sources: tuple[str, ...] = ()
    """The source of each validation negative (the threshold weighs every source alike)."""

    @property
    def classes(self) -> tuple[str, ...]:
        return self.index.classes

    @property
    def open_set(self) -> bool:
        """Whether the network gets an ``unknown`` output (trained on negatives)."""
        return self.negative_counts is not None

    @property
    def num_outputs(self) -> int:
        return len(self.classes) + int(self.open_set)

    def negatives_per_epoch(self, cfg: TrainConfig) -> int:
        """How many of the training negatives an epoch draws: all of them, or at most
        ``negatives.max_class_ratio`` times the largest class's crops."""
        c = len(self.classes)
        n_neg = int((self.train_labels == c).sum())
        largest = int(np.bincount(self.train_labels[self.train_labels < c], minlength=c).max())
        return min(n_neg, max(1, math.ceil(cfg.negatives.max_class_ratio * largest)))

    def epoch_pool(self, cfg: TrainConfig, rng: np.random.Generator) -> NDArray[np.int64]:
        """The training crops of one epoch (indices, unordered): every class crop and a fresh
        draw of :meth:`negatives_per_epoch` negatives."""
        if not self.open_set:
            return np.arange(len(self.train_images), dtype=np.int64)
        neg = self.train_labels == len(self.classes)
        drawn = rng.choice(np.flatnonzero(neg), self.negatives_per_epoch(cfg), replace=False)
        return np.concatenate([np.flatnonzero(~neg), np.sort(drawn)]).astype(np.int64)

    def epoch_labels(self, cfg: TrainConfig) -> NDArray[np.int64]:
        """The labels an epoch holds (its class counts: the loss weights are made from them)."""
        c = len(self.classes)
        known = self.train_labels[self.train_labels < c]
        if not self.open_set:
            return self.train_labels
        return np.concatenate([known, np.full(self.negatives_per_epoch(cfg), c, np.int64)])

    def net_input(self, crops: Sequence[NDArray[np.uint8]]) -> NDArray[np.float32]:
        s = self.spec
        return preprocess(crops, size=s.input_size, channel_order=s.channel_order,
                          mean=s.mean, std=s.std)

    def batch(self, indices: NDArray[np.int64], cfg: TrainConfig,
              rng: np.random.Generator) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
        """An augmented, preprocessed training batch."""
        crops = [augment(self.train_images[i], cfg.augment, rng) for i in indices]
        return self.net_input(crops), self.train_labels[indices]

    def with_offline_ops(self, ops: Sequence[str]) -> TrainData:
        """The same data keeping only the offline copies named in ``ops`` (photos always)."""
        tags = self.train_ops + (None,) * (len(self.train_images) - len(self.train_ops))
        keep = [i for i, op in enumerate(tags) if op is None or op in ops]
        if len(keep) == len(self.train_images):
            return self
        return dataclasses.replace(
            self, train_images=tuple(self.train_images[i] for i in keep),
            train_labels=self.train_labels[keep], train_ops=tuple(tags[i] for i in keep))


def _check_split(split: Split, index: DataIndex) -> None:
    if split.classes != index.classes:
        raise DatasetError(f"split classes {list(split.classes)} differ from the data folder's "
                           f"{list(index.classes)}")
    for side in ("train", "val"):
        if not getattr(split, side):
            raise DatasetError(f"split: the {side} side is empty")


def prepare(data_dir: str | Path, cfg: TrainConfig, *, split_file: str | Path | None = None,
            seed_split: Split | None = None) -> TrainData:
    """Scan, check and load ``data_dir``; split it (or use ``split_file``); build the arrays."""
    index = scan(data_dir)
    images = load_images(index)
    by_path = dict(zip(index.paths, images, strict=True))
    split = seed_split or (load_split(split_file) if split_file else make_split(
        index, seed=cfg.seed, val_fraction=cfg.val_fraction, test_fraction=cfg.test_fraction))
    _check_split(split, index)
    train_idx = index.subset(split.train)
    spec = ARCH_SPECS[cfg.arch]
    work = math.ceil(spec.input_size * 1.25)
    rng = np.random.default_rng([cfg.seed, 6])
    has_copies = {source_key(p)[0] for p in split.train if source_key(p)[1] is not None}
    allowed = preset_offline_ops(cfg.augment_preset, offline_augment=cfg.offline_augment)
    crops: list[NDArray[np.uint8]] = []
    labels: list[int] = []
    ops: list[str | None] = []
    for rel, label in zip(train_idx.paths, train_idx.labels, strict=True):
        key, op = source_key(rel)
        if op is not None and op not in allowed:
            continue  # a copy on disk (dataset build --augment) the preset does not train on
        img = resize_square(by_path[rel], work)
        crops.append(img)
        labels.append(int(label))
        ops.append(op)
        if allowed and op is None and key not in has_copies:
            for name, variant in offline_variants(img, rng=rng).items():
                if name in allowed:
                    crops.append(variant)
                    labels.append(int(label))
                    ops.append(name)
    present = set(labels)
    missing = [c for k, c in enumerate(index.classes) if k not in present]
    if missing:
        raise DatasetError(f"split: no training image for class(es) {missing}")

    def held_out(paths: Sequence[str]) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
        sub = index.subset(paths)
        s = spec
        x = preprocess([by_path[p] for p in sub.paths], size=s.input_size,
                       channel_order=s.channel_order, mean=s.mean, std=s.std)
        return x, sub.labels

    val_x, val_y = held_out(split.val)
    test_x, test_y = held_out(split.test)
    if not cfg.negatives.enabled:
        return TrainData(index, split, fingerprint(index), spec, tuple(crops),
                         np.asarray(labels, np.int64), val_x, val_y, test_x, test_y, tuple(ops))
    own = negatives_dir(data_dir)
    sides = split_negatives(negative_crops(index.classes, cfg.negatives, seed=cfg.seed,
                                           extra_dirs=[own] if own else []), cfg)
    neg = len(index.classes)  # the unknown output: last
    crops.extend(resize_square(n.image, work) for n in sides["train"])
    labels.extend([neg] * len(sides["train"]))
    ops.extend([None] * len(sides["train"]))
    val_neg = [n.image for n in sides["val"]]
    neg_x = preprocess(val_neg, size=spec.input_size, channel_order=spec.channel_order,
                       mean=spec.mean, std=spec.std)
    return TrainData(index, split, fingerprint(index), spec, tuple(crops),
                     np.asarray(labels, np.int64), np.concatenate([val_x, neg_x]),
                     np.concatenate([val_y, np.full(len(neg_x), neg, np.int64)]), test_x, test_y,
                     tuple(ops), tuple(val_neg), tuple(n.image for n in sides["test"]),
                     {k: len(v) for k, v in sides.items()}, tuple(n.source for n in sides["val"]))


def split_negatives(negatives: Sequence[Negative], cfg: TrainConfig) -> dict[str, list[Negative]]:
    """The negative crops by split side, each source whole on one side (the config's
    fractions of the sources, at least one held out for validation)."""
    sources = sorted({n.source for n in negatives})
    if len(sources) < 2:
        raise DatasetError(f"negatives: {len(sources)} source(s); need at least 2 (a training "
                           "and a validation side), or turn negatives off")
    order = np.random.default_rng([cfg.seed, 78]).permutation(len(sources))
    n_val = max(1, round(cfg.val_fraction * len(sources)))
    n_test = round(cfg.test_fraction * len(sources))
    side = {sources[i]: ("val" if r < n_val else "test" if r < n_val + n_test else "train")
            for r, i in enumerate(order.tolist())}
    out: dict[str, list[Negative]] = {"train": [], "val": [], "test": []}
    for n in negatives:
        out[side[n.source]].append(n)
    return out


def class_weights(labels: NDArray[np.int64], num_classes: int) -> NDArray[np.float32]:
    """Inverse-frequency weights, mean 1 over the samples: n / (C * n_c)."""
    counts = np.bincount(labels, minlength=num_classes).astype(np.float64)
    w = np.divide(len(labels), num_classes * counts, out=np.zeros(num_classes),
                  where=counts > 0)
    return w.astype(np.float32)
