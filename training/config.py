"""Settings of dataset building, augmentation and training: frozen, keyword-only dataclasses.

They load from an optional TOML file (tables ``[build]``, ``[train]`` and ``[train.augment]``)
with command-line overrides on top, and are saved back as the effective configuration.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Literal, TypeVar

from models.archs import Arch
from segmentation.core.errors import ConfigError, RgbdDetectError
from segmentation.core.settings import from_mapping, load_toml

__all__ = ["AugmentConfig", "AugmentPreset", "BuildConfig", "DatasetError", "MissingExtraError",
           "NegativesConfig", "TrainConfig", "load_section"]

T = TypeVar("T")

Balance = Literal["weights", "sampler", "none"]
Monitor = Literal["val_loss", "val_accuracy"]
Schedule = Literal["cosine", "constant"]

#: the original crop margin: 75 px at 1920 px
ORIGINAL_MARGIN_FRACTION = 75.0 / 1920.0


class DatasetError(RgbdDetectError):
    """A data folder, image, split or reject list cannot be used."""


class MissingExtraError(RgbdDetectError):
    """A command needs an optional dependency (an extra) that is not installed."""


class AugmentPreset(StrEnum):
    """The augmentation recipes ``train`` chooses from (``--augment``)."""

    AUTO = "auto"
    """Choose ``objects`` or ``symbols`` from a short check on the validation side."""
    OBJECTS = "objects"
    """Flips, rotations, backgrounds and the original's five offline copies: objects whose
    mirror image is the same object (fruit, tools, faces)."""
    SYMBOLS = "symbols"
    """No flips, no offline copies, rotations capped at ``symbols_rotation_deg``: digits,
    letters, signs, where a mirror image is another class."""
    NONE = "none"
    """No augmentation at all (the crops as they are)."""


def _check(cond: bool, name: str, value: object, accepted: str) -> None:
    if not cond:
        raise ConfigError(f"{name}: got {value!r}; accepted: {accepted}")


def _fraction(name: str, value: float, *, lo: float = 0.0, hi: float = 1.0) -> None:
    _check(isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi,
           name, value, f"{lo} to {hi}")


@dataclass(frozen=True, slots=True, kw_only=True)
class BuildConfig:
    """How ``dataset build`` turns raw photos into square crops."""

    size: int = 160
    """Side of the saved crops in pixels; larger keeps detail for big-input nets, costs disk."""
    margin_fraction: float = ORIGINAL_MARGIN_FRACTION
    """Margin added on every side of a square, as a fraction of the photo's larger side (the
    original's 75 px at 1920); more margin keeps context (and background)."""
    min_side_fraction: float = 0.1
    """Squares smaller than this fraction of the photo's smaller side are dropped; higher
    rejects more specks, and more small objects."""
    min_image_side: int = 32
    """Photos whose smaller side is below this many pixels are rejected as too small."""
    thicken_dark_px: int = 0
    """Thicken dark strokes by this many pixels before segmenting (line drawings: the original's
    3x3 openings erase 1-px outlines; every stroke of the drawing is then the object's); 0 for
    photos of solid objects."""
    foreground_fraction: float = 0.4
    """Watershed sure-foreground threshold (fraction of the distance maximum); lower merges
    touching objects, higher loses thin ones."""
    join_gap_fraction: float = 0.03
    """Regions whose boxes come within this fraction of the photo's larger side of the
    object's are part of it (a fruit cut in two by a highlight; with ``thicken_dark_px`` every
    stroke is); higher also takes in things lying beside it, 0 joins only overlapping boxes."""
    augment: bool = False
    """Also write the original's five augmented copies of each crop (x6 on disk); training
    makes them in memory anyway, so leave off unless another tool reads the folder."""

    def __post_init__(self) -> None:
        _check(16 <= self.size <= 1024, "build.size", self.size, "16 to 1024 pixels")
        _fraction("build.margin_fraction", self.margin_fraction, hi=0.5)
        _fraction("build.min_side_fraction", self.min_side_fraction)
        _check(0 <= self.thicken_dark_px <= 20, "build.thicken_dark_px", self.thicken_dark_px,
               "0 to 20 pixels")
        _check(self.min_image_side >= 8, "build.min_image_side", self.min_image_side, ">= 8")
        _fraction("build.foreground_fraction", self.foreground_fraction, lo=0.01, hi=0.99)
        _fraction("build.join_gap_fraction", self.join_gap_fraction, hi=0.5)


@dataclass(frozen=True, slots=True, kw_only=True)
class AugmentConfig:
    """Random augmentation applied on the fly to every training crop, every epoch."""

    background_prob: float = 0.3
    """Probability of replacing a bright photo background with a random texture or colour;
    higher prepares for tabletop crops, lower keeps more clean studio-like crops."""
    background_threshold: int = 215
    """Pixels whose darkest channel is at least this, and that touch the border, count as
    background; lower also eats pale object parts."""
    outline_objects: bool = False
    """Line drawings (dark outlines on white, as the shipped fruit data): the outline and what
    it encloses are the object, so a replaced background keeps the inside; off for photos."""
    shade_prob: float = 0.0
    """Outline drawings only: probability of shading (and half the time tinting) the inside, as
    rendered tabletop scenes show such objects."""
    scale: tuple[float, float] = (0.75, 1.1)
    """Range of the random zoom (below 1 shows more margin, as a loose segmentation square)."""
    rotation_deg: float = 30.0
    """Maximum random rotation either way, in degrees."""
    shift_fraction: float = 0.08
    """Maximum random shift of the object as a fraction of the crop side (crop jitter)."""
    hflip: bool = True
    """Random horizontal flips (off for classes that differ by handedness)."""
    vflip: bool = True
    """Random vertical flips (off when up and down matter)."""
    brightness: float = 0.25
    """Maximum relative brightness change."""
    contrast: float = 0.25
    """Maximum relative contrast change."""
    saturation: float = 0.3
    """Maximum relative saturation change."""
    hue_deg: float = 6.0
    """Maximum hue shift in degrees; large values turn lemons into limes."""
    blur_prob: float = 0.2
    """Probability of a small Gaussian blur (out-of-focus or moving objects)."""
    noise_std: float = 6.0
    """Maximum std of added Gaussian noise in 8-bit levels (sensor noise)."""

    def __post_init__(self) -> None:
        _fraction("augment.background_prob", self.background_prob)
        _check(0 <= self.background_threshold <= 255, "augment.background_threshold",
               self.background_threshold, "0 to 255")
        _fraction("augment.shade_prob", self.shade_prob)
        lo, hi = self.scale
        _check(0.2 <= lo <= hi <= 3.0, "augment.scale", self.scale, "0.2 <= min <= max <= 3")
        _check(0.0 <= self.rotation_deg <= 180.0, "augment.rotation_deg", self.rotation_deg,
               "0 to 180")
        _fraction("augment.shift_fraction", self.shift_fraction, hi=0.5)
        for name in ("brightness", "contrast", "saturation"):
            _fraction(f"augment.{name}", getattr(self, name))
        _check(0.0 <= self.hue_deg <= 90.0, "augment.hue_deg", self.hue_deg, "0 to 90")
        _fraction("augment.blur_prob", self.blur_prob)
        _check(0.0 <= self.noise_std <= 50.0, "augment.noise_std", self.noise_std, "0 to 50")


@dataclass(frozen=True, slots=True, kw_only=True)
class NegativesConfig:
    """Negative crops (:mod:`training.negatives`): the model learns an ``unknown`` output from
    them, and its rejection threshold is chosen on their validation side."""

    enabled: bool = True
    """Train with negatives (an ``unknown`` output); off gives a closed-set model that names
    every crop one of its classes."""
    shipped_photos: bool = True
    """Crop the photos shipped in ``training/negative_photos/`` (rooms, textures, scenes)."""
    dirs: tuple[str, ...] = ()
    """Your own negatives: folders of photos (cropped like the shipped ones) or of crops
    (used as they are); a data folder's ``unknown/`` sub-folder is added too."""
    squares_per_photo: int = 40
    """Random squares cut from each photo; more covers more of it, costs memory."""
    regions_per_photo: int = 30
    """Color-watershed regions kept per photo (service crop squares), at most."""
    photo_min_side: int = 200
    """Images whose larger side is at most this are crops and are used whole."""
    textures: int = 400
    """Procedural texture crops (noise, stripes, checkers, blobs, strokes)."""
    texture_size: int = 96
    """Side of the texture crops in pixels."""
    scenes: int = 30
    """Generated table scenes whose regions matching none of the classes are negatives; more
    teaches table pieces and foreign objects, costs ~40 ms a scene."""
    max_class_ratio: float = 2.0
    """Each epoch trains on a fresh draw of at most this many times the largest class's
    crops of negatives (all of them if fewer); higher teaches ``unknown`` more at the
    classes' expense, and a tiny data set drowns in them."""
    false_accept_rate: float = 0.02
    """Target share of validation negatives that may still get a class: the rejection
    threshold is set for it; lower rejects more unknowns, and more true objects."""
    min_threshold: float = 0.5
    """Floor of the rejection threshold (calibrated probability); negatives that are easy to
    reject must not push it so low that unknowns unlike them pass."""

    def __post_init__(self) -> None:
        for name in ("squares_per_photo", "regions_per_photo", "textures", "scenes"):
            _check(getattr(self, name) >= 0, f"negatives.{name}", getattr(self, name), ">= 0")
        _check(self.photo_min_side >= 16, "negatives.photo_min_side", self.photo_min_side, ">= 16")
        _check(16 <= self.texture_size <= 512, "negatives.texture_size", self.texture_size,
               "16 to 512 pixels")
        _check(isinstance(self.max_class_ratio, (int, float)) and 0.1 <= self.max_class_ratio
               <= 100, "negatives.max_class_ratio", self.max_class_ratio, "0.1 to 100")
        _fraction("negatives.false_accept_rate", self.false_accept_rate, hi=0.5)
        _fraction("negatives.min_threshold", self.min_threshold)
        object.__setattr__(self, "dirs", tuple(str(d) for d in self.dirs))


@dataclass(frozen=True, slots=True, kw_only=True)
class TrainConfig:
    """How ``train`` fits a network."""

    arch: Arch = Arch.FAST
    """Architecture: fast (CPU default) or seed (the original network, not a random seed)."""
    seed: int = 0
    """Random seed of the split, the initial weights, the sampling and the augmentation."""
    epochs: int = 60
    """Maximum number of epochs (early stopping usually ends sooner)."""
    batch_size: int = 32
    """Crops per step; larger is faster per crop on CPU but gives fewer updates per epoch."""
    learning_rate: float | None = None
    """Peak AdamW learning rate; unset picks the architecture's (arch fast 3e-3, arch seed 5e-4)."""
    weight_decay: float = 1e-4
    """AdamW decoupled weight decay."""
    schedule: Schedule = "cosine"
    """Learning-rate schedule after the warm-up: cosine decay over ``epochs``, or constant."""
    warmup_epochs: float = 1.0
    """Linear warm-up length in epochs."""
    label_smoothing: float = 0.05
    """Cross-entropy label smoothing; higher calibrates against over-confidence, too high blurs."""
    patience: int = 12
    """Epochs without improvement of ``monitor`` before stopping; lower stops sooner."""
    min_delta: float = 1e-4
    """Smallest change of ``monitor`` that counts as an improvement."""
    monitor: Monitor = "val_loss"
    """Validation quantity that picks the best epoch (val_loss resolves ties of a small set)."""
    balance: Balance = "weights"
    """Class imbalance: inverse-frequency loss weights, balanced sampling, or nothing."""
    offline_augment: bool = True
    """Add the original's five augmented copies (flips, rotate 30, noise, blur) of each training
    photo, x6, unless the folder already holds them."""
    val_fraction: float = 0.2
    """Share of each class's source photos held out for validation (early stopping)."""
    test_fraction: float = 0.2
    """Share of each class's source photos held out for the final test metrics."""
    threads: int = 1
    """torch threads.  These small nets gain ~10 % from a second thread on an idle machine but
    run up to 10x slower when another process holds a core; augmentation runs in its own
    thread beside it."""
    time_budget_s: float = 150.0
    """Stop (keeping the best epoch) once training has run this long; 0 means no limit."""
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    """On-the-fly augmentation (the ``objects`` recipe; the other presets restrict it)."""
    augment_preset: AugmentPreset = AugmentPreset.AUTO
    """Augmentation recipe: auto (checked on the validation side), objects, symbols or none."""
    symbols_rotation_deg: float = 10.0
    """Largest rotation of the ``symbols`` recipe; higher covers slanted writing, but a 6
    turned far enough reads as a 9."""
    auto_probe_steps: int = 60
    """``auto``: training steps (batches) of the quick model that checks flips; more gives a
    surer answer, each step costs about 0.1 s on 2 cores."""
    auto_flip_keep: float = 0.75
    """``auto``: keep flips (``objects``) when the quick model, trained without flips, keeps at
    least this share of its upright skill (accuracy above chance) on flipped validation
    crops; higher drops flips sooner, also for objects seen mostly one way up."""
    auto_min_skill: float = 0.3
    """``auto``: the quick model's upright validation accuracy must close this share of the
    gap from chance to 1, else it is too weak to tell and ``objects`` is kept."""
    negatives: NegativesConfig = field(default_factory=NegativesConfig)
    """Negative crops and the open-set rejection (``[train.negatives]``)."""

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "arch", Arch(self.arch))
        except ValueError as err:
            raise ConfigError(f"train.arch: got {self.arch!r}; accepted: "
                              + ", ".join(a.value for a in Arch)) from err
        _check(self.epochs >= 1, "train.epochs", self.epochs, ">= 1")
        _check(self.batch_size >= 2, "train.batch_size", self.batch_size, ">= 2")
        if self.learning_rate is not None:
            _check(0.0 < self.learning_rate < 1.0, "train.learning_rate", self.learning_rate,
                   "0 < lr < 1")
        _check(self.weight_decay >= 0, "train.weight_decay", self.weight_decay, ">= 0")
        _check(self.warmup_epochs >= 0, "train.warmup_epochs", self.warmup_epochs, ">= 0")
        _fraction("train.label_smoothing", self.label_smoothing, hi=0.5)
        _check(self.patience >= 1, "train.patience", self.patience, ">= 1")
        _check(self.min_delta >= 0, "train.min_delta", self.min_delta, ">= 0")
        _fraction("train.val_fraction", self.val_fraction, lo=0.01, hi=0.5)
        _fraction("train.test_fraction", self.test_fraction, hi=0.5)
        _check(self.threads >= 1, "train.threads", self.threads, ">= 1")
        _check(self.time_budget_s >= 0, "train.time_budget_s", self.time_budget_s, ">= 0")
        try:
            object.__setattr__(self, "augment_preset", AugmentPreset(self.augment_preset))
        except ValueError as err:
            raise ConfigError(f"train.augment_preset: got {self.augment_preset!r}; accepted: "
                              + ", ".join(p.value for p in AugmentPreset)) from err
        _check(0.0 <= self.symbols_rotation_deg <= 45.0, "train.symbols_rotation_deg",
               self.symbols_rotation_deg, "0 to 45")
        _check(self.auto_probe_steps >= 1, "train.auto_probe_steps", self.auto_probe_steps, ">= 1")
        _fraction("train.auto_flip_keep", self.auto_flip_keep)
        _fraction("train.auto_min_skill", self.auto_min_skill)

    @property
    def lr(self) -> float:
        """The effective peak learning rate."""
        if self.learning_rate is not None:
            return self.learning_rate
        return 5e-4 if self.arch is Arch.SEED else 3e-3


def load_section(cls: type[T], path: str | os.PathLike[str] | None, section: str,
                 overrides: dict[str, Any] | None = None) -> T:
    """``cls`` from table ``section`` of TOML file ``path`` (optional), with ``overrides``
    (None values ignored) on top."""
    data: dict[str, Any] = {}
    if path is not None:
        table = load_toml(path).get(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"config file {path}: [{section}] is not a table")
        data = dict(table)
    obj = from_mapping(cls, data, prefix=f"{section}.")
    changes = {k: v for k, v in (overrides or {}).items() if v is not None}
    if changes:
        try:
            obj = dataclasses.replace(obj, **changes)  # type: ignore[type-var]
        except (TypeError, ValueError) as err:
            raise ConfigError(f"{section}: {err}") from err
    return obj
