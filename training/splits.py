"""Train/validation/test splits by source photo, stratified by class, seeded, saved as JSON."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from segmentation.core.settings import atomic_write_text
from training.config import DatasetError
from training.data import DataIndex, source_key

__all__ = ["SPLIT_FORMAT", "Split", "load_split", "make_split", "save_split", "split_from_dict"]

SPLIT_FORMAT = "rgbd-detect-split/1"


@dataclass(frozen=True, slots=True, kw_only=True)
class Split:
    """Relative paths of each side; held-out sides hold only un-augmented files."""

    classes: tuple[str, ...]
    train: tuple[str, ...]
    val: tuple[str, ...]
    test: tuple[str, ...]
    seed: int
    val_fraction: float
    test_fraction: float

    def to_dict(self) -> dict[str, Any]:
        return {"format": SPLIT_FORMAT, "seed": self.seed, "val_fraction": self.val_fraction,
                "test_fraction": self.test_fraction, "classes": list(self.classes),
                "train": list(self.train), "val": list(self.val), "test": list(self.test)}


def make_split(index: DataIndex, *, seed: int, val_fraction: float,
               test_fraction: float) -> Split:
    """Split ``index`` by source photo, per class, with a seeded shuffle.

    Each class needs at least one photo on each side that has a non-zero fraction, and
    one more for training; DatasetError otherwise.
    """
    groups: dict[str, list[int]] = {}
    for i, rel in enumerate(index.paths):
        groups.setdefault(source_key(rel)[0], []).append(i)
    rng = np.random.default_rng(seed)
    sides: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for k, name in enumerate(index.classes):
        keys = sorted(g for g, members in groups.items() if index.labels[members[0]] == k)
        n = len(keys)
        n_test = max(1, round(test_fraction * n)) if test_fraction > 0 else 0
        n_val = max(1, round(val_fraction * n))
        if n - n_test - n_val < 1:
            raise DatasetError(
                f"class {name!r}: {n} source photo(s); a split with validation"
                f"{' and test' if n_test else ''} sides needs at least {n_test + n_val + 1}")
        order = [keys[j] for j in rng.permutation(n)]
        for side, chosen in (("test", order[:n_test]), ("val", order[n_test:n_test + n_val]),
                             ("train", order[n_test + n_val:])):
            for g in sorted(chosen):
                members = [index.paths[i] for i in groups[g]]
                originals = [p for p in members if source_key(p)[1] is None]
                # held-out sides are scored on the photos themselves, not on augmented copies
                sides[side] += members if side == "train" or not originals else originals
    return Split(classes=index.classes, train=tuple(sides["train"]), val=tuple(sides["val"]),
                 test=tuple(sides["test"]), seed=seed, val_fraction=val_fraction,
                 test_fraction=test_fraction)


def save_split(split: Split, path: str | os.PathLike[str]) -> None:
    atomic_write_text(path, json.dumps(split.to_dict(), indent=1) + "\n")


def load_split(path: str | os.PathLike[str]) -> Split:
    """Read a split file written by :func:`save_split`; DatasetError when it is not one."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise DatasetError(f"split file {p}: not found") from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"split file {p}: not readable JSON ({err})") from err
    if not isinstance(data, dict) or data.get("format") != SPLIT_FORMAT:
        raise DatasetError(f"split file {p}: not an rgbd-detect split ({SPLIT_FORMAT})")
    return split_from_dict(data, source=f"split file {p}")


def split_from_dict(data: dict[str, Any], *, source: str = "split") -> Split:
    """A :class:`Split` from its :meth:`Split.to_dict` form; DatasetError for a bad one."""
    try:
        return Split(classes=tuple(str(c) for c in data["classes"]),
                     train=tuple(str(x) for x in data["train"]),
                     val=tuple(str(x) for x in data["val"]),
                     test=tuple(str(x) for x in data["test"]), seed=int(data["seed"]),
                     val_fraction=float(data["val_fraction"]),
                     test_fraction=float(data["test_fraction"]))
    except (KeyError, TypeError, ValueError) as err:
        raise DatasetError(f"{source}: missing or bad field ({err})") from err
