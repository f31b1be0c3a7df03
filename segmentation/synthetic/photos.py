"""The labeled fruit photo subset shipped with the package, and silhouettes cut from it.

The files under ``photos/fruits360_subset/{Training,Validation}/<class>/`` are 100x100 images
of a fruit on white (the folder is the label).  In this subset they are dark outlines on white,
cut off where the fruit meets the image border, so the silhouette is the white region the
outline encloses (together with the border), plus the outline itself.
"""

from __future__ import annotations

import functools
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.core.errors import FormatError
from segmentation.synthetic.config import FruitTexture, PhotoSplit

__all__ = ["PHOTO_ROOT", "Photo", "cut_silhouette", "load_photos", "photo_classes", "photos_by_class"]

PHOTO_ROOT = Path(__file__).resolve().parent / "photos" / "fruits360_subset"
"""Root of the shipped subset (Training/ and Validation/ below it)."""

_SPLIT_FOLDERS = {PhotoSplit.TRAINING: ("Training",), PhotoSplit.VALIDATION: ("Validation",),
                  PhotoSplit.ALL: ("Training", "Validation")}
DARK_LEVEL = 128
"""Grey level below which a photo pixel is a stroke of the outline (or a dark fruit part)."""
OUTLINE_REACH_PX = 2
"""How far (px) outside the enclosed region dark outline pixels still count as the fruit."""
PYRAMID_LEVELS = 4
"""Halvings kept for sampling a photo small without aliasing its thin outline."""
MIN_SILHOUETTE_FRACTION = 0.05
"""A silhouette smaller than this fraction of the photo means the cut failed."""
RELIEF_SMOOTHING = 0.12
"""Blur of the relief, as a fraction of the silhouette's inscribed radius."""
MAX_RELIEF_SLOPE = 6.0
"""Largest relief slope kept (the circular profile is vertical at the outline)."""
MOTTLE_AMPLITUDE = 0.12
"""Relative brightness variation of the tinted fill (peel texture)."""
MOTTLE_SCALE_PX = 2.5
"""Blob size (photo px) of the tinted peel mottle."""

# Class-typical peel colours (BGR, 0..1) for FruitTexture.TINTED; other classes get the default.
_TINTS = {
    "apple_red_1": (0.10, 0.08, 0.62),
    "banana": (0.16, 0.78, 0.90),
    "lemon": (0.10, 0.85, 0.92),
    "orange": (0.05, 0.45, 0.95),
}
_DEFAULT_TINT = (0.20, 0.55, 0.35)

FloatImage = NDArray[np.float32]


def cut_silhouette(image: NDArray[np.uint8]) -> NDArray[np.bool_]:
    """The fruit's silhouette in a photo on white: the outline and what it encloses.

    White regions are split by the dark strokes (4-connectivity).  Regions not reaching the
    image border are enclosed; of those reaching it, the one touching it least relative to
    its area is the fruit (the outline is open only where the fruit leaves the image).
    Thin strokes outside (the shaft) are removed by an opening; the largest part is kept.
    """
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    dark = gray < DARK_LEVEL
    n, lab, stats, _ = cv2.connectedComponentsWithStats((~dark).astype(np.uint8), connectivity=4)
    border = np.zeros(dark.shape, dtype=bool)
    border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
    touch = np.bincount(lab[border], minlength=n)
    keep = np.zeros(n, dtype=bool)
    keep[1:] = touch[1:] == 0
    touching = [k for k in range(1, n) if touch[k] > 0]
    if touching:
        ratios = [touch[k] / stats[k, cv2.CC_STAT_AREA] for k in touching]
        keep[touching[int(np.argmin(ratios))]] = True
    inside = keep[lab]
    kernel = np.ones((3, 3), np.uint8)
    reach = cv2.dilate(inside.astype(np.uint8), kernel, iterations=OUTLINE_REACH_PX) > 0
    mask = (inside | (reach & dark)).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
    n2, lab2, stats2, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n2 <= 1:
        return np.zeros(dark.shape, dtype=bool)
    largest = 1 + int(np.argmax(stats2[1:, cv2.CC_STAT_AREA]))
    filled = (lab2 == largest).astype(np.uint8)
    # fill enclosed holes: flood the background from a padded border
    padded = cv2.copyMakeBorder(filled, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    flood = padded.copy()
    cv2.floodFill(flood, None, (0, 0), 1)
    holes = (flood == 0)[1:-1, 1:-1]
    return np.asarray((filled > 0) | holes)


@dataclass(frozen=True, slots=True)
class Photo:
    """One photo cropped to its silhouette's bounding box.

    ``levels[i]`` is (colour BGR float32 0..1 premultiplied by the mask, mask float32 0..1)
    at 1/2**i scale, for area-filtered sampling; ``tinted_levels`` likewise for TINTED.
    ``relief_levels[i]`` is (height, d height/dx, d height/dy) in texels of level i: how far
    the fruit's surface bulges out of the silhouette plane, a circular profile of the
    distance to the outline (a sphere for a round silhouette, a tube for a thin one).
    """

    label: str
    path: str
    image: NDArray[np.uint8]
    mask: NDArray[np.bool_]
    levels: tuple[tuple[FloatImage, FloatImage], ...]
    tinted_levels: tuple[FloatImage, ...]
    relief_levels: tuple[tuple[FloatImage, FloatImage, FloatImage], ...]

    @property
    def aspect(self) -> float:
        """Silhouette height / width."""
        return float(self.mask.shape[0]) / float(self.mask.shape[1])

    def level_for(self, size_px: float) -> int:
        """The pyramid level whose width is the smallest still >= ``size_px``."""
        level = 0
        while level + 1 < len(self.levels) and self.levels[level + 1][1].shape[1] >= size_px:
            level += 1
        return level

    def relief(self, level: int) -> tuple[FloatImage, FloatImage, FloatImage]:
        """(height, d/dx, d/dy) at ``level``, in texels of that level."""
        return self.relief_levels[level]

    def texture(self, level: int, mode: FruitTexture) -> tuple[FloatImage, FloatImage]:
        """(premultiplied colour, mask) at ``level`` for ``mode``."""
        color, mask = self.levels[level]
        return (self.tinted_levels[level] if mode is FruitTexture.TINTED else color), mask


def _tint(label: str, color: FloatImage, mask: NDArray[np.bool_]) -> FloatImage:
    """Class colour with a smooth mottle, darkened where the photo has strokes."""
    h, w = mask.shape
    # a fixed pseudo-random peel mottle per file (seeded by its name, so always the same)
    rng = np.random.default_rng(zlib.crc32(label.encode()) ^ (h * 7919 + w))
    speckle = np.asarray(cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32),
                                          (0, 0), MOTTLE_SCALE_PX), dtype=np.float32)
    speckle /= max(float(np.abs(speckle).max()), 1e-6)
    mottle = 1.0 + MOTTLE_AMPLITUDE * speckle
    base = np.asarray(_TINTS.get(label, _DEFAULT_TINT), dtype=np.float32)
    stroke = color.mean(axis=2, keepdims=True)  # 1 on white, 0 on the outline
    return np.asarray(np.clip(base[None, None, :] * mottle[:, :, None] * stroke, 0.0, 1.0),
                      dtype=np.float32)


def _shrink(image: FloatImage, size: tuple[int, int]) -> FloatImage:
    return np.asarray(cv2.resize(image, size, interpolation=cv2.INTER_AREA), dtype=np.float32)


def _build(label: str, path: Path) -> Photo:
    raw = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if raw is None:
        raise FormatError(f"fruit photo {path}: cannot be read as an image")
    image = np.asarray(raw, dtype=np.uint8)
    full_mask = cut_silhouette(image)
    if full_mask.mean() < MIN_SILHOUETTE_FRACTION:
        raise FormatError(f"fruit photo {path}: no silhouette found on the white background")
    ys, xs = np.nonzero(full_mask)
    y0, y1, x0, x1 = int(ys.min()), int(ys.max()) + 1, int(xs.min()), int(xs.max()) + 1
    crop = np.ascontiguousarray(image[y0:y1, x0:x1])
    mask = np.ascontiguousarray(full_mask[y0:y1, x0:x1])
    color = crop.astype(np.float32) / np.float32(255.0)
    alpha = mask.astype(np.float32)
    # colours are premultiplied by alpha so filtering never bleeds the white background in
    levels: list[tuple[FloatImage, FloatImage]] = [(color * alpha[:, :, None], alpha)]
    tinted: list[FloatImage] = [_tint(label, color, mask) * alpha[:, :, None]]
    for _ in range(1, PYRAMID_LEVELS):
        c, a, t = levels[-1][0], levels[-1][1], tinted[-1]
        size = (max(1, c.shape[1] // 2), max(1, c.shape[0] // 2))
        levels.append((_shrink(c, size), _shrink(a, size)))
        tinted.append(_shrink(t, size))
    relief = _relief_levels(mask, [a.shape for _, a in levels])
    for arr in (crop, mask, *[x for pair in levels for x in pair], *tinted,
                *[x for triple in relief for x in triple]):
        arr.flags.writeable = False
    rel = path.relative_to(PHOTO_ROOT).as_posix() if path.is_relative_to(PHOTO_ROOT) else str(path)
    return Photo(label, rel, crop, mask, tuple(levels), tuple(tinted), tuple(relief))


def _relief_levels(mask: NDArray[np.bool_], shapes: list[tuple[int, ...]]
                   ) -> list[tuple[FloatImage, FloatImage, FloatImage]]:
    """Bulge height r * sqrt(1 - (1 - d / r)**2), d = distance to the outline, r = max d."""
    padded = cv2.copyMakeBorder(mask.astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    radius = max(float(dist.max()), 1.0)
    rel = np.clip(dist / radius, 0.0, 1.0)
    height0 = (radius * np.sqrt(np.maximum(0.0, 1.0 - (1.0 - rel) ** 2))).astype(np.float32)
    # smooth the crease the distance transform has along the silhouette's medial axis
    sigma = max(1.0, RELIEF_SMOOTHING * radius)
    height0 = (cv2.GaussianBlur(height0, (0, 0), sigma) * mask).astype(np.float32)
    out: list[tuple[FloatImage, FloatImage, FloatImage]] = []
    for i, shape in enumerate(shapes):
        scale = float(2 ** i)
        h = height0 if i == 0 else _shrink(height0, (shape[1], shape[0])) / np.float32(scale)
        gy, gx = np.gradient(h)
        gx = np.clip(gx, -MAX_RELIEF_SLOPE, MAX_RELIEF_SLOPE).astype(np.float32)
        gy = np.clip(gy, -MAX_RELIEF_SLOPE, MAX_RELIEF_SLOPE).astype(np.float32)
        out.append((np.asarray(h, dtype=np.float32), gx, gy))
    return out


@functools.lru_cache(maxsize=8)
def _load(root: str, split: PhotoSplit) -> tuple[Photo, ...]:
    base = Path(root)
    photos: list[Photo] = []
    for folder in _SPLIT_FOLDERS[split]:
        split_dir = base / folder
        if not split_dir.is_dir():
            raise FormatError(f"fruit photos: folder {split_dir} is missing")
        for class_dir in sorted(p for p in split_dir.iterdir() if p.is_dir()):
            for path in sorted(class_dir.glob("*.jpg")):
                photos.append(_build(class_dir.name, path))
    if not photos:
        raise FormatError(f"fruit photos: no *.jpg under {base} for split {split.value}")
    return tuple(photos)


def load_photos(split: PhotoSplit = PhotoSplit.ALL, *,
                root: str | Path | None = None) -> tuple[Photo, ...]:
    """All photos of ``split`` (sorted by class, then file name); cached after the first call."""
    return _load(str(root if root is not None else PHOTO_ROOT), PhotoSplit(split))


def photo_classes(photos: tuple[Photo, ...]) -> tuple[str, ...]:
    """The sorted distinct labels of ``photos``."""
    return tuple(sorted({p.label for p in photos}))


def photos_by_class(photos: tuple[Photo, ...]) -> dict[str, tuple[int, ...]]:
    """Indices into ``photos`` for each label."""
    out: dict[str, list[int]] = {}
    for i, p in enumerate(photos):
        out.setdefault(p.label, []).append(i)
    return {k: tuple(v) for k, v in sorted(out.items())}

