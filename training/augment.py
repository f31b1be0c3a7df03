"""Augmentation: the original's five offline operations and random on-the-fly changes.

Offline (x6 per photo): vertical flip, horizontal flip, rotation by 30 degrees, Gaussian
noise, blur.  On the fly, every epoch: the bright photo background replaced by a random
colour or texture (the service sees objects on tables, not on white), zoom, rotation,
shift (crop jitter), flips, brightness/contrast/saturation/hue, blur and noise.
The presets (:class:`~training.config.AugmentPreset`) restrict this recipe:
:func:`preset_augment` and :func:`preset_offline_ops`.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
from numpy.typing import NDArray

from training.config import AugmentConfig, AugmentPreset
from training.data import AUG_OPS
from training.outline import outline_mask, shade_and_tint

__all__ = ["augment", "background_mask", "offline_variants", "preset_augment", "preset_offline_ops",
           "random_background"]

Image = NDArray[np.uint8]


def _rotate(image: Image, angle: float, *, scale: float = 1.0, shift: tuple[float, float] = (0, 0),
            border: int = cv2.BORDER_REPLICATE) -> Image:
    h, w = image.shape[:2]
    m = np.asarray(cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), angle, scale),
                   dtype=np.float64)
    m[:, 2] += np.asarray(shift, dtype=np.float64)
    return np.asarray(cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_LINEAR,
                                     borderMode=border), dtype=np.uint8)


def preset_augment(preset: AugmentPreset, base: AugmentConfig, *,
                   symbols_rotation_deg: float) -> AugmentConfig:
    """The on-the-fly augmentation of ``preset`` built on ``base`` (the ``objects`` recipe).

    ``symbols`` turns both flips off and caps the rotation; ``none`` turns everything off;
    ``objects`` (and the unresolved ``auto``) leave ``base`` as it is.  Applying a preset
    twice gives the same settings.
    """
    if preset is AugmentPreset.SYMBOLS:
        return dataclasses.replace(base, hflip=False, vflip=False,
                                   rotation_deg=min(base.rotation_deg, symbols_rotation_deg))
    if preset is AugmentPreset.NONE:
        return dataclasses.replace(
            base, background_prob=0.0, shade_prob=0.0, scale=(1.0, 1.0), rotation_deg=0.0,
            shift_fraction=0.0, hflip=False, vflip=False, brightness=0.0, contrast=0.0,
            saturation=0.0, hue_deg=0.0, blur_prob=0.0, noise_std=0.0)
    return base


def preset_offline_ops(preset: AugmentPreset, *, offline_augment: bool) -> tuple[str, ...]:
    """The offline copies (:data:`AUG_OPS` names) a preset trains on.

    Only ``objects`` (and ``auto`` before it is resolved) keep the original's five copies
    (when ``offline_augment``): they hold two flips and a 30-degree turn, and the fresh
    on-the-fly variants already give noise and blur.
    """
    if offline_augment and preset in (AugmentPreset.OBJECTS, AugmentPreset.AUTO):
        return AUG_OPS
    return ()


def offline_variants(image: Image, *, rng: np.random.Generator) -> dict[str, Image]:
    """The original's five augmented copies of ``image``, keyed by :data:`AUG_OPS` names."""
    noisy = image.astype(np.float32) + rng.normal(0.0, 10.0, image.shape).astype(np.float32)
    out = {
        "vflip": np.ascontiguousarray(image[::-1]),
        "hflip": np.ascontiguousarray(image[:, ::-1]),
        "rot30": _rotate(image, 30.0),
        "noise": np.clip(noisy, 0, 255).astype(np.uint8),
        "blur": np.asarray(cv2.GaussianBlur(image, (5, 5), 0), dtype=np.uint8),
    }
    return {op: out[op] for op in AUG_OPS}


def background_mask(image: Image, threshold: int) -> NDArray[np.float32]:
    """Soft (H, W) mask in [0, 1] of the bright background connected to the image border."""
    bright = (image.min(axis=2) >= threshold).astype(np.uint8)
    n, labels = cv2.connectedComponents(bright, connectivity=4)
    if n <= 1:
        return np.zeros(image.shape[:2], np.float32)
    border = np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    keep = np.zeros(n, bool)
    keep[np.unique(border)] = True
    keep[0] = False
    mask = keep[labels].astype(np.float32)
    return np.asarray(cv2.GaussianBlur(mask, (3, 3), 0), dtype=np.float32)


def random_background(side: int, rng: np.random.Generator) -> Image:
    """A random ``side`` x ``side`` BGR background: plain, gradient, smooth noise or grain."""
    c0 = rng.uniform(0, 255, 3)
    c1 = rng.uniform(0, 255, 3)
    kind = int(rng.integers(4))
    t: NDArray[np.float32]
    if kind == 0:
        t = np.zeros((side, side, 1), np.float32)
    elif kind == 1:
        a = rng.uniform(0, 2 * math.pi)
        g = np.linspace(-1.0, 1.0, side, dtype=np.float32)
        t = np.asarray((np.cos(a) * g[None, :] + np.sin(a) * g[:, None])[..., None] * 0.5 + 0.5,
                       dtype=np.float32)
    elif kind == 2:
        cells = int(rng.integers(2, 9))
        small = rng.uniform(0, 1, (cells, cells)).astype(np.float32)
        t = np.asarray(cv2.resize(small, (side, side), interpolation=cv2.INTER_CUBIC),
                       dtype=np.float32)[..., None]
    else:  # wood-like grain: stretched noise, rotated
        small = rng.uniform(0, 1, (int(rng.integers(8, 24)), 2)).astype(np.float32)
        grain = np.asarray(cv2.resize(small, (side, side), interpolation=cv2.INTER_LINEAR))
        t = _rotate((grain * 255).astype(np.uint8), float(rng.uniform(0, 180)),
                    border=cv2.BORDER_REFLECT)[..., None].astype(np.float32) / 255.0
    img = c0 * (1.0 - t) + c1 * t
    img += rng.normal(0.0, rng.uniform(0, 12), img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _colour(image: Image, cfg: AugmentConfig, rng: np.random.Generator) -> Image:
    img = image
    if cfg.hue_deg > 0 or cfg.saturation > 0:
        hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV).astype(np.float32)
        hsv[..., 0] = (hsv[..., 0] + rng.uniform(-cfg.hue_deg, cfg.hue_deg) / 2.0) % 180.0
        hsv[..., 1] *= rng.uniform(1 - cfg.saturation, 1 + cfg.saturation)
        img = np.asarray(cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2BGR),
                         dtype=np.uint8)
    f = img.astype(np.float32)
    mean = float(f.mean())
    f = (f - mean) * rng.uniform(1 - cfg.contrast, 1 + cfg.contrast) + mean
    f *= rng.uniform(1 - cfg.brightness, 1 + cfg.brightness)
    if cfg.noise_std > 0:
        f += rng.normal(0.0, rng.uniform(0, cfg.noise_std), f.shape).astype(np.float32)
    return np.clip(f, 0, 255).astype(np.uint8)


def augment(image: Image, cfg: AugmentConfig, rng: np.random.Generator) -> Image:
    """One random augmentation of a square BGR crop, same size out.

    Geometry first (the border replicated, so no mirrored copies of the object appear),
    then (outline drawings) shading and tint of the inside, the background, flips, blur
    and colour.
    """
    side = image.shape[0]
    img = image
    lo, hi = cfg.scale
    shift = rng.uniform(-cfg.shift_fraction, cfg.shift_fraction, 2) * side
    img = _rotate(img, float(rng.uniform(-cfg.rotation_deg, cfg.rotation_deg)),
                  scale=float(rng.uniform(lo, hi)), shift=(float(shift[0]), float(shift[1])),
                  border=cv2.BORDER_REPLICATE)
    obj = outline_mask(img, threshold=cfg.background_threshold) if cfg.outline_objects else None
    if obj is not None and rng.random() < cfg.shade_prob:
        img = shade_and_tint(img, obj, rng, tint=bool(rng.random() < 0.5))
    if rng.random() < cfg.background_prob:
        if obj is not None:
            soft = cv2.GaussianBlur((~obj).astype(np.float32), (3, 3), 0)
            mask = np.asarray(soft, dtype=np.float32)[..., None]
        else:
            mask = background_mask(img, cfg.background_threshold)[..., None]
        if float(mask.mean()) > 0.02:
            bg = random_background(side, rng).astype(np.float32)
            img = (img.astype(np.float32) * (1.0 - mask) + bg * mask).astype(np.uint8)
    if cfg.hflip and rng.random() < 0.5:
        img = img[:, ::-1]
    if cfg.vflip and rng.random() < 0.5:
        img = img[::-1]
    if rng.random() < cfg.blur_prob:
        img = np.asarray(cv2.GaussianBlur(np.ascontiguousarray(img), (3, 3),
                                          float(rng.uniform(0.5, 1.2))), dtype=np.uint8)
    return _colour(np.ascontiguousarray(img), cfg, rng)
