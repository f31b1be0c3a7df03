"""Procedural surface colours: wood-grain tables, floor, wall, and box/can appearances.

Colours are BGR albedos in 0..1 (float32).  Background surfaces are evaluated per pixel
from world coordinates, so they stay put while objects move and need no texture atlas.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "Appearance",
    "NoiseTexture",
    "Pattern",
    "SurfaceStyle",
    "box_albedo",
    "can_albedo",
    "sample_appearance",
    "sample_points",
    "sample_surface_style",
]

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
FloatArray = NDArray[np.floating[Any]]
NOISE_SIZE = 256
"""Side (texels) of the tileable noise texture."""
REMAP_ROW = 1024
"""Row length used to lay out arbitrary coordinate arrays for cv2.remap (its maps are 2-D)."""
REMAP_SAFE_TEXELS = 16384.0
"""|coordinate| up to which cv2.remap's own wrapping is exact (its maps are int16 inside)."""
NOISE_FALLOFF = 1.6
"""Spectral falloff of the noise (1/f**falloff); larger is smoother."""

GRAIN_FREQ_RANGE = (20.0, 60.0)
"""Growth lines per metre across the grain."""
GRAIN_AMPLITUDE_RANGE = (0.12, 0.3)
"""Relative brightness swing of the grain."""
GRAIN_WARP_RANGE = (0.02, 0.06)
"""How far (m) growth lines meander."""
GRAIN_LINE_SHARPNESS = 6
"""Exponent thinning the growth lines (computed as sin**2 cubed)."""
LINE_MEAN = 0.3125
"""Mean of |sin|**GRAIN_LINE_SHARPNESS, so faded grain keeps the average brightness."""
ALIAS_ONSET = 0.25
"""Grain fades from this many line periods per pixel (gone at twice as many plus 0.25)."""

# Table palettes (BGR 0..1): bright and dark woods, laminates.  Chosen per scene.
TABLE_COLORS = (
    (0.55, 0.70, 0.84),  # light oak
    (0.66, 0.78, 0.87),  # birch
    (0.30, 0.45, 0.62),  # teak
    (0.17, 0.26, 0.38),  # walnut
    (0.58, 0.60, 0.62),  # grey laminate
    (0.74, 0.75, 0.76),  # white laminate
    (0.36, 0.47, 0.40),  # green-grey desk
)
FLOOR_COLORS = ((0.35, 0.38, 0.42), (0.22, 0.30, 0.40), (0.55, 0.55, 0.55), (0.28, 0.28, 0.30))
WALL_COLORS = ((0.82, 0.84, 0.85), (0.70, 0.78, 0.82), (0.62, 0.66, 0.62), (0.80, 0.76, 0.72))
CAN_TOP_COLOR = (0.72, 0.72, 0.74)
"""Brushed aluminium lid of a can."""
DARK_VALUE_RANGE = (0.02, 0.10)
"""HSV value of dark/black object colours."""
BRIGHT_VALUE_RANGE = (0.35, 0.95)
"""HSV value of ordinary object colours."""
LABEL_SHARE = 0.6
"""Fraction of a face (or of a can's height) covered by a LABEL pattern."""
PATTERN_FREQ_RANGE = (12.0, 40.0)
"""Pattern cycles per metre."""
LID_BAND = 1e-4
"""Local-z tolerance (m) identifying the can lid."""


class NoiseTexture:
    """A tileable (NOISE_SIZE x NOISE_SIZE) smooth noise in [-1, 1], sampled by world position."""

    def __init__(self, rng: np.random.Generator) -> None:
        fy = np.fft.fftfreq(NOISE_SIZE)[:, None]
        fx = np.fft.fftfreq(NOISE_SIZE)[None, :]
        radius = np.sqrt(fx * fx + fy * fy)
        radius[0, 0] = 1.0
        spectrum = (rng.standard_normal((NOISE_SIZE, NOISE_SIZE))
                    + 1j * rng.standard_normal((NOISE_SIZE, NOISE_SIZE))) / radius ** NOISE_FALLOFF
        spectrum[0, 0] = 0.0
        field = np.real(np.fft.ifft2(spectrum))
        field /= max(float(np.abs(field).max()), 1e-12)
        self.field: F32 = field.astype(np.float32)

    def sample(self, x: FloatArray, y: FloatArray, *, tile_m: float) -> F32:
        """Noise at world (x, y), the texture repeating every ``tile_m`` metres."""
        scale = np.float32(NOISE_SIZE / tile_m)
        size, inv = np.float32(NOISE_SIZE), np.float32(1.0 / NOISE_SIZE)
        xs = np.asarray(x, dtype=np.float32) * scale
        ys = np.asarray(y, dtype=np.float32) * scale
        for coords in (xs, ys):  # remap wraps by itself, but only within its int16 range
            if coords.size and float(np.abs(coords).max()) > REMAP_SAFE_TEXELS:
                coords -= np.floor(coords * inv) * size
        return sample_points(self.field, xs, ys, wrap=True).reshape(np.shape(x))


def sample_points(texture: F32, x: FloatArray, y: FloatArray, *, wrap: bool = False) -> F32:
    """Bilinear samples of ``texture`` at texel coordinates (x, y), flattened: (n,) or (n, c).

    Outside the texture reads 0 unless ``wrap``.
    """
    n = int(np.size(x))
    rows = max(1, -(-n // REMAP_ROW))
    maps = []
    for coord in (x, y):
        flat = np.full(rows * REMAP_ROW, -2.0, dtype=np.float32)
        flat[:n] = np.ravel(coord)
        maps.append(flat.reshape(rows, REMAP_ROW))
    border = cv2.BORDER_WRAP if wrap else cv2.BORDER_CONSTANT
    out = cv2.remap(texture, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=border,
                    borderValue=0.0)
    channels = texture.shape[2] if texture.ndim == 3 else 1
    flat_out = np.asarray(out, dtype=np.float32).reshape(rows * REMAP_ROW, channels)[:n]
    return flat_out if texture.ndim == 3 else flat_out[:, 0]


@dataclass(frozen=True, slots=True)
class SurfaceStyle:
    """A wood-like or plain surface: base colour, grain direction/frequency and strengths."""

    color: tuple[float, float, float]
    grain_angle: float
    grain_freq: float
    grain_amplitude: float
    warp: float
    speckle: float

    def albedo(self, x: FloatArray, y: FloatArray, noise: NoiseTexture, *,
               footprint: FloatArray | float = 0.0) -> F32:
        """(…, 3) albedo at world points (x, y) (any matching shapes).

        ``footprint`` is the pixel size on the surface (m); grain finer than about two
        pixels fades out instead of aliasing.
        """
        x32, y32 = np.asarray(x, dtype=np.float32), np.asarray(y, dtype=np.float32)
        base = np.asarray(self.color, dtype=np.float32)
        if self.grain_amplitude <= 0.0:  # plain surface: the mottle only
            plain = np.float32(1.0) + np.float32(self.speckle) * noise.sample(x32, y32, tile_m=2.0)
            return np.asarray(np.clip(plain[..., None] * base, 0.0, 1.0), dtype=np.float32)
        c, s = np.float32(math.cos(self.grain_angle)), np.float32(math.sin(self.grain_angle))
        along, across = x32 * c + y32 * s, y32 * c - x32 * s
        # growth lines: thin dark lines across the grain, meandering along it
        bent = across + np.float32(self.warp) * noise.sample(along * 0.12, across * 0.6,
                                                             tile_m=1.0)
        sn = np.sin(np.float32(math.pi * self.grain_freq) * bent)
        sn2 = sn * sn
        lines = sn2 * sn2 * sn2  # |sin|**GRAIN_LINE_SHARPNESS
        figure = noise.sample(along * 0.04, across * 1.5, tile_m=1.0)  # broad bands
        fibre = noise.sample(along * 0.03, across * 5.0, tile_m=0.3)  # fine streaks
        fade = np.clip(np.float32(1.0 + 2.0 * ALIAS_ONSET)
                       - np.asarray(footprint, dtype=np.float32) * np.float32(2.0 * self.grain_freq),
                       0.0, 1.0)
        fine = np.float32(0.5) * fibre - np.float32(0.7) * (lines - np.float32(LINE_MEAN))
        shade = np.float32(1.0) + np.float32(self.grain_amplitude) * (
            np.float32(0.5) * figure + fade * fine)
        if self.speckle > 0.0:
            shade += np.float32(self.speckle) * noise.sample(x32, y32, tile_m=2.0)
        return np.asarray(np.clip(shade[..., None] * base, 0.0, 1.0), dtype=np.float32)


def sample_surface_style(rng: np.random.Generator, palette: tuple[tuple[float, float, float], ...],
                         *, wood: bool) -> SurfaceStyle:
    """A random style from ``palette``; ``wood`` adds grain, otherwise a faint mottle."""
    base = np.asarray(palette[int(rng.integers(len(palette)))]) * rng.uniform(0.9, 1.1, 3)
    color = (float(base[0]), float(base[1]), float(base[2]))
    if wood:
        return SurfaceStyle(color, float(rng.uniform(0.0, math.pi)),
                            float(rng.uniform(*GRAIN_FREQ_RANGE)),
                            float(rng.uniform(*GRAIN_AMPLITUDE_RANGE)),
                            float(rng.uniform(*GRAIN_WARP_RANGE)), float(rng.uniform(0.03, 0.08)))
    return SurfaceStyle(color, 0.0, 1.0, 0.0, 0.0, float(rng.uniform(0.02, 0.06)))


class Pattern(StrEnum):
    """Surface pattern of a procedural object."""

    SOLID = "solid"
    STRIPES = "stripes"
    CHECKER = "checker"
    LABEL = "label"


@dataclass(frozen=True, slots=True)
class Appearance:
    """Colours and pattern of a box or can; ``dark`` marks an IR-absorbing (black) object."""

    base: tuple[float, float, float]
    accent: tuple[float, float, float]
    pattern: Pattern
    freq: float
    dark: bool


def _hsv_to_bgr(h: float, s: float, v: float) -> tuple[float, float, float]:
    pixel = np.array([[[h * 360.0, s, v]]], dtype=np.float32)
    b, g, r = cv2.cvtColor(pixel, cv2.COLOR_HSV2BGR)[0, 0]
    return (float(b), float(g), float(r))


def sample_appearance(rng: np.random.Generator, *, dark: bool, patterned: bool) -> Appearance:
    """A random appearance; dark objects are near-black with a dim or bright accent."""
    value = rng.uniform(*DARK_VALUE_RANGE) if dark else rng.uniform(*BRIGHT_VALUE_RANGE)
    base = _hsv_to_bgr(float(rng.random()), float(rng.uniform(0.0, 0.9 if not dark else 0.5)),
                       float(value))
    accent = _hsv_to_bgr(float(rng.random()), float(rng.uniform(0.2, 1.0)),
                         float(rng.uniform(0.3, 1.0)))
    pattern = (Pattern(rng.choice([Pattern.STRIPES.value, Pattern.CHECKER.value,
                                   Pattern.LABEL.value]))
               if patterned else Pattern.SOLID)
    return Appearance(base, accent, pattern, float(rng.uniform(*PATTERN_FREQ_RANGE)), dark)


def _mix(app: Appearance, use_accent: NDArray[np.bool_]) -> F32:
    base = np.asarray(app.base, dtype=np.float32)
    accent = np.asarray(app.accent, dtype=np.float32)
    return np.asarray(np.where(use_accent[:, None], accent[None, :], base[None, :]),
                      dtype=np.float32)


def _pattern_mask(app: Appearance, p: F64, q: F64, hp: F64 | float, hq: F64 | float
                  ) -> NDArray[np.bool_]:
    if app.pattern is Pattern.STRIPES:
        return np.asarray(np.floor(q * app.freq * 2.0) % 2 == 1)
    if app.pattern is Pattern.CHECKER:
        return np.asarray((np.floor(p * app.freq) + np.floor(q * app.freq)) % 2 == 1)
    if app.pattern is Pattern.LABEL:
        return np.asarray((np.abs(p) < LABEL_SHARE * hp) & (np.abs(q) < LABEL_SHARE * hq))
    return np.zeros(p.shape, dtype=bool)


def box_albedo(app: Appearance, local: F64, half: tuple[float, float, float]) -> F32:
    """(n, 3) albedo at box-local hit points: the pattern is laid out on each face."""
    h = np.asarray(half)
    axis = np.argmax(np.abs(local) / h, axis=1)
    others = np.array([[1, 2], [0, 2], [0, 1]])[axis]
    rows = np.arange(local.shape[0])
    p, q = local[rows, others[:, 0]], local[rows, others[:, 1]]
    hp, hq = h[others[:, 0]], h[others[:, 1]]
    return _mix(app, _pattern_mask(app, p, q, hp, hq))


def can_albedo(app: Appearance, local: F64, radius: float, half_height: float) -> F32:
    """(n, 3) albedo at can-local hit points: patterned body, aluminium lid."""
    angle = np.arctan2(local[:, 1], local[:, 0]) * radius  # arc length around the can
    z = local[:, 2]
    if app.pattern is Pattern.LABEL:
        accent = np.abs(z) < LABEL_SHARE * half_height
    else:
        accent = _pattern_mask(app, angle, z, math.pi * radius, half_height)
    out = _mix(app, accent)
    lid = z >= half_height - LID_BAND
    out[lid] = np.asarray(CAN_TOP_COLOR, dtype=np.float32)
    return out
