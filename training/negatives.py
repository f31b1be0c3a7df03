"""Negative crops: what a model must answer ``unknown`` for (no torch).

Three kinds, each made reproducibly from a seed and tagged with its *source* (a photo, a
texture seed, a scene seed), so a split keeps every source on one side:

- **photos**: the regions the color watershed cuts from a photo (cropped with the
  service's crop square) and random squares of it, from the photos shipped in
  ``training/negative_photos/`` (rooms, a corridor, checkerboards, textures, everyday
  scenes; attribution in its SOURCES.md) and from any folder the user adds;
- **textures**: procedural patterns (noise, gradients, stripes, checkers, blobs, strokes);
- **generated clutter**: regions the ``rgbd`` preset cuts from generated table scenes that
  match no object of the model's classes (table pieces, and boxes or cans for a fruit
  model).

None of the real frames of the real-scene suite (tests/data/real_scenes) is among the
shipped photos: that suite measures the false-accept rate on scenes the model never saw.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from segmentation.colorpath import color_regions
from segmentation.evaluate import score_frame
from segmentation.regions import Regions
from segmentation.segment import segment
from segmentation.synthetic import SceneConfig, generate_scene
from training.config import DatasetError, NegativesConfig
from training.data import IMAGE_SUFFIXES, read_image

__all__ = ["NEGATIVE_PHOTOS", "Negative", "negative_crops", "photo_files"]

#: the photos shipped for negative crops (see SOURCES.md there)
NEGATIVE_PHOTOS = Path(__file__).resolve().parent / "negative_photos"
_TEXTURE_KINDS = 8
_SCENE_FIRST_SEED = 300_000  # disjoint from the demo's, the tests', the benches' and harvest's
_CROP_MARGIN_FRACTION = 75.0 / 1920.0  # the service's crop margin (the original's 75 px at 1920)
_MIN_SQUARE_FRACTION, _MAX_SQUARE_FRACTION = 0.08, 0.6  # random squares, of the smaller side


@dataclass(frozen=True, slots=True)
class Negative:
    """One negative crop (BGR uint8) and the source it came from."""

    image: NDArray[np.uint8]
    source: str


def photo_files(folders: Sequence[str | Path]) -> list[Path]:
    """The images of ``folders`` (recursively), sorted; DatasetError for a missing folder."""
    out: list[Path] = []
    for folder in folders:
        p = Path(folder)
        if not p.is_dir():
            raise DatasetError(f"negatives folder {p}: not found or not a folder")
        out.extend(sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower()
                          in IMAGE_SUFFIXES and not f.name.startswith(".")))
    return out


def _photo_crops(img: NDArray[np.uint8], n_squares: int, max_regions: int,
                 rng: np.random.Generator) -> list[NDArray[np.uint8]]:
    """Color-watershed regions of ``img`` (service crop squares) and random squares."""
    h, w = img.shape[:2]
    crops: list[NDArray[np.uint8]] = []
    if min(h, w) >= 64:
        labels, n = color_regions(img)
        if n:
            regions = Regions.from_labels(labels, valid=None, preset="negatives",
                                          margin=round(_CROP_MARGIN_FRACTION * max(h, w)))
            keep = np.zeros(len(regions), bool)
            keep[rng.permutation(len(regions))[:max_regions]] = True
            crops.extend(regions.select(keep).crops(img))
    side_lo, side_hi = np.log(_MIN_SQUARE_FRACTION), np.log(_MAX_SQUARE_FRACTION)
    short = min(h, w)
    for _ in range(n_squares):
        s = max(16, round(short * float(np.exp(rng.uniform(side_lo, side_hi)))))
        y, x = int(rng.integers(0, h - s + 1)), int(rng.integers(0, w - s + 1))
        crops.append(np.ascontiguousarray(img[y:y + s, x:x + s]))
    return crops


def texture(kind: int, size: int, rng: np.random.Generator) -> NDArray[np.uint8]:
    """A procedural pattern of ``kind`` (0-7: noise, gradient, stripes, checker, blobs,
    smooth noise, dark strokes on light, light strokes on dark), ``size`` x ``size`` BGR."""
    c1, c2 = rng.integers(0, 256, 3), rng.integers(0, 256, 3)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    angle = rng.uniform(0, np.pi)
    along = xx * np.cos(angle) + yy * np.sin(angle)
    if kind == 0:
        flat = np.broadcast_to(c1, (size, size, 3)).astype(np.float64)
        noisy = flat + rng.normal(0, rng.uniform(2, 40), flat.shape)
        return np.clip(noisy, 0, 255).astype(np.uint8)
    if kind >= 6:  # strokes: thin outlines of boxes, polygons and lines (light on dark
        # or dark on light): the hard negatives of a model of outline drawings or symbols
        light = kind == 6
        bg, ink = (int(rng.integers(190, 256)), int(rng.integers(0, 90)))
        if not light:
            bg, ink = ink, bg
        strokes = np.full((size, size, 3), bg, np.uint8)
        for _ in range(int(rng.integers(1, 7))):
            pts = rng.integers(-size // 4, size + size // 4, (int(rng.integers(2, 6)), 1, 2))
            cv2.polylines(strokes, [pts.astype(np.int32)], bool(rng.random() < 0.5),
                          (ink, ink, ink), int(rng.integers(1, 3)), cv2.LINE_AA)
        return np.clip(strokes + rng.normal(0, 3, strokes.shape), 0, 255).astype(np.uint8)
    if kind == 4:
        blobs = np.broadcast_to(c1, (size, size, 3)).astype(np.uint8).copy()
        for _ in range(int(rng.integers(1, 7))):
            color = tuple(int(v) for v in rng.integers(0, 256, 3))
            center = (int(rng.integers(0, size)), int(rng.integers(0, size)))
            axes = (int(rng.integers(3, size // 2)), int(rng.integers(3, size // 2)))
            cv2.ellipse(blobs, center, axes, float(rng.uniform(0, 180)), 0, 360, color, -1)
        return blobs
    t: NDArray[np.float64]
    if kind == 1:
        t = (along - along.min()).astype(np.float64)
        t /= max(float(t.max()), 1e-6)
    elif kind == 2:
        t = (np.sin(along * 2 * np.pi * rng.uniform(2, 12)) > 0).astype(np.float64)
    elif kind == 3:
        cells = rng.uniform(2, 10)
        t = ((np.floor(xx * cells) + np.floor(yy * cells)) % 2).astype(np.float64)
    else:
        low = rng.random((int(rng.integers(2, 8)),) * 2).astype(np.float32)
        t = np.asarray(cv2.resize(low, (size, size), interpolation=cv2.INTER_CUBIC), np.float64)
        t = (t - t.min()) / max(float(t.max() - t.min()), 1e-6)
    mixed = c1[None, None, :] * (1 - t[..., None]) + c2[None, None, :] * t[..., None]
    return np.clip(mixed + rng.normal(0, 3, mixed.shape), 0, 255).astype(np.uint8)


def _clutter(classes: Sequence[str], scenes: int, seed: int) -> list[Negative]:
    """Regions of generated scenes that match no object of ``classes``."""
    out: list[Negative] = []
    cfg = SceneConfig(n_objects=(2, 8))
    known = set(classes)
    for k in range(scenes):
        scene_seed = _SCENE_FIRST_SEED + seed * 1000 + k
        frame, truth = generate_scene(cfg, seed=scene_seed)
        regions = segment(frame)
        if len(regions) == 0:
            continue
        fs = score_frame(regions.labels, len(regions), truth.labels, len(truth.ids))
        matched = dict(zip(fs.matched_pred.tolist(), fs.matched_truth.tolist(), strict=True))
        crops = regions.crops(frame.bgr())
        for i, crop in enumerate(crops):
            if i in matched and truth.classes[matched[i]] in known:
                continue
            out.append(Negative(crop, f"scene/{scene_seed}"))
    return out


def negative_crops(classes: Sequence[str], cfg: NegativesConfig, *, seed: int,
                   extra_dirs: Sequence[str | Path] = ()) -> list[Negative]:
    """Every negative crop for a model of ``classes``: photos (shipped unless
    ``cfg.shipped_photos`` is off, plus ``cfg.dirs`` and ``extra_dirs``), textures and
    generated clutter, as ``cfg`` sets their numbers."""
    rng = np.random.default_rng([seed, 77])
    out: list[Negative] = []
    folders = [*([NEGATIVE_PHOTOS] if cfg.shipped_photos else []), *cfg.dirs, *extra_dirs]
    for path in photo_files(folders):
        img = read_image(path)
        if img is None:
            raise DatasetError(f"negatives: {path} cannot be read as an image")
        if min(img.shape[:2]) < 16:
            continue
        crops = ([img] if max(img.shape[:2]) <= cfg.photo_min_side  # a crop: as it is
                 else _photo_crops(img, cfg.squares_per_photo, cfg.regions_per_photo, rng))
        out.extend(Negative(c, f"photo/{path.name}") for c in crops)
    for k in range(cfg.textures):
        out.append(Negative(texture(k % _TEXTURE_KINDS, cfg.texture_size, rng), f"texture/{k}"))
    out.extend(_clutter(classes, cfg.scenes, seed))
    return out
