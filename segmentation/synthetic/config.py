"""Settings of the synthetic tabletop generator: one frozen, validated dataclass.

Every field has a one-line docstring giving its trade-off.  Ranges are ``(low, high)``
tuples sampled uniformly per scene (or per object); a TOML table loads through
:func:`segmentation.core.settings.from_mapping`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from segmentation.core.errors import ValidationError, describe

__all__ = ["FruitTexture", "PhotoSplit", "SceneConfig"]

MAX_SIDE_PX = 8192
MAX_OBJECTS = 32
MAX_FRAMES = 100_000
MAX_FPS = 1000.0
MAX_TILT_DEG = 89.0
MAX_ROLL_DEG = 45.0
MAX_YAW_DEG = 180.0
MAX_CAMERA_HEIGHT_M = 5.0
MAX_OBJECT_SIZE_M = 1.0
MAX_SPEED_M_S = 5.0
MAX_RANGE_M = 20.0
MAX_NOISE_SIGMA_LEVELS = 64.0
MAX_EDGE_BAND_PX = 8


class PhotoSplit(StrEnum):
    """Which folder of the fruit photo subset textures the fruits."""

    TRAINING = "training"
    VALIDATION = "validation"
    ALL = "all"


class FruitTexture(StrEnum):
    """How a fruit photo colours the fruit drawn from it."""

    PHOTO = "photo"  # the photo's pixels as they are (what a classifier trained on them sees)
    TINTED = "tinted"  # a class-typical colour under the photo's dark strokes (more lifelike)


def _number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValidationError(name, describe(value), "a number")
    v = float(value)
    if not math.isfinite(v):
        raise ValidationError(name, v, "a finite number")
    return v


def _check_float(name: str, value: object, lo: float, hi: float, *, open_low: bool = False) -> None:
    v = _number(name, value)
    if v < lo or v > hi or (open_low and v == lo):
        bracket = "(" if open_low else "["
        raise ValidationError(name, v, f"a number in {bracket}{lo}, {hi}]")


def _check_int(name: str, value: object, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValidationError(name, describe(value), f"an integer in [{lo}, {hi}]")
    if value < lo or value > hi:
        raise ValidationError(name, value, f"an integer in [{lo}, {hi}]")


def _check_range(name: str, value: object, lo: float, hi: float, *, integer: bool = False,
                 open_low: bool = False) -> None:
    kind = "integers" if integer else "numbers"
    bracket = "(" if open_low else "["
    accepted = f"a (low, high) pair of {kind} in {bracket}{lo}, {hi}] with low <= high"
    if not isinstance(value, tuple) or len(value) != 2:
        raise ValidationError(name, describe(value), accepted)
    for item in value:
        if isinstance(item, bool) or not isinstance(item, (int, float)) \
                or (integer and not isinstance(item, int)):
            raise ValidationError(name, describe(value), accepted)
        v = float(item)
        if not math.isfinite(v) or v < lo or v > hi or (open_low and v == lo):
            raise ValidationError(name, value, accepted)
    if value[0] > value[1]:
        raise ValidationError(name, value, accepted)


@dataclass(frozen=True, slots=True)
class SceneConfig:
    """What scenes and sequences :func:`generate_sequence` draws, and how the sensor degrades them.

    All randomness comes from the ``seed`` given to the generator, never from this object.
    """

    # --- image and camera -------------------------------------------------------------
    width: int = 640
    """Image width in px; larger is sharper and slower (render time grows with pixels)."""
    height: int = 480
    """Image height in px; sets the vertical field of view with the focal length."""
    focal_at_640: float = 525.0
    """fx = fy at 640 px wide, scaled with width; smaller widens the view and shrinks objects."""
    camera_height_range: tuple[float, float] = (0.5, 0.9)
    """Camera height above the table (m); higher sees more table and farther, smaller objects."""
    camera_tilt_deg_range: tuple[float, float] = (30.0, 60.0)
    """Downward tilt from horizontal; steeper shows less far table and fewer occlusions."""
    camera_roll_deg_range: tuple[float, float] = (-3.0, 3.0)
    """Camera roll; non-zero avoids perfectly level tables that hide estimator bugs."""
    camera_yaw_deg_range: tuple[float, float] = (-20.0, 20.0)
    """Camera yaw relative to the table edges; larger shows slanted table edges."""

    # --- layout -----------------------------------------------------------------------
    n_objects: tuple[int, int] = (1, 8)
    """Objects per scene (inclusive); more objects mean more touching and occlusion."""
    distance_range: tuple[float, float] = (0.5, 1.5)
    """Camera-to-object-centre distance (m); farther objects are smaller and noisier."""
    photo_fraction: float = 0.5
    """Probability an object is a fruit photo rather than a box or can."""
    fruit_texture: FruitTexture = FruitTexture.PHOTO
    """PHOTO keeps the photo's pixels (classifier-faithful); TINTED fills class colours."""
    photo_split: PhotoSplit = PhotoSplit.VALIDATION
    """Photo folder used; VALIDATION keeps scenes off a classifier's training photos."""
    can_fraction: float = 0.4
    """Probability a procedural object is a can (cylinder) rather than a box."""
    dark_fraction: float = 0.2
    """Probability a procedural object is dark or black (and so partly loses depth)."""
    pattern_fraction: float = 0.4
    """Probability a procedural object is patterned rather than one solid colour."""
    touching_fraction: float = 0.2
    """Chance an object is placed in contact with an earlier one (two objects then touch)."""
    min_gap_m: float = 0.02
    """Least footprint clearance between objects that are not touching on purpose (m)."""
    max_occlusion: float = 0.35
    """Most of an object's projected hull another may cover at placement; more is harder."""
    fruit_size_range: tuple[float, float] = (0.06, 0.10)
    """Fruit size (m), the larger side of the photo silhouette; bigger is easier to see."""
    box_size_range: tuple[float, float] = (0.05, 0.20)
    """Box side lengths (m), each drawn independently; flat boxes are hard for depth."""
    can_diameter_range: tuple[float, float] = (0.060, 0.070)
    """Can diameter (m); a standard drinks can is 0.066."""
    can_height_range: tuple[float, float] = (0.11, 0.13)
    """Can height (m); a standard drinks can is 0.12."""
    table_margin_m: float = 0.03
    """Least distance from an object footprint to a table edge (m)."""
    image_margin_px: int = 6
    """Least distance from an object's projected box to the image border (px)."""
    table_edge_probability: float = 0.4
    """Probability the table's far edge (and the floor below) is in range; adds depth cliffs."""
    back_wall_probability: float = 0.3
    """Probability a wall stands behind the table; adds a vertical background plane."""
    shadows: bool = True
    """Cast object shadows on the table; realistic, and a trap for colour-only segmenters."""
    shadow_strength: float = 0.6
    """Fraction of the direct light a shadow removes; 0 = invisible, 1 = ambient only."""

    # --- sequence -----------------------------------------------------------------------
    n_frames: int = 30
    """Frames per sequence; longer sequences cost time linearly."""
    fps: float = 15.0
    """Frame rate; lower rates mean larger motion between frames."""
    moving_fraction: float = 0.3
    """Probability an object moves during the sequence (the rest stay still)."""
    slow_fraction: float = 0.5
    """Probability a moving object is slow (slow_speed_range) rather than fast."""
    slow_speed_range: tuple[float, float] = (0.02, 0.05)
    """Slow speeds (m/s); hard to tell from static over a short window."""
    fast_speed_range: tuple[float, float] = (0.1, 0.3)
    """Fast speeds (m/s); easy to detect, harder to associate between frames."""
    curve_fraction: float = 0.5
    """Probability a moving object curves rather than going straight."""
    max_turn_rate: float = 0.5
    """Largest heading change of curving objects (rad/s); larger gives tighter curves."""
    dropout_probability: float = 0.0
    """Probability a frame is flagged dropped in the truth (for missed-frame tests)."""

    # --- depth sensor -------------------------------------------------------------------
    depth_noise_at_1m: float = 0.0015
    """Depth noise sigma (m) at 1 m, growing with z squared (Kinect-like); 0 = noiseless."""
    depth_quantum_m: float = 0.001
    """Depth quantisation step (m); 0 keeps continuous values."""
    min_range_m: float = 0.4
    """Nearer than this reads as NaN (sensor minimum range)."""
    max_range_m: float = 4.0
    """Farther than this reads as NaN (sensor maximum range)."""
    edge_jump_m: float = 0.02
    """Depth step between neighbours that is a discontinuity at 1 m (scales with z²)."""
    edge_band_px: tuple[int, int] = (1, 2)
    """Width of the hole band at discontinuities (px), drawn per frame; 0 disables."""
    edge_hole_probability: float = 0.85
    """Fraction of band pixels with no reading; below 1 leaves ragged edges."""
    dark_luminance: float = 0.15
    """Albedo luminance (0..1) below which a surface is dark for the depth sensor."""
    dark_hole_fraction: float = 0.4
    """Fraction of dark-surface pixels with no reading, in blobs."""
    random_hole_fraction: float = 0.002
    """Fraction of all pixels dropping out at random."""

    # --- colour sensor and lighting -----------------------------------------------------
    image_noise_sigma: float = 2.0
    """Colour noise sigma in 8-bit levels; higher stresses colour cues."""
    blur_sigma_px: float = 0.6
    """Optical blur sigma (px); softens aliased edges, 0 keeps them hard."""
    exposure_range: tuple[float, float] = (0.8, 1.15)
    """Per-scene overall brightness gain; spreads scenes from dim to bright."""
    lighting_gain_amplitude: float = 0.06
    """Frame-to-frame brightness drift amplitude (relative); 0 = steady light."""
    color_temperature_amplitude: float = 0.04
    """Frame-to-frame warm/cool drift amplitude (relative blue-red shift)."""
    lighting_period_s_range: tuple[float, float] = (2.0, 8.0)
    """Period of the lighting drift (s); shorter means faster changes."""
    ambient_range: tuple[float, float] = (0.35, 0.55)
    """Ambient share of the light; low gives contrasty shading and dark shadows."""
    light_elevation_deg_range: tuple[float, float] = (40.0, 80.0)
    """Light elevation; low light gives long shadows."""

    def __post_init__(self) -> None:
        _check_int("width", self.width, 16, MAX_SIDE_PX)
        _check_int("height", self.height, 16, MAX_SIDE_PX)
        _check_float("focal_at_640", self.focal_at_640, 50.0, 5000.0)
        _check_range("camera_height_range", self.camera_height_range, 0.05, MAX_CAMERA_HEIGHT_M)
        _check_range("camera_tilt_deg_range", self.camera_tilt_deg_range, 5.0, MAX_TILT_DEG)
        _check_range("camera_roll_deg_range", self.camera_roll_deg_range,
                     -MAX_ROLL_DEG, MAX_ROLL_DEG)
        _check_range("camera_yaw_deg_range", self.camera_yaw_deg_range, -MAX_YAW_DEG, MAX_YAW_DEG)
        _check_range("n_objects", self.n_objects, 0, MAX_OBJECTS, integer=True)
        _check_range("distance_range", self.distance_range, 0.05, MAX_RANGE_M, open_low=True)
        for name in ("photo_fraction", "can_fraction", "dark_fraction", "pattern_fraction",
                     "touching_fraction", "max_occlusion", "table_edge_probability",
                     "back_wall_probability", "shadow_strength", "moving_fraction",
                     "slow_fraction", "curve_fraction", "dropout_probability",
                     "edge_hole_probability", "dark_luminance", "dark_hole_fraction",
                     "random_hole_fraction", "lighting_gain_amplitude",
                     "color_temperature_amplitude"):
            _check_float(name, getattr(self, name), 0.0, 1.0)
        for name, enum_type in (("fruit_texture", FruitTexture), ("photo_split", PhotoSplit)):
            value = getattr(self, name)
            try:
                object.__setattr__(self, name, enum_type(value))
            except ValueError as err:
                accepted = "one of " + ", ".join(m.value for m in enum_type)
                raise ValidationError(name, describe(value), accepted) from err
        _check_float("min_gap_m", self.min_gap_m, 0.0, MAX_OBJECT_SIZE_M)
        for name in ("fruit_size_range", "box_size_range", "can_diameter_range",
                     "can_height_range"):
            _check_range(name, getattr(self, name), 0.0, MAX_OBJECT_SIZE_M, open_low=True)
        _check_float("table_margin_m", self.table_margin_m, 0.0, MAX_OBJECT_SIZE_M)
        _check_int("image_margin_px", self.image_margin_px, 0, min(self.width, self.height) // 4)
        if not isinstance(self.shadows, bool):
            raise ValidationError("shadows", describe(self.shadows), "true or false")
        _check_int("n_frames", self.n_frames, 1, MAX_FRAMES)
        _check_float("fps", self.fps, 0.0, MAX_FPS, open_low=True)
        _check_range("slow_speed_range", self.slow_speed_range, 0.0, MAX_SPEED_M_S)
        _check_range("fast_speed_range", self.fast_speed_range, 0.0, MAX_SPEED_M_S)
        _check_float("max_turn_rate", self.max_turn_rate, 0.0, 2.0 * math.pi)
        _check_float("depth_noise_at_1m", self.depth_noise_at_1m, 0.0, 0.1)
        _check_float("depth_quantum_m", self.depth_quantum_m, 0.0, 0.1)
        _check_float("min_range_m", self.min_range_m, 0.0, MAX_RANGE_M)
        _check_float("max_range_m", self.max_range_m, 0.0, MAX_RANGE_M * 5, open_low=True)
        if self.max_range_m <= self.min_range_m:
            raise ValidationError("max_range_m", self.max_range_m,
                                  f"a range above min_range_m = {self.min_range_m}")
        if self.distance_range[1] >= self.max_range_m:
            raise ValidationError("distance_range", self.distance_range,
                                  f"distances below max_range_m = {self.max_range_m}")
        _check_float("edge_jump_m", self.edge_jump_m, 0.0, 1.0, open_low=True)
        _check_range("edge_band_px", self.edge_band_px, 0, MAX_EDGE_BAND_PX, integer=True)
        _check_float("image_noise_sigma", self.image_noise_sigma, 0.0, MAX_NOISE_SIGMA_LEVELS)
        _check_float("blur_sigma_px", self.blur_sigma_px, 0.0, 10.0)
        _check_range("exposure_range", self.exposure_range, 0.0, 4.0, open_low=True)
        _check_range("lighting_period_s_range", self.lighting_period_s_range, 0.0, 3600.0,
                     open_low=True)
        _check_range("ambient_range", self.ambient_range, 0.0, 1.0)
        _check_range("light_elevation_deg_range", self.light_elevation_deg_range, 5.0, 90.0)

    @property
    def focal_px(self) -> float:
        """fx = fy for this image width."""
        return self.focal_at_640 * self.width / 640.0
