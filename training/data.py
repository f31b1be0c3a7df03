"""Class folders of images: listing, checking, reading, grouping by source photo (no torch).

A data folder holds one sub-folder per class with PNG or JPEG images of any size, color or
grayscale.  Augmented copies written by ``dataset build --augment`` are named
``<stem>__<op>.png``; :func:`source_key` maps them back to their photo, so a split never
puts copies of one photo on both sides.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from models.metadata import UNKNOWN
from models.preprocess import as_bgr
from segmentation.core.errors import ValidationError
from training.config import DatasetError

__all__ = [
    "AUG_OPS",
    "IMAGE_SUFFIXES",
    "DataIndex",
    "fingerprint",
    "list_class_images",
    "load_images",
    "negatives_dir",
    "read_image",
    "scan",
    "source_key",
]

IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg"})
#: the original's five offline augmentations, in file-name form
AUG_OPS = ("vflip", "hflip", "rot30", "noise", "blur")
_AUG_RE = re.compile(r"^(?P<stem>.+)__(?P<op>" + "|".join(AUG_OPS) + r")$")
_MAX_LISTED = 5


def source_key(relpath: str) -> tuple[str, str | None]:
    """(``class/stem`` of the source photo, augmentation op or None) of a data-folder file."""
    p = Path(relpath)
    m = _AUG_RE.match(p.stem)
    stem, op = (m.group("stem"), m.group("op")) if m else (p.stem, None)
    return f"{p.parent.as_posix()}/{stem}", op


def _listing(items: Sequence[str]) -> str:
    shown = ", ".join(items[:_MAX_LISTED])
    return shown + (f" and {len(items) - _MAX_LISTED} more" if len(items) > _MAX_LISTED else "")


def negatives_dir(root: str | Path) -> Path | None:
    """A data folder's ``unknown/`` sub-folder (your own negatives, not a class), if any."""
    p = Path(root) / UNKNOWN
    return p if p.is_dir() else None


def list_class_images(root: Path) -> dict[str, list[Path]]:
    """Class name -> sorted image files, for every non-hidden sub-folder of ``root`` but
    ``unknown/`` (negatives: crops of nothing the model knows, see :func:`negatives_dir`).

    Raises DatasetError for a missing folder, no class folders or empty class folders.
    """
    if not root.is_dir():
        raise DatasetError(f"data folder {root}: not found or not a folder")
    classes: dict[str, list[Path]] = {}
    for sub in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")
                      and p.name != UNKNOWN):
        classes[sub.name] = sorted(f for f in sub.iterdir() if f.is_file()
                                   and f.suffix.lower() in IMAGE_SUFFIXES
                                   and not f.name.startswith("."))
    if not classes:
        raise DatasetError(f"data folder {root}: no class sub-folders (expected one folder of "
                           "PNG/JPEG images per class)")
    empty = [c for c, files in classes.items() if not files]
    if empty:
        raise DatasetError(f"data folder {root}: class folder(s) with no PNG/JPEG images: "
                           f"{_listing(empty)}")
    return classes


@dataclass(frozen=True, slots=True)
class DataIndex:
    """The images of a data folder: ``paths[i]`` (relative, posix) has label ``labels[i]``."""

    root: Path
    classes: tuple[str, ...]
    paths: tuple[str, ...]
    labels: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.paths)

    def subset(self, relpaths: Iterable[str]) -> DataIndex:
        """The index restricted to ``relpaths`` (DatasetError for a path not in the folder)."""
        pos = {p: i for i, p in enumerate(self.paths)}
        wanted = list(relpaths)
        missing = [p for p in wanted if p not in pos]
        if missing:
            raise DatasetError(f"data folder {self.root}: {len(missing)} file(s) of the split are "
                               f"missing: {_listing(missing)}")
        idx = [pos[p] for p in wanted]
        return DataIndex(self.root, self.classes, tuple(wanted), self.labels[idx].copy())


def scan(root: str | Path, *, min_classes: int = 2) -> DataIndex:
    """Index a data folder; DatasetError when it has fewer than ``min_classes`` classes."""
    r = Path(root)
    classes = list_class_images(r)
    if len(classes) < min_classes:
        raise DatasetError(f"data folder {r}: {len(classes)} class folder(s) "
                           f"({', '.join(classes)}); a classifier needs at least {min_classes}")
    names = tuple(classes)
    paths: list[str] = []
    labels: list[int] = []
    for k, name in enumerate(names):
        for f in classes[name]:
            paths.append(f"{name}/{f.name}")
            labels.append(k)
    return DataIndex(r, names, tuple(paths), np.asarray(labels, dtype=np.int64))


def read_image(path: Path) -> NDArray[np.uint8] | None:
    """The image at ``path`` as BGR uint8, or None when it cannot be decoded."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError:
        return None
    if data.size == 0:
        return None
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None:
        return None
    try:
        return as_bgr(np.asarray(img))
    except ValidationError:
        return None


def load_images(index: DataIndex, *, min_side: int = 16) -> list[NDArray[np.uint8]]:
    """Read every image of ``index``; one DatasetError listing all unreadable or tiny files."""
    images: list[NDArray[np.uint8]] = []
    bad: list[str] = []
    for rel in index.paths:
        img = read_image(index.root / rel)
        if img is None:
            bad.append(f"{rel} (unreadable)")
            continue
        if min(img.shape[:2]) < min_side:
            bad.append(f"{rel} ({img.shape[1]}x{img.shape[0]} px, below {min_side} px)")
            continue
        images.append(img)
    if bad:
        raise DatasetError(f"data folder {index.root}: {len(bad)} unusable image(s): "
                           f"{_listing(bad)}; remove or replace them")
    return images


def fingerprint(index: DataIndex) -> str:
    """sha256 over the sorted relative paths and the bytes of every file of ``index``."""
    h = hashlib.sha256()
    for rel in sorted(index.paths):
        h.update(rel.encode("utf-8") + b"\0")
        h.update(hashlib.sha256((index.root / rel).read_bytes()).digest())
    return "sha256:" + h.hexdigest()
